"""A composition of controllers wired into the station, and one run of it.

`build_compose_diagram` adds the controllers and their `NullspaceComposition` to a station,
closing the loop through the arm's PD control: station `<side>_arm_state` → controllers →
composition → station `<side>_arm_desired_state`. Each controller's goal is an exported
input `goal_<name>` (a RigidTransform X_WGoal, or a target angle for screw), and the
controlled frame is the exported input `grasp` (X_GF: the held part's site in the gripper).

`run_compose` drives the held part's site to its target site from a seeded random start,
stopping early when the composition meets its objectives or makes bad progress.
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from ccb.composer import ComposerSettings
from ccb.composition import Composition
from ccb.controllers import Controller, FrameGoal, ScrewController, controllers_from_basis
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.station import Station, StationDiagram, build_station
from ccb.diagrams.walkout import connect_task
from ccb.errors import ControllerError, ModelError
from ccb.models.baxter import FINGER_OPEN, NEUTRAL_ARM_Q, SIDES, arm_joint_names
from ccb.systems.composition import NullspaceComposition
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics


class ComposeDiagram(StationDiagram):
    """The station with one composition driving an arm; handles on the parts inside."""

    def __init__(self, builder, station, composition_system, controller_systems, kinematics):
        super().__init__(builder, station)
        self.composition: NullspaceComposition = composition_system
        self.controllers: dict[str, ControllerSystem] = controller_systems
        self.kinematics: ArmKinematics = kinematics


def build_compose_diagram(
    scenario: Scenario,
    composition: Composition,
    controllers: Mapping[str, Controller],
    side: str = "right",
    settings: ComposerSettings | None = None,
    meshcat=None,
) -> ComposeDiagram:
    """The station of `scenario` with `composition` of `controllers` driving the `side` arm.

    The other arm holds Baxter's neutral pose and both grippers stay open.
    """
    missing = [n for n in composition.priority if n not in controllers]
    if missing:
        raise ControllerError(f"no controller named {', '.join(map(repr, missing))}")
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario, meshcat))
    kinematics = ArmKinematics(side)
    composer = builder.AddSystem(
        NullspaceComposition(composition, kinematics, settings, scenario.plant_config.time_step)
    )
    arm_state = station.GetOutputPort(f"{side}_arm_state")
    builder.Connect(arm_state, composer.get_input_port(0))
    systems = {}
    for name in composition.priority:
        system = builder.AddSystem(ControllerSystem(name, controllers[name], kinematics))
        builder.Connect(arm_state, system.GetInputPort("arm_state"))
        builder.Connect(system.GetOutputPort("task"), composer.GetInputPort(f"task_{name}"))
        builder.ExportInput(system.GetInputPort("goal"), f"goal_{name}")
        systems[name] = system
    first, *rest = systems.values()
    grasp = builder.ExportInput(first.GetInputPort("grasp"), "grasp")
    for system in rest:
        builder.ConnectInput(grasp, system.GetInputPort("grasp"))
    desired = station.GetInputPort(f"{side}_arm_desired_state")
    builder.Connect(composer.GetOutputPort("desired_state"), desired)
    for other in SIDES:
        if other != side:
            hold = builder.AddSystem(ConstantVectorSource(np.r_[NEUTRAL_ARM_Q, np.zeros(7)]))
            desired = station.GetInputPort(f"{other}_arm_desired_state")
            builder.Connect(hold.get_output_port(), desired)
        grip = builder.AddSystem(ConstantVectorSource([FINGER_OPEN]))
        builder.Connect(grip.get_output_port(), station.GetInputPort(f"{other}_gripper_position"))
    builder.ExportOutput(composer.GetOutputPort("status"), "status")
    builder.ExportOutput(arm_state, "arm_state")
    diagram = ComposeDiagram(builder, station, composer, systems, kinematics)
    diagram.set_name(f"compose[{composition.label}]")
    return diagram


def site_in_gripper(station: Station, part: str, site: str) -> RigidTransform:
    """X_GF: the part's site F in the gripper frame G when the part is grasped."""
    X_PG = station.frame(part, "grasp").GetFixedPoseInBodyFrame()
    X_PF = station.frame(part, site).GetFixedPoseInBodyFrame()
    return X_PG.InvertAndCompose(X_PF)


def put_in_hand(diagram: ComposeDiagram, context, part: str, q: np.ndarray, side="right"):
    """Set the arm to q [rad], the part in the gripper at its grasp, and weld it there."""
    station, plant = diagram.station, diagram.station.plant
    plant_context = plant.GetMyMutableContextFromRoot(context)
    for name, angle in zip(arm_joint_names(side), q, strict=True):
        plant.GetJointByName(name).set_angle(plant_context, angle)
    X_WG = station.gripper_frame(side).CalcPoseInWorld(plant_context)
    X_PG = station.frame(part, "grasp").GetFixedPoseInBodyFrame()
    plant.SetFreeBodyPose(plant_context, station.part_body(part), X_WG.multiply(X_PG.inverse()))
    station.welds.grasp(context, side, part)


def in_collision(diagram: ComposeDiagram, context, depth: float = 1e-3) -> bool:
    """Whether any unfiltered pair of geometries penetrates deeper than `depth` [m]."""
    query = diagram.station.GetOutputPort("query_object").Eval(
        diagram.station.GetMyContextFromRoot(context)
    )
    return any(p.depth > depth for p in query.ComputePointPairPenetration())


