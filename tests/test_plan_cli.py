"""Site poses through Drake, goals inferred from example scenes, and `ccb plan`."""

import json
import subprocess
import sys

import numpy as np
import pytest
from clitools import ccb, refused
from pydrake.math import RigidTransform, RollPitchYaw, RotationMatrix
from pydrake.multibody.plant import MultibodyPlant

from ccb.cli import main
from ccb.diagrams.scene import goal_from_scene, site_offsets, site_poses
from ccb.errors import ModelError, PlanningError
from ccb.models.furniture import add_furniture, load_furniture, make_parser
from ccb.pddl import domain_pddl, plan_pddl, problem_pddl

CHAIR = load_furniture("swivel_chair")
COLUMN_BASE, SEAT_COLUMN = CHAIR.connections
X_WBASE = RigidTransform(RollPitchYaw(0, 0, 0.3), [0.6, 0.1, 0.76]).GetAsMatrix4()


def assembled_chair() -> dict[str, np.ndarray]:
    """Part poses X_WP with each moving site on its target site (the seat turned 90°)."""
    X = site_offsets(CHAIR)
    X_WC = (
        X_WBASE
        @ X["base"][COLUMN_BASE.target_site]
        @ np.linalg.inv(X["column"][COLUMN_BASE.part_site])
    )
    X_WSEAT = (
        X_WC
        @ X["column"][SEAT_COLUMN.target_site]
        @ RigidTransform(RotationMatrix.MakeZRotation(np.pi / 2)).GetAsMatrix4()
        @ np.linalg.inv(X["seat"][SEAT_COLUMN.part_site])
    )
    return {"base": X_WBASE, "column": X_WC, "seat": X_WSEAT}


def write_scene(path, poses, furniture="swivel_chair"):
    lines = [f"furniture: {furniture}", "parts:"]
    for part, X in poses.items():
        xyz = X[:3, 3].tolist()
        rpy = RollPitchYaw(X[:3, :3]).vector().tolist()
        lines.append(f"  {part}: {{xyz: {xyz}, rpy: {rpy}}}")
    path.write_text("\n".join(lines) + "\n")
    return path


def on_table(x, y, yaw=0.0):
    return RigidTransform(RollPitchYaw(0, 0, yaw), [x, y, 0.76]).GetAsMatrix4()


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_site_poses_match_drake_frames():
    rng = np.random.default_rng(0)
    plant = MultibodyPlant(time_step=0.0)
    instances = add_furniture(plant, make_parser(plant), CHAIR)
    plant.Finalize()
    context = plant.CreateDefaultContext()
    poses = {}
    for part, instance in instances.items():
        X_WP = RigidTransform(RollPitchYaw(*rng.uniform(-3, 3, 3)), rng.uniform(-1, 1, 3))
        (body,) = plant.GetBodyIndices(instance)
        plant.SetFreeBodyPose(context, plant.get_body(body), X_WP)
        poses[part] = X_WP
    sites = site_poses(CHAIR, poses)
    assert len(sites) == 4
    for (part, site), X_WS in sites.items():
        frame = plant.GetFrameByName(site, instances[part])
        np.testing.assert_allclose(X_WS, frame.CalcPoseInWorld(context).GetAsMatrix4(), atol=1e-12)
    assert site_offsets(CHAIR) is site_offsets(CHAIR)  # cached
    with pytest.raises(ModelError, match="no part 'leg0'"):
        site_poses(CHAIR, {"leg0": np.eye(4)})


def test_assembled_chair_scene_shows_both_connections(tmp_path):
    path = write_scene(tmp_path / "chair.yaml", assembled_chair())
    assert goal_from_scene(CHAIR, path) == (("column", "base"), ("seat", "column"))


def test_partial_chair_plans_the_column_only(tmp_path, capsys):
    poses = {**assembled_chair(), "seat": on_table(0.3, -0.4, 1.0)}
    path = write_scene(tmp_path / "partial.yaml", poses)
    assert goal_from_scene(CHAIR, path) == (("column", "base"),)
    out_json = tmp_path / "plan.json"
    code, out, err = run(
        capsys, "plan", "swivel_chair", "--goal-scene", str(path), "--json", str(out_json)
    )
    assert code == 0, err
    assert out.splitlines()[:2] == ["(pick-up column)", "(insert column base)"]
    assert " ms" in out.splitlines()[2]
    report = json.loads(out_json.read_text())
    assert report["furniture"] == "swivel_chair"
    assert report["plan"] == ["(pick-up column)", "(insert column base)"]
    assert report["goal"] == [["column", "base"]]
    assert 0 < report["planning_s"] < 10


