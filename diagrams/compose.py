"""A composition of controllers wired into the station, and one run of it.

`build_compose_diagram` adds the controllers and their `NullspaceComposition` to a station,
closing the loop through the arm's PD control: station `<side>_arm_state` → controllers →
composition → station `<side>_arm_desired_state`. Each controller's goal is an exported
input `goal_<name>` (a RigidTransform X_WGoal, or a target angle for screw), and the
controlled frame is the exported input `grasp` (X_GF: the held part's site in the gripper).

`run_compose` drives the held part's site to its target site from a seeded start, stopping
early when the composition meets its objectives or makes bad progress. The start is drawn
as the ready walkouts draw theirs (`ccb.diagrams.walkout.ready_start`: the held site a few
centimetres above its target, as execution's `move ready` leaves it, each joint a little
off), or uniformly within the joint limits, as the paper's walkouts start.
"""

from __future__ import annotations

import numbers
import os
import time
from collections.abc import Mapping

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import ConstantVectorSource

from ccb.checks import is_finite, is_integer
from ccb.composition import Composition
from ccb.controllers import (
    Controller,
    FrameGoal,
    GoalRequest,
    controllers_from_basis,
    goals_for,
)
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.station import (
    StationDiagram,
    _mine,
    arm_positions,
    build_station,
    check_scenario,
)
from ccb.diagrams.walkout import WalkoutConfig, connect_task, ready_start
from ccb.errors import ControllerError, ModelError
from ccb.estimates import STARTS
from ccb.estimators import DEFAULT_READY_NOISE
from ccb.io import check_outputs
from ccb.models.furniture import site_in_gripper
from ccb.models.robot_plant import outboard_bodies
from ccb.systems.composition import (
    STATUS_FIELDS,
    NullspaceComposition,
    add_composition,
    composition_status,
    refuse_witnesses,
)
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics


def _positive_int(value, what: str) -> int:
    """`value` as an int >= 1 (not a bool, not a float), or a ControllerError."""
    if not is_integer(value) or value < 1:
        raise ControllerError(f"{what} must be a positive integer, not {value!r}")
    return int(value)


def _compose_diagram(diagram, where: str) -> ComposeDiagram:
    if not isinstance(diagram, ComposeDiagram):
        raise ControllerError(
            f"{where} takes a ComposeDiagram (build_compose_diagram), not {diagram!r}"
        )
    return diagram


def _rigid(X, what: str) -> RigidTransform:
    if not isinstance(X, RigidTransform) or not np.isfinite(X.GetAsMatrix4()).all():
        raise ControllerError(f"{what} must be a finite RigidTransform, not {X!r}")
    return X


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
    meshcat=None,
) -> ComposeDiagram:
    """The station of `scenario` with `composition` of `controllers` driving the scenario's
    arm (`Scenario.arm`), run by `scenario.composer`.

    Every other arm holds its neutral pose and every gripper stays open.
    """
    composition = Composition.parse(composition)
    scenario = check_scenario(scenario, "build_compose_diagram") or Scenario()
    if not isinstance(controllers, Mapping) or not all(
        isinstance(c, Controller) for c in controllers.values()
    ):
        raise ControllerError("build_compose_diagram's controllers map names to Controllers")
    missing = [n for n in composition.priority if n not in controllers]
    if missing:
        raise ControllerError(f"no controller named {', '.join(map(repr, missing))}")
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario, meshcat))
    kinematics = ArmKinematics(station.robot, scenario.arm_description().name)
    side = kinematics.name
    arm_state = station.GetOutputPort(f"{side}_arm_state")
    added = add_composition(
        builder, composition, controllers, kinematics, arm_state, settings=scenario.composer,
        plant_time_step=scenario.plant_config.time_step,
    )  # fmt: skip
    refuse_witnesses(added, "the station")
    added.export(builder)
    composer, systems = added.composer, added.controllers
    desired = station.GetInputPort(f"{side}_arm_desired_state")
    builder.Connect(composer.GetOutputPort("desired_state"), desired)
    for arm in station.robot.arms:
        if arm.name != side:
            hold = builder.AddSystem(
                ConstantVectorSource(np.r_[arm.neutral, [0.0] * arm.num_joints])
            )
            desired = station.GetInputPort(f"{arm.name}_arm_desired_state")
            builder.Connect(hold.get_output_port(), desired)
        grip = builder.AddSystem(ConstantVectorSource([arm.fingers.open]))
        builder.Connect(
            grip.get_output_port(), station.GetInputPort(f"{arm.name}_gripper_position")
        )
    builder.ExportOutput(composer.GetOutputPort("status"), "status")
    builder.ExportOutput(arm_state, "arm_state")
    diagram = ComposeDiagram(builder, station, composer, systems, kinematics)
    diagram.set_name(f"compose[{composition.label}]")
    return diagram