def sample_start(diagram, context, rng, part: str, side="right", tries: int = 500) -> np.ndarray:
    """A uniform arm configuration within the limits, collision-free with the part in hand."""
    kin = diagram.kinematics
    for _ in range(tries):
        q = rng.uniform(kin.q_lo, kin.q_hi)
        put_in_hand(diagram, context, part, q, side)
        if not in_collision(diagram, context):
            return q
    raise ModelError(f"no collision-free start with {part!r} in hand in {tries} samples")


def goals_for(
    diagram: ComposeDiagram, X_WGoal: RigidTransform, q_start, q_goal_wrist=None, angles=None
):
    """Each controller's goal: a FrameGoal at X_WGoal with the site's allowed `angles` [deg]
    about z (None: exact; (): any) for frame controllers; for screw q_init + θ [rad]."""
    goals = {}
    for name, system in diagram.controllers.items():
        c = system.controller
        if c.goal_type == "joint":
            kin = diagram.kinematics
            j = c.joint
            if q_goal_wrist is not None:
                goals[name] = float(q_goal_wrist)
            elif isinstance(c, ScrewController):
                goals[name] = c.goal_from(float(q_start[j]), kin.q_lo[j], kin.q_hi[j])
            else:
                raise ControllerError(f"controller {name!r} needs a joint goal")
        else:
            goals[name] = FrameGoal(X_WGoal.GetAsMatrix4(), angles)
    return goals


def set_goals(diagram: ComposeDiagram, context, goals: Mapping, X_GF: RigidTransform) -> None:
    """Fix the diagram's goal and grasp inputs in `context`."""
    for name, goal in goals.items():
        port = diagram.GetInputPort(f"goal_{name}")
        port.FixValue(context, [goal] if isinstance(goal, float) else AbstractValue.Make(goal))
    diagram.GetInputPort("grasp").FixValue(context, X_GF)


def run_until_done(
    diagram: ComposeDiagram, simulator: Simulator, steps: int, record_q: bool = False
) -> dict:
    """Advance until the composition is met, makes bad progress, or has made `steps` updates.

    Returns the composition's status, the potentials φ̃ logged at every update, and the
    wall and simulated seconds; with `record_q`, also the measured arm angles [rad] at every
    plant step (`q`, one row per step).
    """
    context = simulator.get_context()
    composer = diagram.composition
    sub = composer.GetMyContextFromRoot(context)
    log: list[list[float]] = []
    names = composer.composition.priority
    q_log: list[np.ndarray] = []
    arm_state = diagram.GetOutputPort("arm_state")
    n = diagram.kinematics.num_joints

    def monitor(root_context):
        if record_q:
            q_log.append(arm_state.Eval(root_context)[:n].copy())
        x = composer.GetOutputPort("status").Eval(sub)
        updates = int(x[3])
        if updates > len(log):
            log.append([root_context.get_time(), *x[4:]])
        if x[1] or x[2] or updates >= steps:
            return EventStatus.ReachedTermination(composer, "done")
        return EventStatus.DidNothing()

    simulator.set_monitor(monitor)
    t0 = context.get_time()
    started = time.perf_counter()
    simulator.AdvanceTo(t0 + (steps + 1) * composer.period)
    status = composer.status(context)
    status.update(
        wall_s=time.perf_counter() - started,
        sim_s=context.get_time() - t0,
        log={
            "t": [row[0] for row in log],
            **{c: [row[1 + i] for row in log] for i, c in enumerate(names)},
        },
    )
    if record_q:
        status["q"] = np.array(q_log)
    return status


def run_compose(
    scenario: Scenario,
    action: str,
    composition: Composition,
    basis=None,
    steps: int = 300,
    part: str | None = None,
    record=None,
) -> dict:
    """One composition from a seeded random start, the part in hand, onto its target site."""
    from ccb.basis import default_basis
    from ccb.diagrams.recording import find_visualizer, start_meshcat, write_recording

    basis = basis or default_basis()
    allowed = basis.causal(action).controllers if action in basis.connect_actions else None
    if allowed is None:
        raise ControllerError(f"{action!r} is not a connect action of the basis")
    composition.validate_for(allowed)
    if steps < 1:
        raise ControllerError(f"steps must be a positive integer, not {steps!r}")
    from ccb.models.furniture import load_furniture

    task = connect_task(load_furniture(scenario.furniture), action, part)
    controllers = controllers_from_basis(basis, composition.priority)
    meshcat = start_meshcat() if record else None
    diagram = build_compose_diagram(scenario, composition, controllers, meshcat=meshcat)
    context = diagram.CreateDefaultContext()
    rng = np.random.default_rng(scenario.seed)
    q0 = sample_start(diagram, context, rng, task.part)
    station = diagram.station
    plant_context = station.plant.GetMyContextFromRoot(context)
    X_GF = site_in_gripper(station, task.part, task.part_site)
    X_WGoal = station.frame(task.target, task.target_site).CalcPoseInWorld(plant_context)
    diagram.kinematics.check_reachable(X_WGoal.translation(), X_GF)
    set_goals(diagram, context, goals_for(diagram, X_WGoal, q0, angles=task.angles), X_GF)
    simulator = Simulator(diagram, context)
    visualizer = find_visualizer(diagram)
    if visualizer is not None:
        visualizer.StartRecording(False)
    simulator.Initialize()
    result = run_until_done(diagram, simulator, steps)
    q = station.GetOutputPort("right_arm_state").Eval(station.GetMyContextFromRoot(context))[:7]
    result.update(
        action=action,
        composition=composition.label,
        priority=list(composition.priority),
        part=task.part,
        target=task.target,
        seed=scenario.seed,
        steps=steps,
        q_start=q0.tolist(),
        q_end=q.tolist(),
    )
    if record:
        result["recording"] = str(record)
        result["recording_bytes"] = write_recording(meshcat, visualizer, record)
    return result
