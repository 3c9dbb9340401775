"""Robots as descriptions (`ccb.models.robot`): Baxter's two arms, the Panda, and a third
robot written here as one YAML file (example-robot-data's UR5, without fingers), each
through the layers that take a robot: the compiled arm chain, the station, walkouts and a
composition; and the refusals: a malformed description, an unknown robot or arm, and
estimates made on another robot."""

import dataclasses
import json
import math
import re
import textwrap
from pathlib import Path

import numpy as np
import pytest
from clitools import ccb, refused
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import JacobianWrtVariable
from pydrake.systems.analysis import Simulator

from ccb.basis import default_basis
from ccb.diagrams.compose import run_compose
from ccb.diagrams.runner import run_walkouts
from ccb.diagrams.scenario import Scenario, load_scenario
from ccb.diagrams.station import (
    arm_positions,
    build_station,
    hold_inputs,
    run_station,
    station_report,
)
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import MAX_MESSAGE, EstimatesError, ModelError, ScenarioError
from ccb.estimates import EstimateTable, default_estimates_path, load_estimates
from ccb.models.robot import DEFAULT_ROBOT, load_robot, robot_names
from ccb.stats import Outcome
from ccb.systems.kinematics import ArmKinematics

# The UR5 of example-robot-data, as the README's how-to writes it: six joints, no fingers.
# Its URDF welds base_link to a `world` link, which the description's base_pose replaces.
# tool0 is the flange frame, z out of the flange; G sits 0.15 m further out, where a tool's
# fingertips would be, so that a part held at its grasp point clears the wrist. Its base
# stands level with the table top, at its near edge; the parts lie within 0.75 m of it.
README = Path(__file__).resolve().parent.parent / "README.md"


def _readme_robot() -> str:
    """The README's robot description: its YAML block that starts with `name: ur5`."""
    text = README.read_text(encoding="utf-8")
    blocks = re.findall(r"\n( *)```yaml[^\n]*\n(.*?)\n\1```", text, re.S)
    (block,) = [text for _, text in blocks if text.lstrip().startswith("name: ur5")]
    return textwrap.dedent(block) + "\n"


UR5 = _readme_robot()
ARMS = [("baxter", "right"), ("baxter", "left"), ("panda", "panda"), ("ur5", "ur5")]


@pytest.fixture(scope="module")
def ur5_yaml(tmp_path_factory):
    path = tmp_path_factory.mktemp("robots") / "ur5.yaml"
    path.write_text(UR5)
    return path


def robot_ref(name: str, ur5_yaml) -> str:
    """A shipped robot's name, or the test's UR5 by its path."""
    return str(ur5_yaml) if name == "ur5" else name


def test_the_shipped_robots_load_and_baxter_is_the_default():
    assert {"baxter", "panda"} <= set(robot_names()) and DEFAULT_ROBOT == "baxter"
    baxter, panda = load_robot("baxter"), load_robot("panda")
    assert baxter.arm_names == ("right", "left") and panda.arm_names == ("panda",)
    right = baxter.arm(None)  # the first arm
    assert right.name == "right" and right.gripper == "right_gripper" and right.num_joints == 7
    assert right.fingers.open == 0.020833 and (right.kp, right.kd) == (400.0, 40.0)
    assert right.neutral == [0.0, -0.55, 0.0, 0.75, 0.0, 1.26, 0.0]
    assert right.fingers.opening_for(0.03) == pytest.approx((0.03 - 0.001 - 0.0065) / 2)
    assert right.fingers.opening_for(1.0) == right.fingers.open
    assert right.fingers.opening_for(0.0) == right.fingers.closed
    assert baxter.fingerprint != panda.fingerprint
    assert load_robot(baxter) is baxter and load_robot(baxter.source) == baxter


# ---- the compiled chain, on every arm ------------------------------------------------------