def put_in_hand(diagram: ComposeDiagram, context, part: str, q: np.ndarray):
    """Set the driven arm to q [rad], the part in its gripper at its grasp, and weld it there."""
    diagram = _compose_diagram(diagram, "put_in_hand")
    station, plant = diagram.station, diagram.station.plant
    q = diagram.kinematics.joints(q, "q")
    side = diagram.kinematics.name
    plant_context = _mine(plant, context)
    for joint, angle in zip(station.arm_joints(side), q, strict=True):
        joint.set_angle(plant_context, angle)
    X_WG = station.gripper_frame(side).CalcPoseInWorld(plant_context)
    X_PG = station.frame(part, "grasp").GetFixedPoseInBodyFrame()
    plant.SetFreeBodyPose(plant_context, station.part_body(part), X_WG.multiply(X_PG.inverse()))
    station.welds.grasp(context, side, part)


def in_collision(
    diagram: ComposeDiagram, context, depth: float = 1e-3, held: str | None = None
) -> bool:
    """Whether any unfiltered pair of geometries penetrates deeper than `depth` [m]. The
    `held` part's pairs with the gripper that holds it do not count: a hand's coarse hull
    can enclose the grasp point (the Panda's by 2.6 mm), and walkouts ignore them too."""
    diagram = _compose_diagram(diagram, "in_collision")
    if not (is_finite(depth) and depth >= 0):
        raise ControllerError(f"the penetration depth must be >= 0 m, not {depth!r}")
    station = diagram.station
    query = station.GetOutputPort("query_object").Eval(_mine(station, context))
    pairs = [p for p in query.ComputePointPairPenetration() if p.depth > depth]
    if held is None or not pairs:
        return bool(pairs)
    plant, inspector = station.plant, query.inspector()
    hand = {
        b.index() for b in outboard_bodies(plant, station.arm_joints(diagram.kinematics.name)[-1])
    }
    part = station.part_body(held).index()

    def body(geometry):
        return plant.GetBodyFromFrameId(inspector.GetFrameId(geometry)).index()

    return any({body(p.id_A), body(p.id_B)} - hand != {part} for p in pairs)


def sample_start(diagram, context, rng, part: str, tries: int = 500) -> np.ndarray:
    """A uniform arm configuration within the limits, collision-free with the part in hand."""
    kin = _compose_diagram(diagram, "sample_start").kinematics
    if not isinstance(rng, np.random.Generator):
        raise ControllerError(f"sampling needs a numpy Generator, not {rng!r}")
    tries = _positive_int(tries, "tries")
    for _ in range(tries):
        q = rng.uniform(kin.q_lo, kin.q_hi)
        put_in_hand(diagram, context, part, q)
        if not in_collision(diagram, context, held=part):
            return q
    raise ModelError(f"no collision-free start with {part!r} in hand in {tries} samples")


