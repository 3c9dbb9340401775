"""Bad input meets the user as one sentence on stderr and exit status 2, never a traceback.

The cases here are those the other test files leave out; they already cover a malformed
scenario (syntax, a zero time step, a missing file), unknown furniture for station, plan and
assemble, repeated or foreign controllers in a composition, zero and negative walkouts,
steps, workers, trials and seeds, a truncated, foreign-basis or missing estimates file, the
unreachable Dask scheduler (test_runner), basis YAML errors (test_basis), malformed goal
scenes and PDDL (test_pddl, test_plan_cli).
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

import ccb
from ccb.basis import CausalControlBasis, default_basis
from ccb.cli import main
from ccb.diagrams.runner import estimate, run_walkouts
from ccb.diagrams.scene import site_offsets
from ccb.diagrams.walkout import WalkoutConfig
from ccb.errors import BasisError, ControllerError, PlanningError
from ccb.models.furniture import load_furniture
from ccb.pddl import domain_pddl, plan_pddl, problem_pddl

CHAIR = load_furniture("swivel_chair")
NOT_UTF8 = b"\xff\xfe\x00seed: 1\n"


def bad(capsys, *argv: str) -> str:
    """Run `ccb ARGV` in-process; assert exit 2 and one `ccb: error:` line; return it."""
    code = main(list(argv))
    out, err = capsys.readouterr()
    assert code == 2, (out, err)
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("ccb: error: "), err
    return lines[0]


# ---- scenario YAML (`--scenario FILE`) ----------------------------------------------------


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("colour: red\n", "malformed: The fields ['colour'] were unknown"),
        ("seed: abc\n", "malformed"),
        ("", "malformed"),
        ("- 1\n- 2\n", "malformed"),
        (NOT_UTF8, "malformed"),
        ("plant_config: {time_step: -0.001}\n", "time step must be positive, not -0.001"),
        ("plant_config: {time_step: .nan}\n", "time step must be positive, not nan"),
        ("furniture: sofa\n", "unknown furniture 'sofa'"),
        ("seed: -3\n", "seed must be a non-negative integer, not -3"),
        ("arm_kp: 400.0\n", "malformed: The fields ['arm_kp'] were unknown"),  # the robot's
        ("robot: nope\n", "unknown robot 'nope'; choose one of baxter, "),
        ("arm: middle\n", "robot 'baxter' has no arm 'middle'; it has: right, left"),
        ("robot: panda\narm: left\n", "robot 'panda' has no arm 'left'; it has: panda"),
        ("placement: {x: [0.8, 0.4]}\n", "placement.x must be [low, high]"),
    ],
)
def test_a_bad_scenario_file_is_one_sentence(tmp_path, capsys, text, message):
    path = tmp_path / "scenario.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert message in bad(capsys, "station", "--scenario", str(path))
    assert message in bad(capsys, "compose", "--scenario", str(path), "--composition", "pos ◁ rot")


def test_a_directory_is_not_a_scenario_file(tmp_path, capsys):
    assert "is not a file" in bad(capsys, "station", "--scenario", str(tmp_path))


def test_the_scenario_file_is_used_where_no_flag_overrides_it(tmp_path, capsys):
    # The flags used to default to the chair and seed 0, silently overriding the file.
    path = tmp_path / "table.yaml"
    path.write_text("furniture: table\nseed: 4\n")
    report = tmp_path / "station.json"
    argv = ["station", "--scenario", str(path), "--duration", "0.01", "--json", str(report)]
    assert main(argv) == 0, capsys.readouterr().err
    assert "station table (seed 4, baxter)" in capsys.readouterr().out
    assert set(json.loads(report.read_text())["parts"]) == {"top", "leg0", "leg1", "leg2", "leg3"}
    assert "unknown furniture 'sofa'" in bad(
        capsys, "station", "--scenario", str(path), "--furniture", "sofa"
    )  # and a flag still overrides it


# ---- basis YAML (a Python API: the CLI uses the shipped basis) ------------------------------


def test_an_unreadable_basis_file_is_a_basis_error(tmp_path):
    (tmp_path / "b.yaml").write_bytes(NOT_UTF8)
    with pytest.raises(BasisError, match="cannot be read: it is not UTF-8 text"):
        CausalControlBasis.from_yaml(tmp_path / "b.yaml")
    with pytest.raises(BasisError, match="cannot be read: .*Is a directory"):
        CausalControlBasis.from_yaml(tmp_path)


def test_a_basis_with_an_unregistered_controller_kind_fails_before_any_walkout():
    text = default_basis().to_yaml().replace("kind: pos\n", "kind: teleport\n", 1)
    basis = CausalControlBasis.from_yaml(text)  # kinds are checked where they are run
    with pytest.raises(ControllerError, match="unknown controller kind 'teleport'"):
        estimate(basis, "insert", n=1, fidelity="kinematic", workers=1, progress=False)


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("time_step", 0.0, "time step must be positive, not 0.0"),
        ("time_step", -0.01, "time step must be positive, not -0.01"),
        ("time_step", float("nan"), "time step must be positive, not nan"),
        ("steps", 0, "steps must be a positive integer, not 0"),
        ("steps", -4, "steps must be a positive integer, not -4"),
    ],
)
def test_a_walkout_time_step_or_horizon_out_of_range_is_refused(field, value, message):
    config = WalkoutConfig(fidelity="kinematic", **{field: value})
    with pytest.raises(ControllerError, match=message):
        run_walkouts(config, ["pos ◁ rot"], 1, 0, workers=1, progress=False)


# ---- furniture, controllers, actions, compositions ----------------------------------------


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["compose", "--furniture", "sofa", "--composition", "pos ◁ rot"], "unknown furniture"),
        (["estimate", "insert", "--furniture", "sofa", "--walkouts", "1"], "unknown furniture"),
        (["compose", "--composition", "pos ◁ foo"], "uses 'foo', which the action does not"),
        (["compose", "--action", "glue", "--composition", "pos"], "'glue' is not a connect act"),
        (["estimate", "pick-up"], "unknown connect action 'pick-up'"),
        (["compose", "--composition", "pos ◁◁ rot"], "contains an empty controller name"),
        (["compose", "--composition", "pos <| <| rot"], "contains an empty controller name"),
        (["compose", "--composition", ""], "must not be empty"),
        (["compose", "--composition", "pos, rot"], "is not a valid controller name"),
        (["compose", "--composition", "pos ◁ rot", "--part", "leg9"], "no 'insert' connection"),
        (["compose", "--composition", "pos ◁ rot", "--steps", "-5"], "integer in [1, 100000]"),
        (["compose", "--composition", "pos ◁ rot", "--seed", "-1"], "non-negative integer"),
        (["compose", "--composition", "pos ◁ rot", "--seed", "1.5"], "expected an integer"),
        (["estimate", "insert", "--walkouts", "2.5"], "expected an integer"),
        (["assemble", "swivel_chair", "--trials", "-1"], "an integer in [1, 100000]"),
        (["station", "--duration", "0"], "a number in [0.001, 3600]"),
        (["station", "--duration", "-1"], "a number in [0.001, 3600]"),
        (["station", "--duration", "nan"], "a number in [0.001, 3600], got nan"),
        (["station", "--duration", "1e12"], "a number in [0.001, 3600]"),
        (["estimate", "insert", "--workers", "1000000000000"], "an integer in [1, 1024]"),
        (["estimate", "insert", "--walkouts", "1000000000000"], "an integer in [1, 1000000]"),
        (["assemble", "table", "--trials", "1000000000000"], "an integer in [1, 100000]"),
        (["estimate", "insert", "--ready-noise", "1e300"], "a number in [0, 3.14159]"),
        (["estimate", "insert", "--time-step", "1e-9"], "a number in [1e-06, 1]"),
    ],
)
def test_bad_names_and_numbers_are_one_sentence(capsys, args, message):
    assert message in bad(capsys, "--quiet", *args)


# ---- estimates files (`ccb assemble swivel_chair --estimates FILE`) -------------------------


def shipped(action: str = "insert") -> dict:
    return json.loads((Path(ccb.__file__).parent / "data" / f"estimates_{action}.json").read_text())


def edited(**changes):
    def edit(data):
        for key, value in changes.items():
            if key.startswith("first_"):
                data["estimates"][0][key.removeprefix("first_")] = value
            else:
                data[key] = value
        return data

    return edit


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (edited(first_p_hat=1.5), "p_hat of 'rot ◁ pos' = 1.5 is outside [0, 1]"),
        (edited(first_p_hat=float("nan")), "p_hat"),
        (edited(first_n=-3), "'n' of 'rot ◁ pos' is negative"),
        (edited(version="0.0.1"), "was written by ccb 0.0.1"),
        (edited(version="new"), "not of the form major.minor.patch"),
        (edited(basis_hash="0" * 64), "another basis"),
        (edited(time_step=0.0), "'time_step' must be a positive number, not 0.0"),
        (edited(time_step="fast"), "'time_step' must be a positive number"),
        (lambda data: [data], "must be a JSON object"),
    ],
)
def test_a_bad_estimates_file_is_one_sentence(tmp_path, monkeypatch, capsys, make, message):
    monkeypatch.chdir(tmp_path)
    path = tmp_path / "estimates.json"
    path.write_text(json.dumps(make(shipped())))
    line = bad(capsys, "--quiet", "assemble", "swivel_chair", "--estimates", str(path))
    assert message in line and str(path) in line
    assert not (tmp_path / "runs").exists()  # refused before any trial


def test_two_estimates_files_for_one_action_are_refused(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    a.write_text(json.dumps(shipped()))
    b.write_text(json.dumps(shipped()))
    line = bad(capsys, "--quiet", "assemble", "swivel_chair", "--estimates", str(a), str(b))
    assert (
        line == f"ccb: error: estimates files {a} and {b} are both for 'insert': give one "
        "table per action."
    )
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize("kind", ["directory", "yaml"])
def test_an_estimates_path_that_is_no_json_file(tmp_path, capsys, kind):
    path = tmp_path if kind == "directory" else tmp_path / "e.yaml"
    if kind == "yaml":
        path.write_text("action: insert\n")
    line = bad(capsys, "--quiet", "assemble", "swivel_chair", "--estimates", str(path))
    assert ("cannot be read" if kind == "directory" else "is not valid JSON") in line


# ---- goal scenes (`ccb plan swivel_chair --goal-scene FILE`) ------------------------------


def pose(X: np.ndarray) -> str:
    xyz, rpy = X[:3, 3].tolist(), RollPitchYaw(X[:3, :3]).vector().tolist()
    return f"{{xyz: {xyz}, rpy: {rpy}}}"


def seat_on_base() -> str:
    """A scene with the seat's site on the base's site: a connection the chair lacks."""
    X = site_offsets(CHAIR)
    seat_site = next(s for s in X["seat"] if s.startswith("seat-column"))
    base_site = next(s for s in X["base"] if s.startswith("base-column"))
    X_WB = RigidTransform(RollPitchYaw(0, 0, 0.3), [0.6, 0.1, 0.76]).GetAsMatrix4()
    X_WS = X_WB @ X["base"][base_site] @ np.linalg.inv(X["seat"][seat_site])
    X_WC = RigidTransform([0.3, -0.4, 0.76]).GetAsMatrix4()
    return (
        f"furniture: swivel_chair\nparts:\n  base: {pose(X_WB)}\n  seat: {pose(X_WS)}\n"
        f"  column: {pose(X_WC)}\n"
    )


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (NOT_UTF8, "Cannot read the goal scene"),
        ("furniture: swivel_chair\nparts: {column: 3}\n", "gives part 'column' no 'xyz'"),
        (
            "furniture: swivel_chair\nparts: {column: {xyz: [0, 0], rpy: [0, 0, 0]}}\n",
            "xyz of part 'column' must be a list of three numbers",
        ),
        (
            "furniture: swivel_chair\nparts: {column: {xyz: [0, 0, 0], rpy: north}}\n",
            "rpy of part 'column' must be a list of three numbers",
        ),
        ("furniture: swivel_chair\nparts: hello\n", "needs a non-empty 'parts' mapping"),
        ("SEAT_ON_BASE", "joins 'base' and 'seat', which swivel_chair does not connect"),
    ],
)
def test_a_bad_goal_scene_is_one_sentence(tmp_path, capsys, text, message):
    text = seat_on_base() if text == "SEAT_ON_BASE" else text
    path = tmp_path / "goal.yaml"
    path.write_bytes(text if isinstance(text, bytes) else text.encode())
    assert message in bad(capsys, "plan", "swivel_chair", "--goal-scene", str(path))


def test_a_directory_is_not_a_goal_scene(tmp_path, capsys):
    assert "Is a directory" in bad(capsys, "plan", "swivel_chair", "--goal-scene", str(tmp_path))


# ---- PDDL that pyperplan rejects (ccb.pddl) -----------------------------------------------


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda p: p.replace("(:init", "(:init (connected column sofa)"), "object sofa"),
        (lambda p: p.replace("(:goal", "(:goal (and (flying base)))\n(:spare"), "at end"),
        (lambda p: p[: len(p) // 2], "missing closing parenthesis"),
        (lambda p: "", "the input ended early"),
    ],
)
def test_a_problem_pyperplan_rejects_is_a_short_planning_error(edit, message):
    with pytest.raises(PlanningError, match="pyperplan rejected the PDDL") as info:
        plan_pddl(domain_pddl(), edit(problem_pddl(CHAIR)))
    assert message in str(info.value)
    assert len(str(info.value)) < 250 and "\n" not in str(info.value)  # no parser state dump


# ---- output paths -------------------------------------------------------------------------


def test_an_unwritable_json_path_is_one_sentence(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    path = tmp_path / "file" / "plan.json"
    line = bad(capsys, "plan", "table", "--json", str(path))
    assert line == f"ccb: error: cannot write --json {path}: Not a directory."


def test_an_unwritable_recording_path_meets_the_user_without_a_traceback(tmp_path):
    (tmp_path / "file").write_text("")
    done = subprocess.run(
        [sys.executable, "-m", "ccb.cli", "station", "--duration", "0.01",
         "--record", str(tmp_path / "file" / "station.html")],
        capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert done.returncode == 2 and "Traceback" not in done.stderr
    path = tmp_path / "file" / "station.html"  # refused before Meshcat starts: one line
    assert done.stderr == f"ccb: error: cannot write --record {path}: Not a directory.\n"


# ---- a Dask scheduler address where no scheduler answers --------------------------------


def test_a_port_that_accepts_but_never_answers_fails_in_seconds(capsys):
    # Nobody listening is test_runner's case; a silent listener (another service, a stopped
    # process) made distributed.Client wait forever despite its timeout.
    pytest.importorskip("distributed")
    listener = socket.socket()
    listener.bind(("127.0.0.1", 0))
    listener.listen(8)
    address = f"tcp://127.0.0.1:{listener.getsockname()[1]}"
    try:
        started = time.perf_counter()
        line = bad(
            capsys, "--quiet", "estimate", "insert", "--walkouts", "1", "--scheduler", address
        )
        assert time.perf_counter() - started < 20
    finally:
        listener.close()
    assert line == (
        f"ccb: error: cannot reach the Dask scheduler at {address!r} within 5 s (OSError)."
    )