@pytest.mark.parametrize(("robot", "arm"), ARMS, ids=[f"{r}-{a}" for r, a in ARMS])
def test_the_compiled_chain_matches_drake_on_the_control_plant(robot, arm, ur5_yaml):
    kin = ArmKinematics(robot_ref(robot, ur5_yaml), arm)
    assert kin.name == arm and kin.robot.name == robot
    plant, ctx = kin.plant, kin.plant.CreateDefaultContext()
    gripper = plant.GetFrameByName(kin.arm.gripper)
    joints = [plant.GetJointByName(n) for n in kin.arm.joints]
    columns = [j.velocity_start() for j in joints]
    q_all = plant.GetPositions(ctx)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(20):
        q = rng.uniform(kin.q_lo, kin.q_hi)
        X_GF = RigidTransform(
            RollPitchYaw(rng.uniform(-math.pi, math.pi, 3)), rng.normal(0, 0.1, 3)
        )
        for joint, value in zip(joints, q, strict=True):
            q_all[joint.position_start()] = value
        plant.SetPositions(ctx, q_all)
        X_WF = gripper.CalcPoseInWorld(ctx).multiply(X_GF)
        J = plant.CalcJacobianSpatialVelocity(
            ctx, JacobianWrtVariable.kV, gripper, X_GF.translation(),
            plant.world_frame(), plant.world_frame(),
        )[:, columns]  # fmt: skip
        frame = kin.frame_state(q, X_GF)
        worst = max(
            worst,
            np.abs(frame.R_WF - X_WF.rotation().matrix()).max(),
            np.abs(frame.p_WF - X_WF.translation()).max(),
            np.abs(frame.J_WF - J).max(),
        )
    assert frame.J_WF.shape == (6, kin.num_joints)
    assert worst < 1e-9


def test_the_ur5s_gripper_frame_points_out_of_the_tool(ur5_yaml):
    """G is tool0 moved 0.15 m along its z; tool0's z points from the wrist out through the
    flange (the URDF's ee_link points its x there instead)."""
    kin = ArmKinematics(str(ur5_yaml))
    plant, ctx = kin.plant, kin.plant.CreateDefaultContext()
    assert kin.arm.gripper == "ccb_ur5_gripper" and kin.num_joints == 6
    rng = np.random.default_rng(2)
    for q in rng.uniform(kin.q_lo, kin.q_hi, (5, 6)):
        plant.SetPositions(ctx, q)
        X_WG = kin.gripper_pose(q)
        p_wrist = plant.GetFrameByName("wrist_3_link").CalcPoseInWorld(ctx).translation()
        p_tool = plant.GetFrameByName("tool0").CalcPoseInWorld(ctx).translation()
        z = X_WG.rotation().matrix()[:, 2]
        out = (p_tool - p_wrist) / np.linalg.norm(p_tool - p_wrist)
        assert out @ z == pytest.approx(1.0, abs=1e-9)
        assert X_WG.translation() == pytest.approx(p_tool + 0.15 * z, abs=1e-12)
        x_ee = plant.GetFrameByName("ee_link").CalcPoseInWorld(ctx).rotation().matrix()[:, 0]
        assert x_ee @ z == pytest.approx(1.0, abs=1e-9)


# ---- stations ------------------------------------------------------------------------------


def test_a_panda_station_holds_still():
    station = build_station(Scenario(robot="panda"))
    assert station.robot.name == "panda"
    inputs = {station.get_input_port(i).get_name() for i in range(station.num_input_ports())}
    assert inputs == {"panda_arm_desired_state", "panda_gripper_position"}
    assert station.HasOutputPort("panda_arm_state")
    arm = station.robot.arm()
    assert [j.name() for j in station.arm_joints()] == arm.joints
    assert station.gripper_frame().name() == "panda_hand_tcp"
    assert station.welds.names[0] == "grasp/panda/column"
    context = station.CreateDefaultContext()
    hold_inputs(station, context, {"panda": arm.neutral})
    simulator = Simulator(station, context)
    simulator.Initialize()
    simulator.AdvanceTo(0.5)
    assert np.abs(arm_positions(station, context) - arm.neutral).max() < 1e-3
    plant, plant_context = station.plant, station.plant.GetMyContextFromRoot(context)
    for name, sign in zip(arm.fingers.joints, arm.fingers.signs, strict=True):
        travel = plant.GetJointByName(name).get_translation(plant_context)
        assert travel == pytest.approx(sign * arm.fingers.open, abs=1e-3)
    table_top = arm.workspace.work_table_height
    for part in station.spec.parts:
        z = station.part_body(part.name).EvalPoseInWorld(plant_context).translation()[2]
        assert z == pytest.approx(table_top + part.rest_height, abs=5e-3), part.name
    assert station_report(station, context)["robot"] == "panda"


def test_the_scenario_takes_the_work_table_and_placement_from_the_arm():
    panda = load_scenario(robot="panda")
    w = panda.workspace()
    assert w == load_robot("panda").arm().workspace
    assert w.work_table_x != Scenario().workspace().work_table_x  # the Panda's, not Baxter's
    left = load_scenario(data="arm: left\nplacement: {clearance: 0.05}\n")
    p = left.workspace().placement
    assert p.y == [0.10, 0.75] and p.clearance == 0.05  # the left arm's, one key overridden
    assert Scenario(work_table_x=0.7).workspace().work_table_x == 0.7


