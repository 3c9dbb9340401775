"""The station: Baxter, the work table and the furniture simulated for real in Drake."""

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.inverse_kinematics import InverseKinematics
from pydrake.solvers import Solve
from pydrake.systems.analysis import Simulator

from ccb.diagrams.scenario import Scenario, load_scenario
from ccb.diagrams.station import arm_positions, build_station, hold_inputs, sample_placement
from ccb.errors import ScenarioError
from ccb.models.furniture import furniture_names, load_furniture
from ccb.models.robot import load_robot
from ccb.models.robot_plant import control_plant

BAXTER = load_robot("baxter")
SIDES = BAXTER.arm_names  # right, left
RIGHT = BAXTER.arm("right")
NEUTRAL_ARM_Q = RIGHT.neutral
TABLE_TOP = Scenario().workspace().work_table_height


@pytest.fixture(scope="module", params=furniture_names())
def station(request):
    return build_station(Scenario(furniture=request.param, seed=1))


def simulate(station, seconds, setup=None):
    context = station.CreateDefaultContext()
    hold_inputs(station, context)
    if setup:
        setup(context)
    simulator = Simulator(station, context)
    simulator.Initialize()
    simulator.AdvanceTo(seconds)
    return simulator  # it owns the context: keep it alive while the context is used


def test_baxter_has_fourteen_actuated_arm_joints_and_grippers(station):
    plant = station.plant
    actuated = {
        plant.get_joint_actuator(i).joint().name()
        for i in plant.GetJointActuatorIndices(station.robot_instance)
    }
    assert station.robot == BAXTER and SIDES == ("right", "left")
    arm = {n for side in SIDES for n in BAXTER.arm(side).joints}
    fingers = {n for side in SIDES for n in BAXTER.arm(side).fingers.joints}
    assert arm <= actuated and fingers <= actuated
    assert len(actuated) == 18
    for name in arm:
        joint = plant.GetJointByName(name)
        assert joint.position_lower_limits()[0] < joint.position_upper_limits()[0]
        assert joint.velocity_upper_limits()[0] > 0
    assert plant.GetJointByName("right_e1").position_lower_limits()[0] == pytest.approx(-0.05)


def test_every_part_and_frame_exists(station):
    spec = station.spec
    for part in spec.parts:
        assert station.part_body(part.name).name() == part.name
        if not part.fixed:
            station.frame(part.name, "grasp")
    for c in spec.connections:
        station.frame(c.part, c.part_site)
        station.frame(c.target, c.target_site)


def test_holding_still_tracks_the_command_and_parts_stay_on_the_table(station):
    simulator = simulate(station, 2.0)
    context = simulator.get_context()
    for side in SIDES:
        assert np.abs(arm_positions(station, context, side) - BAXTER.arm(side).neutral).max() < 1e-3
    plant_context = station.plant.GetMyContextFromRoot(context)
    for part in station.spec.parts:
        z = station.part_body(part.name).EvalPoseInWorld(plant_context).translation()[2]
        assert z == pytest.approx(TABLE_TOP + part.rest_height, abs=5e-3), part.name


def test_an_active_grasp_weld_makes_the_part_follow_the_gripper(station):
    part = station.spec.free_parts[0].name
    q_up = np.array(NEUTRAL_ARM_Q) + [0, -0.4, 0, 0, 0, 0.4, 0]  # the gripper high above
    start = {}

    def grasp(context):
        # Put the part in the open gripper, as a grasp step leaves it, then weld and move.
        plant_context = station.plant.GetMyMutableContextFromRoot(context)
        for name, q in zip(RIGHT.joints, q_up, strict=True):
            station.plant.GetJointByName(name).set_angle(plant_context, q)
        X_WG = start["X_WG"] = station.gripper_frame("right").CalcPoseInWorld(plant_context)
        X_PG = station.frame(part, "grasp").GetFixedPoseInBodyFrame()
        body = station.part_body(part)
        station.plant.SetFreeBodyPose(plant_context, body, X_WG.multiply(X_PG.inverse()))
        station.welds.grasp(context, "right", part)
        q = q_up + [0.3, -0.2, 0, 0.2, 0, 0, 0]
        station.GetInputPort("right_arm_desired_state").FixValue(context, np.r_[q, np.zeros(7)])

    simulator = simulate(station, 1.5, grasp)
    context = simulator.get_context()
    plant_context = station.plant.GetMyContextFromRoot(context)
    X_WG = station.gripper_frame("right").CalcPoseInWorld(plant_context)
    X_WGrasp = station.frame(part, "grasp").CalcPoseInWorld(plant_context)
    assert np.linalg.norm(X_WG.translation() - X_WGrasp.translation()) < 1e-3
    assert np.linalg.norm(X_WG.translation() - start["X_WG"].translation()) > 0.1  # it moved
    assert station.welds.active(context) == (f"grasp/right/{part}",)