def test_a_part_left_out_of_the_scene_is_connected_to_nothing(tmp_path):
    poses = assembled_chair()
    del poses["seat"]
    assert goal_from_scene(CHAIR, write_scene(tmp_path / "g.yaml", poses)) == (("column", "base"),)


def test_plan_table_has_eight_actions(tmp_path, capsys):
    code, out, err = run(capsys, "plan", "table", "--json", str(tmp_path / "t.json"))
    assert code == 0, err
    report = json.loads((tmp_path / "t.json").read_text())
    assert len(report["plan"]) == 8 and len(out.splitlines()) == 9
    assert sorted(report["plan"][1::2]) == [f"(screw leg{i} top)" for i in range(4)]
    assert {"furniture", "plan", "planning_s"} <= set(report)


def bad_scene(case: str) -> tuple[dict[str, np.ndarray], str]:
    """Part poses and the furniture name of a goal scene that cannot give a goal."""
    if case == "apart":
        return {
            "base": on_table(0.5, 0.3),
            "column": on_table(0.5, 0),
            "seat": on_table(0.5, -0.3),
        }, "swivel_chair"
    if case == "unknown part":
        return {**assembled_chair(), "leg0": np.eye(4)}, "swivel_chair"
    return assembled_chair(), "table"


@pytest.mark.parametrize(
    ("case", "message"),
    [
        ("unknown part", "places 'leg0', which is not a part of swivel_chair"),
        ("wrong furniture", "shows the furniture 'table', not 'swivel_chair'"),
        ("apart", "shows no connection"),
    ],
)
def test_bad_goal_scenes_are_one_sentence(tmp_path, capsys, case, message):
    poses, furniture = bad_scene(case)
    path = write_scene(tmp_path / "bad.yaml", poses, furniture)
    with pytest.raises(PlanningError, match=message):
        goal_from_scene(CHAIR, path)
    code, out, err = run(capsys, "plan", "swivel_chair", "--goal-scene", str(path))
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1 and message in err


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("furniture: [unclosed\n", "is not valid YAML at line 2, column 1: expected ',' or ']'"),
        ("furniture: swivel_chair\n", "needs a non-empty 'parts' mapping"),
    ],
)
def test_malformed_goal_scene_exits_2(tmp_path, capsys, text, message):
    (tmp_path / "bad.yaml").write_text(text)
    code, _, err = run(capsys, "plan", "swivel_chair", "--goal-scene", str(tmp_path / "bad.yaml"))
    assert code == 2 and len(err.strip().splitlines()) == 1 and message in err


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["plan", "sofa"], "unknown furniture 'sofa'"),
        (["plan", "table", "--goal-scene", "/nonexistent.yaml"], "Cannot read the goal scene"),
    ],
)
def test_bad_plan_input_is_one_line_and_exit_2(args, message):
    out = subprocess.run(
        [sys.executable, "-m", "ccb.cli", *args], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr
    lines = out.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]


def test_plan_writes_the_domain_generated_from_the_basis(tmp_path):
    domain, report = tmp_path / "new" / "assembly.pddl", tmp_path / "plan.json"
    out = ccb("plan", "table", "--domain-out", str(domain), "--json", str(report))
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines()[-1] == f"domain: {domain}"
    text = domain.read_text(encoding="utf-8")
    assert text == domain_pddl() and "(:action screw" in text
    found = plan_pddl(text, problem_pddl(load_furniture("table")))
    assert [str(a) for a in found.actions] == json.loads(report.read_text())["plan"]


@pytest.mark.parametrize(
    ("where", "words"),
    [
        (lambda tmp: tmp, ("--domain-out", "is a directory")),
        (lambda tmp: tmp / "plan.json", ("--json and --domain-out are one file",)),
        (lambda tmp: tmp / "file" / "d.pddl", ("--domain-out",)),  # below a file
    ],
)
def test_a_domain_path_that_cannot_be_written_is_one_sentence(tmp_path, where, words):
    (tmp_path / "file").write_text("")
    out = ccb(
        "plan", "table", "--domain-out", str(where(tmp_path)), "--json", str(tmp_path / "plan.json")
    )
    refused(out, *words)
    assert out.stdout == "" and not (tmp_path / "plan.json").exists()