# ---- walkouts on the Panda -----------------------------------------------------------------


def same(a, b) -> bool:
    """Two walkouts alike but for their wall time."""
    return a == dataclasses.replace(b, seconds=a.seconds)


@pytest.mark.parametrize("fidelity", ["dynamic", "kinematic"])
def test_panda_walkouts_end_in_an_outcome_and_repeat_for_their_seed(fidelity):
    config = WalkoutConfig(robot="panda", fidelity=fidelity, steps=80)
    assert config.arm == "panda" and config.robot == load_robot("panda")
    worker = WalkoutWorker(config)
    assert worker.kinematics.name == "panda" and worker.kinematics.num_joints == 7
    results = [worker.run("pos ◁ rot", i, seed=5) for i in range(3)]
    for r in results:
        assert r.outcome in (Outcome.MET, Outcome.BAD_PROGRESS, Outcome.PARTIAL), r.error
        assert r.error is None and 0 < r.updates <= 80 and math.isfinite(r.phi_end)
    again = [worker.run("pos ◁ rot", i, seed=5) for i in reversed(range(3))][::-1]
    assert all(map(same, results, again))  # the worker's reused simulation keeps no state
    fresh = run_walkouts(config, ["pos ◁ rot"], 3, seed=5, workers=1, progress=False)
    assert all(map(same, results, fresh))


def test_a_panda_screw_walkout_turns_the_pandas_wrist():
    worker = WalkoutWorker(
        WalkoutConfig(furniture="table", action="screw", robot="panda", fidelity="kinematic")
    )
    r = worker.run("screw ◁ pos ◁ rot", 0, seed=1)
    assert r.outcome is not Outcome.FAILED and r.error is None


def test_a_checkpoint_of_another_robot_is_not_resumed(tmp_path):
    checkpoint = tmp_path / "walkouts.ckpt.jsonl"
    panda = WalkoutConfig(robot="panda", fidelity="kinematic", steps=20)
    run_walkouts(panda, ["pos ◁ rot"], 2, seed=0, workers=1, progress=False, checkpoint=checkpoint)
    baxter = WalkoutConfig(fidelity="kinematic", steps=20)
    with pytest.raises(EstimatesError, match="robot"):
        run_walkouts(
            baxter, ["pos ◁ rot"], 2, seed=0, workers=1, progress=False, checkpoint=checkpoint,
            resume=True,
        )  # fmt: skip


# ---- a third robot, from one YAML file -----------------------------------------------------


def test_a_robot_described_in_one_yaml_builds_a_station_and_runs_a_composition(ur5_yaml):
    scenario = Scenario(robot=str(ur5_yaml))
    report = run_station(scenario, duration=0.3)
    assert report["robot"] == "ur5" and report["arm_hold_error_rad"] < 1e-3
    result = run_compose(scenario, "insert", "pos ◁ rot", steps=60)
    assert result["met"] or result["bad_progress"] or result["updates"] == 60
    assert result["faults"] == 0 and math.isfinite(result["phi"])
    assert result["phi"] < result["phi_start"]  # it moved the part towards its target
    assert len(result["q_end"]) == 6


def test_a_six_joint_arm_gets_an_assembly_diagram_with_six_angle_joint_goals(ur5_yaml):
    from ccb.diagrams.assembly import build_assembly_diagram
    from ccb.models.furniture import load_furniture
    from ccb.pddl import plan

    scenario, basis = Scenario(robot=str(ur5_yaml)), default_basis()
    found = plan(load_furniture("swivel_chair"), basis=basis)
    ranked = {"insert": [(c, 0.5) for c in basis.action_space("insert")]}  # any order
    diagram = build_assembly_diagram(scenario, found, ranked, basis)
    supervisor = diagram.supervisor
    assert supervisor.GetOutputPort("goal_0_joint").size() == 6  # the moves' joint goal
    assert supervisor.GetInputPort("arm_state").size() == 12
    diagram.CreateDefaultContext()


def test_the_third_robot_walks_out(ur5_yaml):
    worker = WalkoutWorker(WalkoutConfig(robot=str(ur5_yaml), fidelity="dynamic", steps=60))
    r = worker.run("rot ◁ pos", 0, seed=0)
    assert r.outcome is not Outcome.FAILED and r.error is None
    assert same(r, worker.run("rot ◁ pos", 0, seed=0))