def test_an_active_connection_weld_holds_two_parts_together(station):
    c = station.spec.connections[0]

    def connect(context):
        # Bring the part's site 5 mm and 0.05 rad off its target's, as a connect leaves it.
        plant, plant_context = station.plant, station.plant.GetMyMutableContextFromRoot(context)
        X_WT = station.frame(c.target, c.target_site).CalcPoseInWorld(plant_context)
        X_PS = station.frame(c.part, c.part_site).GetFixedPoseInBodyFrame()
        X_TS = RigidTransform(RollPitchYaw(0.05, 0, 0), [0.005, 0, 0.005])
        X_WP = X_WT.multiply(X_TS).multiply(X_PS.inverse())
        plant.SetFreeBodyPose(plant_context, station.part_body(c.part), X_WP)
        station.welds.connect(context, c.part, c.target)

    simulator = simulate(station, 1.0, connect)
    context = simulator.get_context()
    plant_context = station.plant.GetMyContextFromRoot(context)
    X_WS = station.frame(c.part, c.part_site).CalcPoseInWorld(plant_context)
    X_WT = station.frame(c.target, c.target_site).CalcPoseInWorld(plant_context)
    assert np.linalg.norm(X_WS.translation() - X_WT.translation()) < 2e-3
    assert X_WS.rotation().multiply(X_WT.rotation().inverse()).ToAngleAxis().angle() < 1e-2


def test_default_context_starts_with_every_weld_inactive(station):
    assert station.welds.active(station.CreateDefaultContext()) == ()


def _gripper_can_reach(plant, X_WG) -> bool:
    """IK for the right gripper frame at X_WG, within 2 mm and 0.02 rad."""
    ik = InverseKinematics(plant)
    frame = plant.GetFrameByName(RIGHT.gripper)
    p = X_WG.translation()
    ik.AddPositionConstraint(frame, [0, 0, 0], plant.world_frame(), p - 2e-3, p + 2e-3)
    ik.AddOrientationConstraint(
        frame, RigidTransform().rotation(), plant.world_frame(), X_WG.rotation(), 0.02
    )
    q0 = plant.GetPositions(plant.CreateDefaultContext())
    arm = [plant.GetJointByName(n).position_start() for n in RIGHT.joints]
    rng = np.random.default_rng(0)
    for _ in range(10):  # a local solver: retry from a few perturbed neutral poses
        if Solve(ik.prog(), q0).is_success():
            return True
        q0[arm] = np.array(NEUTRAL_ARM_Q) + rng.uniform(-0.5, 0.5, 7)
    return False


@pytest.mark.parametrize("furniture", furniture_names())
def test_random_placements_are_collision_free_and_reachable(furniture):
    plant = control_plant(BAXTER)
    spec = load_furniture(furniture)
    for seed in range(20):
        scenario = Scenario(furniture=furniture, seed=seed)
        station = build_station(scenario)
        context = station.CreateDefaultContext()
        plant_context = station.plant.GetMyContextFromRoot(context)
        xy = {
            p.name: station.part_body(p.name).EvalPoseInWorld(plant_context).translation()[:2]
            for p in spec.parts
        }
        for a in spec.parts:
            for b in spec.parts:
                if a.name < b.name:
                    gap = np.linalg.norm(xy[a.name] - xy[b.name])
                    assert gap >= a.footprint_radius + b.footprint_radius, (seed, a, b)
        query = station.GetOutputPort("query_object").Eval(context)
        inspector = query.inspector()
        part_ids = {
            station.plant.GetBodyFrameIdOrThrow(station.part_body(p.name).index())
            for p in spec.parts
        }
        for pair in query.ComputePointPairPenetration():
            frames = {inspector.GetFrameId(pair.id_A), inspector.GetFrameId(pair.id_B)}
            assert not frames <= part_ids or pair.depth < 1e-4, (seed, pair.depth)
        for part in spec.free_parts:
            X_WG = station.frame(part.name, "grasp").CalcPoseInWorld(plant_context)
            assert _gripper_can_reach(plant, X_WG), (furniture, seed, part.name)


def test_placement_is_seeded():
    spec = load_furniture("table")
    a = sample_placement(spec, Scenario(furniture="table", seed=4))
    b = sample_placement(spec, Scenario(furniture="table", seed=4))
    c = sample_placement(spec, Scenario(furniture="table", seed=5))
    assert all(a[k].IsExactlyEqualTo(b[k]) for k in a)
    assert not all(a[k].IsExactlyEqualTo(c[k]) for k in a)


@pytest.mark.parametrize(
    ("yaml_text", "message"),
    [
        ("furniture: sofa", "unknown furniture 'sofa'"),
        ("seed: -1", "non-negative"),
        ("plant_config: {time_step: 0.0}", "time step must be positive"),
        ("plant_config: {time_step: -0.01}", "time step must be positive"),
        ("seed: [1, 2", "malformed"),
        ("no_such_key: 3", "malformed"),
    ],
)
def test_bad_scenarios_raise_a_typed_error(yaml_text, message):
    with pytest.raises(ScenarioError, match=message):
        load_scenario(data=yaml_text)


def test_a_missing_scenario_file_is_a_typed_error(tmp_path):
    with pytest.raises(ScenarioError, match="does not exist"):
        load_scenario(tmp_path / "none.yaml")
