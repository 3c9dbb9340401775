"""Hostile input files and environments: refused at once, in one sentence, never a hang, a
traceback or a broken cache left behind.

YAML expansion ("billion laughs"), deep nesting and duplicate keys in every YAML a user can
hand ccb (goal scenes, scenarios, the furniture metadata); scenario values of the wrong type,
non-finite or out of range (a tiny time step, a huge placement budget); a relative or
non-UTF-8 CCB_CACHE_DIR; an ASCII-only stdout; a mesh cache corrupted in place.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pydrake.multibody.plant import MultibodyPlantConfig

from ccb.diagrams.scenario import Placement, Scenario, load_scenario
from ccb.errors import MAX_MESSAGE, ModelError, PlanningError, ScenarioError
from ccb.models import furniture as furniture_module
from ccb.models import model_cache
from ccb.models.robot import load_robot
from ccb.pddl import load_goal_scene

NAMES = "abcdefghi"
BAXTER = "package://example-robot-data/robots/baxter_description/urdf/baxter.urdf"


def laughs(levels: int = 9) -> list[str]:
    """YAML anchors, each a list of nine aliases of the one before: 9**levels strings."""
    out = ['&a ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"]']
    for i in range(1, levels):
        out.append(f"&{NAMES[i]} [" + ", ".join([f"*{NAMES[i - 1]}"] * 9) + "]")
    return out


def anchors(levels: int = 9) -> str:
    """Top-level keys defining the anchors of `laughs`."""
    return "".join(f"{NAMES[i]}: {text}\n" for i, text in enumerate(laughs(levels)))


def ccb(*args: str, env=None, cwd=None, timeout: float = 60) -> subprocess.CompletedProcess:
    """`ccb ARGS` in a fresh process, its output as bytes (an ASCII-only run must not be
    decoded by us as UTF-8)."""
    return subprocess.run(
        [sys.executable, "-m", "ccb.cli", "--quiet", *args],
        capture_output=True,
        env=env,
        cwd=cwd,
        timeout=timeout,
    )


def refused(out: subprocess.CompletedProcess) -> str:
    """Assert exit 2 and one short `ccb: error:` line without a traceback; return it."""
    err = out.stderr.decode("utf-8", errors="backslashreplace")
    assert out.returncode == 2, (out.returncode, err[-2000:])
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ccb: error: "), err[-2000:]
    assert len(lines[0]) <= len("ccb: error: ") + MAX_MESSAGE
    return lines[0]


# ---- 1. every YAML reader refuses expansion, deep nesting and duplicate keys --------------


def test_a_billion_laughs_goal_scene_is_refused_at_once(tmp_path):
    # 9**9 strings from 374 bytes: the old reader built the repr of it for its message.
    path = tmp_path / "goal.yaml"
    path.write_text(
        "furniture: swivel_chair\n"
        + anchors(8)
        + "parts: {column: {xyz: *h, rpy: [0, 0, 0]}, base: {xyz: *h, rpy: *h}}\n"
    )
    assert path.stat().st_size < 600
    started = time.perf_counter()
    line = refused(ccb("plan", "swivel_chair", "--goal-scene", str(path)))
    assert "aliases (*name) are not allowed" in line and "lol" not in line
    assert time.perf_counter() - started < 30


def test_a_deeply_nested_goal_scene_is_one_sentence(tmp_path):
    path = tmp_path / "goal.yaml"
    path.write_text("furniture: swivel_chair\nparts: " + "[" * 50000 + "\n")
    line = refused(ccb("plan", "table", "--goal-scene", str(path)))
    assert "is nested too deeply" in line


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (anchors(4) + "furniture: swivel_chair\nparts: {base: *d}\n", "aliases"),
        (
            "furniture: swivel_chair\nparts: {base: {xyz: [0, 0, 0], rpy: [0, 0, 0]}}\nparts: {}\n",
            "duplicate key 'parts'",
        ),
        (
            "furniture: swivel_chair\nparts: {base: {xyz: [.nan, 0, 0], rpy: [0, 0, 0]}}\n",
            "xyz of part 'base' must be a list of three numbers",
        ),
        (
            "furniture: swivel_chair\nparts: {base: {xyz: [0, 0, 0], rpy: [0, 0, .inf]}}\n",
            "rpy of part 'base' must be a list of three numbers",
        ),
        (
            "furniture: swivel_chair\nparts: {base: {xyz: [0, 0, 1" + "0" * 400 + "], rpy: "
            "[0, 0, 0]}}\n",
            "a number of over 100 digits",
        ),
    ],
)
def test_goal_scene_api_refuses_aliases_duplicates_and_non_finite_poses(tmp_path, text, message):
    path = tmp_path / "goal.yaml"
    path.write_text(text)
    with pytest.raises(PlanningError, match=re.escape(message)):
        load_goal_scene(path)


def test_a_scenario_with_aliases_is_refused(tmp_path):
    # The old reader accepted aliases (only the schema stopped the big expansions).
    path = tmp_path / "scenario.yaml"
    path.write_text("placement:\n  x: &x [0.45, 0.75]\n  jig_x: [0.59, 0.6]\n  y: *x\n")
    line = refused(ccb("station", "--scenario", str(path), "--duration", "0.01"))
    assert "malformed" in line and "aliases (*name) are not allowed" in line


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("furniture: [" + ", ".join(laughs(9)) + "]\n", "aliases (*name) are not allowed"),
        ("seed: 1\nseed: 2\n", "duplicate key 'seed'"),
        ("plant_config: {time_step: 0.01, time_step: 0.02}\n", "duplicate key 'time_step'"),
        ("seed: " + "[" * 50000 + "\n", "nested too deeply"),
        ("seed: 1\n" + "#" * (1 << 20) + "\n", "larger than 1 MiB"),
    ],
)
def test_scenario_yaml_is_read_by_load_yaml_first(text, message):
    with pytest.raises(ScenarioError, match=re.escape(message)):
        load_scenario(data=text)


def test_a_deeply_nested_scenario_file_is_one_sentence(tmp_path):
    path = tmp_path / "scenario.yaml"
    path.write_text("placement: {x: " + "[" * 50000 + "\n")
    assert "nested too deeply" in refused(ccb("station", "--scenario", str(path)))


def test_a_furniture_yaml_with_aliases_is_a_model_error(tmp_path):
    (tmp_path / "aliased.sdf").write_text(
        (furniture_module.SHIPPED_DIR / "table.sdf").read_text().replace('"table"', '"aliased"')
    )
    (tmp_path / "aliased.yaml").write_text(anchors(7) + "name: aliased\nparts: *g\n")
    with pytest.raises(ModelError, match=r"aliases \(\*name\) are not allowed"):
        furniture_module.load_furniture("aliased", [tmp_path])


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (anchors(9) + "name: laughing\n", "aliases (*name) are not allowed"),
        ("name: a\nname: b\n", "duplicate key 'name'"),
        ("arms: " + "[" * 50000 + "\n", "nested too deeply"),
        ("name: big\n" + "#" * (1 << 20) + "\n", "larger than 1 MiB"),
    ],
    ids=["aliases", "duplicate", "nested", "huge"],
)
def test_a_hostile_robot_description_is_refused_at_once(tmp_path, text, message):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    with pytest.raises(ModelError, match=re.escape(message)):
        load_robot(path)
    started = time.perf_counter()
    line = refused(ccb("station", "--robot", str(path), "--duration", "0.01"))
    assert message in line and time.perf_counter() - started < 30


# ---- 2. every Scenario field is checked for type and range ---------------------------------


def sap(**fields) -> MultibodyPlantConfig:
    return MultibodyPlantConfig(discrete_contact_approximation="sap", **fields)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"robot": 42}, "robot must be a name or a YAML file, not 42"),
        ({"robot": "nope"}, "unknown robot 'nope'; choose one of baxter, "),
        ({"robot": "/no/such/robot.yaml"}, "the robot description '/no/such/robot.yaml' is not"),
        ({"arm": "middle"}, "robot 'baxter' has no arm 'middle'; it has: right, left"),
        ({"robot": "panda", "arm": "right"}, "robot 'panda' has no arm 'right'; it has: panda"),
        ({"arm": None}, "arm must be an arm's name, not None"),
        ({"seed": True}, "seed must be a non-negative integer"),
        ({"seed": 1.0}, "seed must be a non-negative integer"),
        ({"seed": 10**5000}, "seed must be below 2\\*\\*64"),
        ({"furniture": ["table"]}, "unknown furniture"),
        ({"plant_config": {"time_step": "0.05"}}, "plant_config must be a MultibodyPlantConfig"),
        ({"plant_config": sap(time_step=1e-9)}, r"time step must be in \[5e-05, 0.05\] s"),
        ({"plant_config": sap(time_step=0.1)}, r"time step must be in \[5e-05, 0.05\] s"),
        ({"plant_config": sap(time_step=math.inf)}, "time step must be positive"),
        ({"plant_config": sap(stiction_tolerance=-1.0)}, "stiction_tolerance must be positive"),
        ({"plant_config": sap(penetration_allowance=math.nan)}, "penetration_allowance"),
        ({"plant_config": sap(sap_near_rigid_threshold=-1.0)}, "sap_near_rigid_threshold"),
        ({"plant_config": sap(contact_model="rubber")}, "contact_model must be one of"),
        ({"plant_config": sap(contact_surface_representation="x")}, "contact_surface_repr"),
        ({"work_table_x": math.nan}, "work_table_x must be"),
        ({"work_table_height": math.inf}, "work_table_height must be positive"),
        ({"placement": "wide"}, "placement must be a Placement"),
        ({"placement": Placement(reach_center=[math.nan, 0.0])}, "reach_center must be"),
        ({"placement": Placement(reach_center=[0.0])}, "reach_center must be"),
        ({"placement": Placement(reach_radius=math.nan)}, "reach_radius must be positive"),
        ({"placement": Placement(x=[-math.inf, math.inf])}, r"placement.x must be \[low, high\]"),
        ({"placement": Placement(y=[-1e308, 1e308])}, r"placement.y must be \[low, high\]"),
        ({"placement": Placement(yaw=[0.0, "pi"])}, r"placement.yaw must be \[low, high\]"),
        ({"placement": Placement(jig_yaw=[math.nan, 0.0])}, "placement.jig_yaw must be"),
        ({"placement": Placement(jig_x=[0.6, 0.5])}, r"placement.jig_x must be \[low, high\]"),
        ({"placement": Placement(clearance=math.nan)}, "clearance must be non-negative"),
        ({"placement": Placement(max_tries=10**9)}, r"max_tries must be an integer in \[1, "),
        ({"placement": Placement(max_tries=2.5)}, "max_tries must be an integer"),
        ({"placement": Placement(max_tries=0)}, "max_tries must be an integer"),
    ],
)
def test_every_scenario_field_is_validated(fields, message):
    with pytest.raises(ScenarioError, match=message):
        Scenario(**fields).validate()


def test_an_unknown_override_is_refused_not_ignored():
    with pytest.raises(ScenarioError, match="unknown scenario field.*time_step"):
        load_scenario(time_step="0.05")


def test_the_time_step_bounds_follow_the_controller_period():
    from ccb.settings import CONTROLLER_PERIOD, ComposerSettings

    Scenario(plant_config=sap(time_step=CONTROLLER_PERIOD)).validate()
    Scenario(plant_config=sap(time_step=CONTROLLER_PERIOD / 1000)).validate()
    assert load_scenario(data='plant_config: {time_step: "0.01"}').plant_config.time_step == 0.01
    slow = ComposerSettings(period=0.1)  # the scenario's own period bounds its plant step
    Scenario(composer=slow, plant_config=sap(time_step=0.1)).validate()
    with pytest.raises(ScenarioError, match=r"time step must be in \[5e-05, 0.05\] s"):
        Scenario(plant_config=sap(time_step=0.1)).validate()


@pytest.mark.parametrize(
    ("text", "message"),
    [
        # ran forever: 2 s of holding still in 2e9 plant steps
        ("plant_config: {time_step: 1.0e-9}\n", "time step must be in [5e-05, 0.05] s"),
        # silently disabled the reach check
        ("placement: {reach_center: [.nan, 0.0]}\n", "reach_center must be [x, y], finite"),
        # OverflowError traceback from the sampler
        ("placement: {x: [-.inf, .inf]}\n", "placement.x must be [low, high], finite"),
        # Drake aborted the process (SIGABRT, a core dump)
        ("plant_config: {stiction_tolerance: -1.0}\n", "stiction_tolerance must be positive"),
        # an impossible placement with a huge budget: 20 draws of 1e9 tries
        (
            "placement: {max_tries: 1000000000, reach_center: [5.0, 5.0], reach_radius: 0.01}\n",
            "max_tries must be an integer in [1, 10000]",
        ),
    ],
)
def test_a_hostile_scenario_file_is_refused_at_once(tmp_path, text, message):
    path = tmp_path / "scenario.yaml"
    path.write_text(text)
    started = time.perf_counter()
    line = refused(ccb("station", "--scenario", str(path), "--duration", "0.01", timeout=45))
    assert message in line
    assert time.perf_counter() - started < 30


# ---- 3. CCB_CACHE_DIR and the output encoding ------------------------------------------------


def test_a_relative_cache_dir_is_refused_and_leaves_nothing_behind(tmp_path):
    env = {**os.environ, "CCB_CACHE_DIR": "relative-cache"}
    for _ in range(2):  # the old code's broken cache broke every later run too
        line = refused(ccb("station", "--duration", "0.01", env=env, cwd=tmp_path))
        assert "CCB_CACHE_DIR must be an absolute path, not 'relative-cache'" in line
    assert list(tmp_path.iterdir()) == []


def test_a_cache_dir_that_is_a_file_is_one_sentence(tmp_path):
    (tmp_path / "file").write_text("not a directory\n")
    env = {**os.environ, "CCB_CACHE_DIR": str(tmp_path / "file")}
    line = refused(ccb("station", "--duration", "0.01", env=env))
    assert "cannot write the robot model cache" in line and "Not a directory" in line


def test_a_cache_dir_that_is_not_utf8_is_refused(tmp_path):
    env = os.environb.copy()
    env[b"CCB_CACHE_DIR"] = os.fsencode(tmp_path) + b"/\xff-cache"
    line = refused(ccb("station", "--duration", "0.01", env=env))
    assert "CCB_CACHE_DIR is not UTF-8 text" in line
    assert list(tmp_path.iterdir()) == []


def test_an_ascii_only_stdout_does_not_crash_the_cli():
    env = {**os.environ, "PYTHONIOENCODING": "ascii"}
    out = ccb("plan", "table", env=env)
    assert out.returncode == 0, out.stderr.decode(errors="replace")[-2000:]
    assert b"Traceback" not in out.stderr
    assert b"\\u2192" in out.stdout  # the arrow of a connection, escaped, not a crash


# ---- 4. the mesh cache: content hashes, rebuilt when broken ---------------------------------


def cache_env(root: Path) -> dict:
    return {**os.environ, "CCB_CACHE_DIR": str(root)}


def manifest_of(root: Path) -> tuple[Path, dict]:
    (target,) = (p for p in root.iterdir() if p.name.startswith("baxter-"))
    return target, json.loads((target / "manifest.json").read_text())


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_a_mesh_corrupted_in_place_is_rebuilt_in_a_cache_dir_with_odd_characters(tmp_path):
    # '&' and '"' broke the URDF's XML (a traceback); the mesh paths are now relative to it.
    root = tmp_path / 'odd & "quoted" café'
    out = ccb("station", "--duration", "0.01", env=cache_env(root), timeout=180)
    assert out.returncode == 0, out.stderr.decode(errors="replace")[-2000:]
    target, _ = manifest_of(root)
    mesh = target / "robots" / "baxter_description" / "meshes" / "torso" / "base_link.obj"
    good = mesh.read_bytes()
    corrupt = good.translate(bytes.maketrans(b"0123456789", b"7777777777"))  # same size
    assert len(corrupt) == len(good) and corrupt != good
    mesh.write_bytes(corrupt)
    out = ccb("station", "--duration", "0.01", env=cache_env(root), timeout=180)
    assert out.returncode == 0, out.stderr.decode(errors="replace")[-2000:]
    assert mesh.read_bytes() == good  # rebuilt, not silently used
    _, manifest = manifest_of(root)
    assert manifest["files"]["robots/baxter_description/meshes/torso/base_link.obj"] == sha256(mesh)
    assert sorted(p.name for p in root.iterdir()) == [target.name]  # no .tmp- or .stale-


@pytest.fixture(scope="module")
def built_cache(tmp_path_factory) -> Path:
    """A cache of its own, converted once (in a process of its own) for the manifest tests."""
    root = tmp_path_factory.mktemp("cache")
    code = f"from ccb.models.model_cache import converted_model; converted_model({BAXTER!r})"
    out = subprocess.run(
        [sys.executable, "-c", code], env=cache_env(root), capture_output=True, timeout=180
    )
    assert out.returncode == 0, out.stderr[-2000:]
    return root


@pytest.mark.parametrize(
    "damage",
    [
        lambda m: {**m, "effort_limits": {"right_s0": "high"}},  # a TypeError deep in Drake
        lambda m: {**m, "effort_limits": {"right_s0": -1.0}},
        lambda m: {k: v for k, v in m.items() if k != "effort_limits"},  # a KeyError
        lambda m: {**m, "format": m["format"] - 1},  # another converter's cache
        lambda m: {**m, "files": {**m["files"], "../../escape.obj": "0" * 64}},
        lambda m: "[1, 2",  # truncated JSON
    ],
    ids=["effort_type", "effort_sign", "effort_missing", "format", "escape", "truncated"],
)
def test_a_malformed_manifest_is_rebuilt(built_cache, monkeypatch, damage):
    target, manifest = manifest_of(built_cache)
    damaged = damage(manifest)
    (target / "manifest.json").write_text(
        damaged if isinstance(damaged, str) else json.dumps(damaged)
    )
    monkeypatch.setenv("CCB_CACHE_DIR", str(built_cache))
    model_cache._converted.cache_clear()
    try:
        model = model_cache.converted_model(BAXTER)
    finally:
        model_cache._converted.cache_clear()
    assert manifest_of(built_cache)[1] == manifest
    assert model.effort_limits == manifest["effort_limits"] and len(model.effort_limits) == 20
    assert model.effort_limits["right_s0"] == 50.0


@pytest.mark.parametrize("kind", ["/dev/zero", "fifo"])
def test_an_endless_or_waiting_goal_scene_is_refused(tmp_path, kind):
    """/dev/zero never ends, and a FIFO waits for a writer: only regular files are read."""
    path = Path(kind) if kind.startswith("/") else tmp_path / kind
    if kind == "fifo":
        os.mkfifo(path)
    elif not path.exists():
        pytest.skip(f"no {kind} here")
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "plan", "table", "--goal-scene", str(path)],
        capture_output=True, text=True, timeout=60,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr == f"ccb: error: Cannot read the goal scene '{path}': not a regular file.\n"


@pytest.mark.parametrize("number", ["1" * 5000, "0x" + "f" * 20000])
def test_a_number_too_long_to_be_one_is_refused_in_every_yaml_reader(tmp_path, number):
    scene = tmp_path / "g.yaml"
    scene.write_text(
        f"furniture: table\nparts: {{top: {{xyz: [{number}, 0, 0], rpy: [0, 0, 0]}}}}\n"
    )
    with pytest.raises(PlanningError, match="a number of over 100 digits"):
        load_goal_scene(scene)
    with pytest.raises(ScenarioError, match="a number of over 100 digits"):
        load_scenario(data=f"seed: {number}\n")
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "station", "--scenario", str(_write(tmp_path, number))],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr


def _write(tmp_path: Path, number: str) -> Path:
    path = tmp_path / "s.yaml"
    path.write_text(f"seed: {number}\n")
    return path


@pytest.mark.parametrize(
    ("args", "log"),
    [
        (("estimate", "insert", "--walkouts", "1", "--workers", "1", "--out", "f.json"),
         "f.json.ckpt.jsonl"),
        (("assemble", "swivel_chair", "--json", "a.json"), "a.json.trials.jsonl"),
    ],
)  # fmt: skip
def test_a_resume_from_a_fifo_is_refused_not_waited_on(tmp_path, args, log):
    os.mkfifo(tmp_path / log)
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", *args, "--resume"], cwd=tmp_path,
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2
    assert done.stderr.strip().endswith(f"{log} is not a regular file"), done.stderr