# ---- refusals --------------------------------------------------------------------------------


def one_sentence(error: pytest.ExceptionInfo) -> str:
    text = str(error.value)
    assert "\n" not in text and len(text) <= MAX_MESSAGE
    return text


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("name: [unclosed\n", "is not valid YAML at line 2"),
        ("- just\n- a list\n", "must be a mapping"),
        ("name: x\ncolour: red\n", "malformed: The fields ['colour'] were unknown"),
        ("name: x\narms: 3\n", "malformed"),
        ("model: m.urdf\nbase_frame: b\narms: []\n", "a robot description needs a name"),
        ("name: x\nmodel: m.urdf\nbase_frame: b\n", "robot 'x' has no arms"),
    ],
)
def test_a_malformed_description_is_one_sentence(tmp_path, text, message):
    path = tmp_path / "robot.yaml"
    path.write_text(text)
    with pytest.raises(ModelError) as error:
        load_robot(path)
    assert message in one_sentence(error)
    with pytest.raises(ScenarioError, match="robot"):
        Scenario(robot=str(path)).validate()


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda t: t.replace("wrist_1_joint,", ""), "must name 6 or 7 distinct joints"),
        (lambda t: t.replace("-1.57, 0.0]", "-1.57]"), "must be 6 finite angles"),
        (lambda t: t.replace("signs: []", "signs: [1.0]"), "need a sign (1 or -1) for each"),
        (
            lambda t: t.replace("    neutral:", "    kp: .inf\n    neutral:"),
            "kp of arm 'ur5' of robot 'ur5' must be positive",
        ),
        (lambda t: t.replace("signs: []}", "signs: [], kd: 0.0}"), "positive gains"),
        (lambda t: t.replace("work_table_size: [0.6, 1.2]", "work_table_size: [0.6]"), "size"),
        (
            lambda t: t.replace("x: [0.30, 0.65]", "x: [0.30]"),
            "placement.x of arm 'ur5' of robot 'ur5' must be two",
        ),
        (lambda t: t.replace("{xyz: [0.0, 0.0, 0.76]}", "{xyz: [0.0, .nan, 0.76]}"), "base_pose"),
    ],
)
def test_a_description_out_of_range_names_its_field(tmp_path, edit, message):
    path = tmp_path / "ur5.yaml"
    path.write_text(edit(UR5))
    with pytest.raises(ModelError) as error:
        load_robot(path)
    assert message in one_sentence(error) and "ur5" in str(error.value)


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("wrist_3_joint]", "wrist_4_joint]", "has no joint 'wrist_4_joint'"),
        ("gripper_frame: tool0", "gripper_frame: hand", "has no gripper frame 'hand'"),
        ("base_frame: base_link", "base_frame: pedestal", "has no base frame 'pedestal'"),
    ],
)
def test_a_description_naming_what_its_model_lacks_is_one_sentence(tmp_path, old, new, message):
    path = tmp_path / "ur5.yaml"
    path.write_text(UR5.replace(old, new))
    with pytest.raises(ModelError) as error:
        ArmKinematics(str(path))
    assert f"the model of robot 'ur5' {message}" in one_sentence(error)


def test_an_unknown_robot_or_arm_is_one_sentence():
    with pytest.raises(ModelError) as error:
        load_robot("nope")
    assert one_sentence(error) == (
        f"unknown robot 'nope'; choose one of {', '.join(robot_names())}, or a YAML file"
    )
    with pytest.raises(ModelError) as error:
        ArmKinematics("panda", "left")
    assert one_sentence(error) == "robot 'panda' has no arm 'left'; it has: panda"
    with pytest.raises(ScenarioError, match="unknown robot 'nope'"):
        load_scenario(robot="nope")
    with pytest.raises(ScenarioError, match="robot 'baxter' has no arm 'middle'"):
        load_scenario(arm="middle")
    with pytest.raises(ModelError, match="unknown robot 'nope'"):
        WalkoutConfig(robot="nope")


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--robot", "nope"), ("unknown robot 'nope'", ", ".join(robot_names()))),
        (("--robot", "panda", "--arm", "left"), ("robot 'panda' has no arm 'left'",)),
        (("--robot", "/no/such/robot.yaml"), ("'/no/such/robot.yaml' is not a file",)),
    ],
)
def test_the_cli_refuses_an_unknown_robot_or_arm_in_one_line(args, words):
    line = refused(ccb("station", *args, "--duration", "0.01", timeout=120), *words)
    assert line.startswith("ccb: error: ")