def sample_ready_start(
    diagram,
    context,
    rng,
    part: str,
    X_WS: RigidTransform,
    X_GF: RigidTransform,
    angles,
    distance=WalkoutConfig.ready_distance,  # [m] the walkouts' default
    noise: float = DEFAULT_READY_NOISE,
    tries: int = 50,
) -> np.ndarray:
    """A ready start (`ready_start`): the held site (X_GF in the gripper) U[distance] [m]
    above the target site X_WS at its allowed rotation (`angles`) nearest the arm's neutral
    pose, IK seeded there, each joint off by U[-noise, noise] [rad]; collision-free with the
    part in hand. A ModelError after `tries` draws."""
    kin = _compose_diagram(diagram, "sample_ready_start").kinematics
    if not isinstance(rng, np.random.Generator):
        raise ControllerError(f"sampling needs a numpy Generator, not {rng!r}")
    tries = _positive_int(tries, "tries")
    q_seed = np.array(kin.arm.neutral, dtype=float)
    R_WF = kin.gripper_pose(q_seed).multiply(X_GF).rotation().matrix()
    X_WF = RigidTransform(FrameGoal(X_WS.GetAsMatrix4(), angles).nearest(R_WF))
    for _ in range(tries):
        q = ready_start(kin, X_WF, X_GF, q_seed, rng, distance, noise)
        if q is None:
            break  # IK from the same seed fails at every distance alike
        put_in_hand(diagram, context, part, q)
        if not in_collision(diagram, context, held=part):
            return q
    raise ModelError(f"no collision-free ready start with {part!r} in hand in {tries} draws")


def set_goals(diagram: ComposeDiagram, context, goals: Mapping, X_GF: RigidTransform) -> None:
    """Fix the diagram's goal and grasp inputs in `context`: each goal a FrameGoal, or a
    joint angle [rad] for a joint controller (screw)."""
    diagram = _compose_diagram(diagram, "set_goals")
    context = _mine(diagram, context)
    X_GF = _rigid(X_GF, "the grasp X_GF")
    fixed = []
    for name, goal in dict(goals).items():
        if name not in diagram.controllers:
            known = ", ".join(diagram.controllers)
            raise ControllerError(
                f"the diagram has no controller {name!r} to give a goal; it has {known}"
            )
        if diagram.controllers[name].controller.goal_type == "joint":
            if not isinstance(goal, numbers.Real) or isinstance(goal, bool):
                raise ControllerError(f"the goal of {name!r} is a joint angle [rad], not {goal!r}")
            fixed.append((name, [float(goal)]))
        elif isinstance(goal, FrameGoal):
            fixed.append((name, AbstractValue.Make(goal)))
        else:
            raise ControllerError(f"the goal of {name!r} is a FrameGoal, not {goal!r}")
    for name, value in fixed:
        diagram.GetInputPort(f"goal_{name}").FixValue(context, value)
    diagram.GetInputPort("grasp").FixValue(context, X_GF)


