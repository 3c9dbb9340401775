"""The assembly: plan with pyperplan, select compositions, execute on the station (Fig. 2).

`build_assembly_diagram` wires the station, one `pose` composition for the moves, one
NullspaceComposition per composition the plan may use (its controllers' goals and grasp come
from the supervisor), a PortSwitch (the `manipulation` package's idiom) that lets the
supervisor pick which composition drives the right arm, and the supervisor itself.

`run_trial` plans, selects (a lookup in the estimates), executes until the supervisor is
done, and applies the welds the supervisor requests between controller periods (welds are
plant parameters, which systems cannot write). `ccb.diagrams.trials.run_trials` repeats it.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import numpy as np
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, PortSwitch

from ccb.basis import default_basis
from ccb.composer import ComposerSettings
from ccb.composition import Composition
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.station import StationDiagram, build_station
from ccb.errors import EstimatesError, ExecutionError
from ccb.models.baxter import NEUTRAL_ARM_Q, arm_joint_names
from ccb.pddl import plan as pddl_plan
from ccb.systems.composition import NullspaceComposition
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics
from ccb.systems.supervisor import JOINT, POSE, Supervisor, SupervisorSettings, move_controllers


class AssemblyDiagram(StationDiagram):
    """The station, the compositions, the switch and the supervisor."""

    def __init__(self, builder, station, supervisor, compositions):
        super().__init__(builder, station)
        self.supervisor: Supervisor = supervisor
        self.compositions: dict[Composition, NullspaceComposition] = compositions


def build_assembly_diagram(
    scenario: Scenario,
    plan,
    ranked: dict,
    basis=None,
    settings: SupervisorSettings | None = None,
    meshcat=None,
) -> AssemblyDiagram:
    """The assembly of `plan` with `ranked[action]` = [(composition, p̂), ...] best first."""
    basis = basis or default_basis()
    settings = settings or SupervisorSettings()
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario, meshcat))
    kinematics = ArmKinematics("right")
    used = [JOINT, POSE]
    attempts = settings.max_connect_attempts if settings.retry == "next" else 1
    for options in ranked.values():
        for composition, _ in options[:attempts]:
            if composition not in used:
                used.append(composition)
    slots = {c: i for i, c in enumerate(used)}
    switch = builder.AddSystem(PortSwitch(14))
    switch_ports = [switch.DeclareInputPort(f"composition_{i}") for i in slots.values()]
    supervisor = builder.AddSystem(
        Supervisor(
            station,
            plan,
            basis,
            ranked,
            slots,
            kinematics,
            settings,
            switch_indices=[port.get_index() for port in switch_ports],
        )  # fmt: skip
    )
    arm_state = station.GetOutputPort("right_arm_state")
    composer_settings = ComposerSettings(period=settings.period)
    systems = {}
    for composition, i in slots.items():
        composer = builder.AddSystem(
            NullspaceComposition(composition, kinematics, composer_settings)
        )
        composer.set_name(f"composition_{i}[{composition.label}]")
        builder.Connect(arm_state, composer.GetInputPort("arm_state"))
        builder.Connect(supervisor.GetOutputPort(f"step_{i}"), composer.GetInputPort("step"))
        controllers = move_controllers(basis, composition.priority)
        for name in composition.priority:
            system = builder.AddSystem(
                ControllerSystem(f"{name}_{i}", controllers[name], kinematics)
            )
            builder.Connect(arm_state, system.GetInputPort("arm_state"))
            builder.Connect(
                supervisor.GetOutputPort(f"goal_{i}_{name}"), system.GetInputPort("goal")
            )
            builder.Connect(supervisor.GetOutputPort(f"grasp_{i}"), system.GetInputPort("grasp"))
            builder.Connect(system.GetOutputPort("task"), composer.GetInputPort(f"task_{name}"))
        builder.Connect(composer.GetOutputPort("status"), supervisor.GetInputPort(f"status_{i}"))
        builder.Connect(composer.GetOutputPort("desired_state"), switch_ports[i])
        systems[composition] = composer
    builder.Connect(supervisor.GetOutputPort("selector"), switch.get_port_selector_input_port())
    builder.Connect(switch.get_output_port(), station.GetInputPort("right_arm_desired_state"))
    builder.Connect(
        supervisor.GetOutputPort("gripper_position"), station.GetInputPort("right_gripper_position")
    )
    builder.Connect(station.GetOutputPort("body_poses"), supervisor.GetInputPort("body_poses"))
    builder.Connect(arm_state, supervisor.GetInputPort("arm_state"))
    hold = builder.AddSystem(ConstantVectorSource(np.r_[NEUTRAL_ARM_Q, np.zeros(7)]))
    builder.Connect(hold.get_output_port(), station.GetInputPort("left_arm_desired_state"))
    left = builder.AddSystem(ConstantVectorSource([0.0]))
    builder.Connect(left.get_output_port(), station.GetInputPort("left_gripper_position"))
    diagram = AssemblyDiagram(builder, station, supervisor, systems)
    diagram.set_name(f"assembly_{scenario.furniture}")
    return diagram


def rank_compositions(basis, plan, estimates=None) -> tuple[dict, float]:
    """For every connect action of the plan, its compositions best first with p̂ (a lookup).

    Returns (ranked, selection seconds). Without estimates for an action, the basis order.
    """
    started = time.perf_counter()
    ranked = {}
    for action in {a.name for a in plan.actions}:
        if action not in basis.connect_actions:
            continue
        table = (estimates or {}).get(action)
        if table is None:
            raise EstimatesError(f"no transition-probability estimates for action {action!r}")
        ranked[action] = [(e.composition, e.p_hat) for e in table.ranked()]
    return ranked, time.perf_counter() - started


@dataclass(frozen=True)
class Fault:
    """A fault injected when the supervisor's log first shows an event containing `when`.

    kind: "bump" turns the arm's joints by `magnitude` [rad] at once (the held part moves
    with it: a part displaced before connection); "drop" releases the grasp weld and puts the
    part 5 cm below the fingers (a part dropped in transport).
    """

    when: str
    kind: str
    magnitude: float = 0.05  # [rad]

    def apply(self, diagram, context) -> None:
        station, plant = diagram.station, diagram.station.plant
        plant_context = plant.GetMyMutableContextFromRoot(context)
        held = [n.split("/")[2] for n in station.welds.active(context) if n.startswith("grasp/")]
        X_WG = station.gripper_frame("right").CalcPoseInWorld(plant_context)
        X_GP = {
            p: X_WG.InvertAndCompose(station.part_body(p).EvalPoseInWorld(plant_context))
            for p in held
        }
        if self.kind == "bump":
            for name in arm_joint_names("right"):
                joint = plant.GetJointByName(name)
                joint.set_angle(plant_context, joint.get_angle(plant_context) + self.magnitude)
            X_WG = station.gripper_frame("right").CalcPoseInWorld(plant_context)
            for part, X in X_GP.items():  # the held part moves with the hand
                plant.SetFreeBodyPose(plant_context, station.part_body(part), X_WG.multiply(X))
        elif self.kind == "drop":
            for part, X in X_GP.items():  # out of the fingers, 5 cm below them
                station.welds.grasp(context, "right", part, False)
                below = RigidTransform([0.0, 0.0, -0.05]).multiply(X_WG.multiply(X))
                plant.SetFreeBodyPose(plant_context, station.part_body(part), below)
        else:
            raise ExecutionError(f"unknown fault kind {self.kind!r}; use bump or drop")


def run_trial(
    scenario: Scenario,
    estimates: dict,
    basis=None,
    settings: SupervisorSettings | None = None,
    record=None,
    max_sim_s: float = 400.0,
    faults=(),
) -> dict:
    """Plan, select and execute one assembly; returns the trial's row for Tables III-IV.

    `faults` are injected as the supervisor's log reaches them (see `Fault`)."""
    from ccb.diagrams.recording import find_visualizer, start_meshcat, write_recording
    from ccb.models.furniture import load_furniture

    basis = basis or default_basis()
    spec = load_furniture(scenario.furniture)
    plan = pddl_plan(spec)
    ranked, selection_s = rank_compositions(basis, plan, estimates)
    meshcat = start_meshcat() if record else None
    diagram = build_assembly_diagram(scenario, plan, ranked, basis, settings, meshcat)
    context = diagram.CreateDefaultContext()
    simulator = Simulator(diagram, context)
    visualizer = find_visualizer(diagram)
    if visualizer is not None:
        visualizer.StartRecording(False)
    simulator.Initialize()
    supervisor, welds = diagram.supervisor, diagram.station.welds
    period = supervisor.settings.period
    sup_context = supervisor.GetMyContextFromRoot(context)
    requested_port = supervisor.GetOutputPort("welds")
    active: frozenset = frozenset()
    pending = list(faults)
    started = time.perf_counter()
    while not supervisor.state(context).done and context.get_time() < max_sim_s:
        simulator.AdvanceTo(context.get_time() + period)
        for fault in list(pending):
            if any(fault.when in text for _, text in supervisor.state(context).events):
                fault.apply(diagram, simulator.get_mutable_context())
                pending.remove(fault)
        requested = requested_port.Eval(sup_context)
        if requested != active:
            for name in requested - active:
                welds.set(simulator.get_mutable_context(), name, True)
            for name in active - requested:
                welds.set(simulator.get_mutable_context(), name, False)
            active = requested
    execution_s = time.perf_counter() - started
    state = supervisor.state(context)
    result = {
        "seed": scenario.seed,
        "plan": [str(a) for a in plan.actions],
        "connects": [asdict(c) for c in state.connects],
        "success": bool(state.success),
        "failure": state.failure or (None if state.done else "time-out"),
        "planning_s": plan.planning_s,
        "selection_s": selection_s,
        "execution_s": execution_s,
        "sim_s": context.get_time(),
        "events": state.events,
    }
    if record:
        result["recording"] = str(record)
        result["recording_bytes"] = write_recording(meshcat, visualizer, record)
    return result


def summarize(trials: list[dict]) -> dict:
    """The paper's Table III/IV rows over trials."""
    attempts = [a for t in trials for c in t["connects"] for a in c["attempts"]]
    first = [c["attempts"][0]["success"] for t in trials for c in t["connects"] if c["attempts"]]
    p_hats = [c["p_hat"] for t in trials for c in t["connects"] if c["p_hat"] is not None]

    def mean(key):
        return float(np.mean([t[key] for t in trials])) if trials else float("nan")

    return {
        "trials": len(trials),
        "connect_success_rate": float(np.mean([a["success"] for a in attempts]))
        if attempts
        else None,
        "first_attempt_success_rate": float(np.mean(first)) if first else None,
        "mean_p_hat": float(np.mean(p_hats)) if p_hats else None,
        "task_success_rate": mean("success") if trials else None,
        "planning_s": mean("planning_s"),
        "selection_s": mean("selection_s"),
        "execution_s": mean("execution_s"),
        "sim_s": mean("sim_s"),
    }