VERBS = {
    "station": ("--duration", "0.01"),
    "compose": ("--composition", "pos ◁ rot"),
    "estimate": ("insert", "--walkouts", "1"),
    "plan": ("table",),
    "assemble": ("table",),
    "bench": ("--quick",),
}


@pytest.mark.parametrize("verb", VERBS)
def test_every_verb_takes_a_robot_and_refuses_an_arm_it_lacks(verb, tmp_path):
    out = tmp_path / "out.json"
    args = (verb, *VERBS[verb], "--robot", "panda", "--arm", "left", "--json", str(out))
    refused(ccb(*args, timeout=120), "robot 'panda' has no arm 'left'; it has: panda")
    assert not out.exists()


@pytest.mark.parametrize("verb", VERBS)
def test_every_verb_refuses_an_empty_robot_rather_than_taking_baxter(verb, tmp_path):
    args = (verb, *VERBS[verb], "--robot", "", "--json", str(tmp_path / "out.json"))
    refused(ccb(*args, timeout=120), "unknown robot ''")


def test_plan_records_the_robot_its_plan_was_checked_for(tmp_path):
    reports = {}
    for robot, arm in (("panda", "panda"), ("baxter", "left")):
        out = tmp_path / f"{robot}.json"
        run = ccb("plan", "swivel_chair", "--robot", robot, "--arm", arm, "--json", str(out))
        assert run.returncode == 0, run.stderr
        reports[robot] = json.loads(out.read_text())
        assert reports[robot].pop("robot") == f"{robot}/{arm}"
        del reports[robot]["planning_s"], reports[robot]["wall_s"]
    assert reports["panda"] == reports["baxter"]  # the plan does not depend on the robot
    assert len(reports["panda"]["plan"]) > 0


def test_a_robot_file_is_not_overwritten_by_an_output(ur5_yaml):
    before = ur5_yaml.read_text()
    refused(
        ccb("plan", "table", "--robot", str(ur5_yaml), "--json", str(ur5_yaml), timeout=120),
        "--json",
        "--robot",
    )
    assert ur5_yaml.read_text() == before


# ---- estimates belong to a robot's arm -----------------------------------------------------


def test_estimates_of_another_robot_are_refused():
    baxter = default_estimates_path("insert")
    assert baxter.name == "estimates_insert_ready.json" and baxter.exists()
    assert EstimateTable.load(baxter, robot="baxter/right").robot == "baxter/right"
    with pytest.raises(EstimatesError, match="made on robot 'baxter/right', not 'panda/panda'"):
        EstimateTable.load(baxter, robot="panda/panda")
    basis = default_basis()
    with pytest.raises(EstimatesError, match="not 'panda/panda'"):
        load_estimates(basis, ["insert"], [baxter], robot="panda/panda")
    other = default_estimates_path("insert", robot="ur5/ur5")
    assert other.name == "estimates_insert_ready_ur5_ur5.json" and not other.exists()
    with pytest.raises(EstimatesError, match="no estimates for action 'insert' on ur5/ur5"):
        load_estimates(basis, ["insert"], robot="ur5/ur5")
    assert default_estimates_path("screw", "uniform", "baxter/left").name == (
        "estimates_screw_baxter_left.json"
    )


@pytest.mark.parametrize("piece", ["swivel_chair", "table"])
def test_the_panda_assembles_a_piece_with_its_shipped_estimates(piece):
    from ccb.diagrams.trials import run_trials

    report = run_trials(piece, 1, 0, robot="panda", progress=False)
    (trial,) = report["trials"]
    assert trial["success"], trial["failure"]
    connects = trial["connects"]
    assert len(connects) == (2 if piece == "swivel_chair" else 4)
    assert all(c["attempts"][0]["success"] for c in connects)
    assert all(0.9 < c["p_hat"] <= 1.0 for c in connects)  # the Panda's tables, not Baxter's


def test_a_panda_composes_a_screw_holding_a_leg_its_hand_hull_encloses():
    # The Panda hand's convex hull reaches 2.6 mm into a leg held at its grasp: that pair is
    # the grasp itself, not a collision, so a start exists and the composition runs.
    scenario = load_scenario(robot="panda", furniture="table")
    r = run_compose(scenario, "screw", "pos ◁ rot ◁ screw", steps=60)
    assert r["part"] == "leg0" and r["met"], r