def run_until_done(
    diagram: ComposeDiagram, simulator: Simulator, steps: int, record_q: bool = False
) -> dict:
    """Advance until the composition is met, makes bad progress, or has made `steps` updates.

    Returns the composition's status, the potentials φ̃ logged at every update, and the
    wall and simulated seconds; with `record_q`, also the measured arm angles [rad] at every
    plant step (`q`, one row per step).
    """
    diagram = _compose_diagram(diagram, "run_until_done")
    steps = _positive_int(steps, "steps")
    if not isinstance(simulator, Simulator):
        raise ControllerError(f"run_until_done takes a Simulator of the diagram, not {simulator!r}")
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
        head = composition_status(x)
        updates = int(head.updates)
        if updates > len(log):
            log.append([root_context.get_time(), *x[len(STATUS_FIELDS) :]])
        if head.met or head.bad_progress or updates >= steps:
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
    meshcat=None,
    realtime_rate=None,
    starts: str = "ready",
) -> dict:
    """One composition from a seeded start, the part in hand, onto its target site.

    `composition`: a Composition or its label ("pos ◁ rot"); `steps`: the updates at most,
    a positive integer; `part`: the held part's name (None: the action's default);
    `record`: a path for a Meshcat recording, or None; `meshcat`: a pydrake Meshcat
    (e.g. `StartMeshcat()`) to show the run in live, or None; `realtime_rate`: the
    Simulator's target realtime rate (None: 1.0 with a Meshcat, else as fast as possible);
    `starts`: ``ready`` (execution's: `sample_ready_start`, at the scenario's walkout ready
    distance and the walkouts' default noise) or ``uniform`` (the paper's walkouts':
    `sample_start`). Bad arguments are typed errors.
    """
    from ccb.basis import CausalControlBasis, default_basis
    from ccb.diagrams.recording import check_live, start_viewing, viewer, write_recording

    scenario = check_scenario(scenario, "run_compose") or Scenario()
    if basis is not None and not isinstance(basis, CausalControlBasis):
        raise ControllerError(f"the basis must be a CausalControlBasis, not {basis!r}")
    basis = basis or default_basis()
    if not isinstance(action, str) or action not in basis.connect_actions:
        raise ControllerError(f"{action!r} is not a connect action of the basis")
    allowed = basis.causal(action).controllers
    composition = Composition.parse(composition).validate_for(allowed)
    steps = _positive_int(steps, "steps")
    if starts not in STARTS:
        raise ControllerError(f"unknown start distribution {starts!r}; choose uniform or ready")
    if part is not None and not isinstance(part, str):
        raise ControllerError(f"the part must be a part's name, not {part!r}")
    if record is not None and not isinstance(record, str | os.PathLike):
        raise ControllerError(f"a recording is written to a path, not {record!r}")
    realtime_rate = check_live(meshcat, realtime_rate)
    check_outputs({"the recording": record}, ControllerError)
    from ccb.models.furniture import load_furniture

    task = connect_task(load_furniture(scenario.furniture, scenario.furniture_path), action, part)
    controllers = controllers_from_basis(basis, composition.priority)
    drawn_in = viewer(meshcat, record)
    diagram = build_compose_diagram(scenario, composition, controllers, meshcat=drawn_in)
    context = diagram.CreateDefaultContext()
    station = diagram.station
    plant_context = station.plant.GetMyContextFromRoot(context)
    station.frame(task.part, task.part_site)  # a ModelError naming the part or site if unknown
    X_GF = site_in_gripper(station.plant, station.parts[task.part], task.part_site)
    X_WGoal = station.frame(task.target, task.target_site).CalcPoseInWorld(plant_context)
    diagram.kinematics.check_reachable(X_WGoal.translation(), X_GF)
    rng = np.random.default_rng(scenario.seed)
    if starts == "uniform":
        q0 = sample_start(diagram, context, rng, task.part)
    else:
        distance = tuple(scenario.walkout.ready_distance)
        q0 = sample_ready_start(
            diagram, context, rng, task.part, X_WGoal, X_GF, task.angles, distance
        )
    kin = diagram.kinematics
    request = GoalRequest(FrameGoal(X_WGoal.GetAsMatrix4(), task.angles), q0, kin.q_lo, kin.q_hi)
    controllers = {name: system.controller for name, system in diagram.controllers.items()}
    set_goals(diagram, context, goals_for(controllers, request), X_GF)
    simulator = Simulator(diagram, context)
    visualizer = start_viewing(
        simulator, diagram, live=meshcat is not None, record=record, realtime_rate=realtime_rate
    )
    simulator.Initialize()
    result = run_until_done(diagram, simulator, steps)
    q = arm_positions(station, station.GetMyContextFromRoot(context), diagram.kinematics.name)
    result.update(
        action=action,
        composition=composition.label,
        priority=list(composition.priority),
        part=task.part,
        target=task.target,
        seed=scenario.seed,
        steps=steps,
        starts=starts,
        q_start=q0.tolist(),
        q_end=q.tolist(),
    )
    if record:
        result["recording"] = str(record)
        result["recording_bytes"] = write_recording(drawn_in, visualizer, record)
    return result
