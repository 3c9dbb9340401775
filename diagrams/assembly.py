"""The assembly: plan with pyperplan, select compositions, execute on the station (Fig. 2).

`build_assembly_diagram` wires the station, one `pose` composition for the moves, one
NullspaceComposition per composition the plan may use (its controllers' goals and grasp come
from the supervisor), a PortSwitch (the `manipulation` package's idiom) that lets the
supervisor pick which composition drives its arm (`Scenario.arm`; every other arm holds
still), and the supervisor itself.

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
from ccb.composition import Composition
from ccb.diagrams.scenario import Scenario
from ccb.diagrams.station import StationDiagram, build_station
from ccb.errors import CcbError, EstimatesError, ExecutionError
from ccb.pddl import plan as pddl_plan
from ccb.systems.composition import NullspaceComposition, add_composition, refuse_witnesses
from ccb.systems.events import EventMatch
from ccb.systems.kinematics import ArmKinematics
from ccb.systems.supervisor import JOINT, POSE, Supervisor, move_controllers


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
    meshcat=None,
    selector=None,
) -> AssemblyDiagram:
    """The assembly of `plan` with `ranked[action]` = [(composition, p̂), ...] best first;
    with an online `selector` (`OnlineSelector`), every composition of `ranked` gets a slot.
    The compositions run by `scenario.composer`, the supervisor by `scenario.supervisor`."""
    basis = basis or default_basis()
    settings = scenario.supervisor
    builder = DiagramBuilder()
    station = builder.AddSystem(build_station(scenario, meshcat))
    kinematics = ArmKinematics(station.robot, scenario.arm_description().name)
    arm = kinematics.name
    used = [JOINT, POSE]
    attempts = settings.max_connect_attempts if settings.retry == "next" else 1
    if selector is not None:  # any composition may come first
        attempts = max(len(options) for options in ranked.values())
    for options in ranked.values():
        for composition, _ in options[:attempts]:
            if composition not in used:
                used.append(composition)
    slots = {c: i for i, c in enumerate(used)}
    switch = builder.AddSystem(PortSwitch(2 * kinematics.num_joints))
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
            selector=selector,
            period=scenario.composer.period,
        )  # fmt: skip
    )
    arm_state = station.GetOutputPort(f"{arm}_arm_state")
    composer_settings = scenario.composer
    systems = {}
    for composition, i in slots.items():
        added = add_composition(
            builder, composition, move_controllers(basis, composition.priority), kinematics,
            arm_state, settings=composer_settings,
            plant_time_step=scenario.plant_config.time_step, suffix=f"_{i}",
        )  # fmt: skip
        refuse_witnesses(added, "the assembly")
        composer = added.composer
        composer.set_name(f"composition_{i}[{composition.label}]")
        builder.Connect(supervisor.GetOutputPort(f"step_{i}"), composer.GetInputPort("step"))
        for name, port in added.goal_inputs.items():
            builder.Connect(supervisor.GetOutputPort(f"goal_{i}_{name}"), port)
        for port in added.grasp_inputs:
            builder.Connect(supervisor.GetOutputPort(f"grasp_{i}"), port)
        builder.Connect(composer.GetOutputPort("status"), supervisor.GetInputPort(f"status_{i}"))
        builder.Connect(composer.GetOutputPort("desired_state"), switch_ports[i])
        systems[composition] = composer
    builder.Connect(supervisor.GetOutputPort("selector"), switch.get_port_selector_input_port())
    builder.Connect(switch.get_output_port(), station.GetInputPort(f"{arm}_arm_desired_state"))
    gripper = station.GetInputPort(f"{arm}_gripper_position")
    builder.Connect(supervisor.GetOutputPort("gripper_position"), gripper)
    builder.Connect(station.GetOutputPort("body_poses"), supervisor.GetInputPort("body_poses"))
    builder.Connect(arm_state, supervisor.GetInputPort("arm_state"))
    for other in station.robot.arms:  # every other arm holds its neutral pose, closed
        if other.name == arm:
            continue
        hold = builder.AddSystem(
            ConstantVectorSource(np.r_[other.neutral, [0.0] * other.num_joints])
        )
        builder.Connect(
            hold.get_output_port(), station.GetInputPort(f"{other.name}_arm_desired_state")
        )
        closed = builder.AddSystem(ConstantVectorSource([other.fingers.closed]))
        builder.Connect(
            closed.get_output_port(), station.GetInputPort(f"{other.name}_gripper_position")
        )
    diagram = AssemblyDiagram(builder, station, supervisor, systems)
    diagram.set_name(f"assembly_{scenario.furniture}")
    return diagram


def rank_compositions(basis, plan, estimates=None) -> tuple[dict, dict]:
    """For every connect action of the plan, its compositions best first with p̂ (a lookup).

    Returns (ranked, {action: selection seconds}).
    """
    ranked, seconds = {}, {}
    for action in sorted({a.name for a in plan.actions}):
        if action not in basis.connect_actions:
            continue
        started = time.perf_counter()
        table = (estimates or {}).get(action)
        if table is None:
            raise EstimatesError(f"no transition-probability estimates for action {action!r}")
        ranked[action] = [(e.composition, e.p_hat) for e in table.ranked()]
        seconds[action] = time.perf_counter() - started
    return ranked, seconds


class OnlineSelector:
    """Selection by online walkouts (the paper's third estimator): at a connect action's
    first attempt, one walkout of every composition of the action from the current state,
    in the walkout plant (`ccb.diagrams.walkout`, dynamic), ranked by Eq. 1's score, then
    fewer updates. A walkout is deterministic given its state, so one per composition is the
    estimate. Its workers (one per held part, their simulators built) are made up front, so
    the selection time is the walkouts' alone. The walkouts run as the scenario's execution
    does: its composer settings, robot and arm."""

    def __init__(self, scenario: Scenario, furniture, basis, plan, fidelity: str = "dynamic"):
        from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker

        self._basis, self._workers = basis, {}
        for a in plan.actions:
            if a.name in basis.connect_actions and (a.name, a.args[0]) not in self._workers:
                config = WalkoutConfig.from_scenario(
                    scenario, furniture, a.name, part=a.args[0], fidelity=fidelity
                )
                worker = WalkoutWorker(config, basis)
                for composition in basis.action_space(a.name):
                    worker.prepare(composition)
                self._workers[(a.name, a.args[0])] = worker

    def __call__(self, action, q: np.ndarray, X_WS: RigidTransform) -> tuple[list, float]:
        """([(composition, p̂), ...] best first, seconds) from arm angles q [rad] and the
        target site's pose X_WS."""
        started = time.perf_counter()
        worker = self._workers[(action.name, action.args[0])]
        try:
            start = worker.start_at(q, X_WS)
        except CcbError:  # no goal configuration from here: no composition is preferred
            start = None
        scored = []
        for composition in self._basis.action_space(action.name):
            r = worker.run(composition, start=start) if start is not None else None
            score, updates = (r.score, r.updates) if r is not None else (0.0, 0)
            scored.append((-score, updates, composition.label, composition, score))
        ranked = [(c, p) for *_, c, p in sorted(scored, key=lambda x: x[:3])]
        return ranked, time.perf_counter() - started


@dataclass(frozen=True)
class Fault:
    """A fault injected when the supervisor first records an event `when` matches.

    when: an `EventMatch.parse` text, ``[(<action>)] [<step or event>]``: a step's start as
    the log writes it (``"(insert column base) compose"``; ``"connect"``, any action's), an
    event kind (``"(insert seat column) connected"``), or an action alone (its first event); an
    ExecutionError for any other text.
    kind: "bump" turns the arm's joints at once, each by `magnitude` [rad], or with a `seed`
    by U[-magnitude, magnitude] drawn from it (the held part moves with the hand: a part
    displaced before connection; at "<action> compose" it is the start distribution of the
    walkouts' ready starts); "drop" releases the grasp weld: the part falls from where it
    is (a part dropped in transport); "knock" slides the free `part` by `magnitude` [m]
    along the world x axis, or along a seeded random horizontal direction (a part knocked
    out of place: when it is the next pick-up, its grasp, already planned, closes on nothing).
    """

    when: str
    kind: str
    magnitude: float = 0.05  # [rad] bump, [m] knock
    seed: int | None = None
    part: str = ""  # the part a knock moves

    def __post_init__(self):
        """Raise ExecutionError when `when` is not an event to wait for."""
        self.event_match()

    def event_match(self) -> EventMatch:
        """The events `when` matches."""
        return EventMatch.parse(self.when)

    def apply(self, diagram, context) -> None:
        """Inject the fault into the assembly's `context` (plant state and welds)."""
        station, plant = diagram.station, diagram.station.plant
        arm = diagram.supervisor.kinematics.name
        plant_context = plant.GetMyMutableContextFromRoot(context)
        held = [weld.part for weld in station.welds.grasped(context)]
        X_WG = station.gripper_frame(arm).CalcPoseInWorld(plant_context)
        X_GP = {
            p: X_WG.InvertAndCompose(station.part_body(p).EvalPoseInWorld(plant_context))
            for p in held
        }
        if self.kind == "bump":
            names = station.robot.arm(arm).joints
            m = self.magnitude
            dq = (
                [m] * len(names)
                if self.seed is None
                else np.random.default_rng(self.seed).uniform(-m, m, len(names))
            )
            for name, d in zip(names, dq, strict=True):
                joint = plant.GetJointByName(name)
                lo, hi = joint.position_lower_limit(), joint.position_upper_limit()
                joint.set_angle(
                    plant_context, float(np.clip(joint.get_angle(plant_context) + d, lo, hi))
                )
            X_WG = station.gripper_frame(arm).CalcPoseInWorld(plant_context)
            for part, X in X_GP.items():  # the held part moves with the hand
                plant.SetFreeBodyPose(plant_context, station.part_body(part), X_WG.multiply(X))
        elif self.kind == "drop":
            for part in X_GP:  # out of the fingers: it falls from where it is
                station.welds.grasp(context, arm, part, False)
        elif self.kind == "knock":
            body = station.part_body(self.part)
            X_WP = body.EvalPoseInWorld(plant_context)
            yaw = 0.0 if self.seed is None else np.random.default_rng(self.seed).uniform(0, 6.3)
            shift = self.magnitude * np.array([np.cos(yaw), np.sin(yaw), 0.0])
            plant.SetFreeBodyPose(
                plant_context, body, RigidTransform(X_WP.rotation(), X_WP.translation() + shift)
            )
        else:
            raise ExecutionError(f"unknown fault kind {self.kind!r}; use bump, drop or knock")


def run_trial(
    scenario: Scenario,
    estimates: dict,
    basis=None,
    record=None,
    max_sim_s: float = 400.0,
    faults=(),
    method: str = "estimates",
    meshcat=None,
    realtime_rate=None,
    on_event=None,
) -> dict:
    """Plan, select and execute one assembly; returns the trial's row for Tables III-IV.

    `method` "estimates" selects by a lookup in `estimates` ({action: EstimateTable});
    "online" by walkouts from the current state at each connect (`OnlineSelector`;
    `estimates` is unused); "conditioned" by the state-conditioned P̂ at every connect
    attempt, among the compositions and the recovery chains (`ConditionedSelector`;
    `estimates` is `fit_conditioned`'s {action: Trained}, None: fitted on the shipped
    records; `ccb.diagrams.selection`). `faults` are injected as the supervisor's events
    reach them (see `Fault`). `meshcat`: a pydrake Meshcat (e.g. `StartMeshcat()`) to show
    the trial in live, or None; `realtime_rate`: the Simulator's target realtime rate (None:
    1.0 with a Meshcat, else as fast as possible). `on_event(event)`, if given, is called
    with each supervisor `Event` as it happens (a progress bar's hook)."""
    from ccb.diagrams.recording import check_live, start_viewing, viewer, write_recording
    from ccb.models.furniture import load_furniture

    realtime_rate = check_live(meshcat, realtime_rate)
    basis = basis or default_basis()
    spec = load_furniture(scenario.furniture, scenario.furniture_path)
    plan = pddl_plan(spec, basis=basis)
    selector, lookup_s = None, {}
    connects = sorted({a.name for a in plan.actions} & set(basis.connect_actions))
    if method == "online":
        selector = OnlineSelector(scenario, spec, basis, plan)
    elif method == "conditioned":
        from ccb.diagrams.selection import ConditionedSelector, fit_conditioned

        if estimates is None:
            estimates = fit_conditioned(basis, connects, robot=scenario.robot_arm())
        selector = ConditionedSelector(scenario, spec, basis, plan, estimates)
    elif method == "estimates":
        ranked, lookup_s = rank_compositions(basis, plan, estimates)
    else:
        raise ExecutionError(
            f"unknown selection method {method!r}; use estimates, online or conditioned"
        )
    if selector is not None:  # every composition may be chosen: each gets a slot
        ranked = {a: [(c, None) for c in basis.action_space(a)] for a in connects}
    drawn_in = viewer(meshcat, record)
    diagram = build_assembly_diagram(scenario, plan, ranked, basis, drawn_in, selector)
    context = diagram.CreateDefaultContext()
    simulator = Simulator(diagram, context)
    visualizer = start_viewing(
        simulator, diagram, live=meshcat is not None, record=record, realtime_rate=realtime_rate
    )
    simulator.Initialize()
    supervisor, welds = diagram.supervisor, diagram.station.welds
    period = supervisor.period
    sup_context = supervisor.GetMyContextFromRoot(context)
    requested_port = supervisor.GetOutputPort("welds")
    active: frozenset = frozenset()
    pending, applied, seen = [(f, f.event_match()) for f in faults], [], 0
    started = time.perf_counter()
    while not supervisor.state(context).done and context.get_time() < max_sim_s:
        simulator.AdvanceTo(context.get_time() + period)
        requested = requested_port.Eval(sup_context)
        if requested != active:
            for name in requested - active:
                welds.set(simulator.get_mutable_context(), name, True)
            for name in active - requested:
                welds.set(simulator.get_mutable_context(), name, False)
            active = requested
        events = supervisor.state(context).events
        new, seen = events[seen:], len(events)
        for event in new if on_event is not None else ():
            on_event(event)
        moved = False  # the arm, by a bump at a compose step's start
        for fault, match in list(pending):  # after the welds: a drop releases a grasp just made
            if any(map(match, new)):
                fault.apply(diagram, simulator.get_mutable_context())
                pending.remove((fault, match))
                applied.append({**asdict(fault), "t": round(context.get_time(), 3)})
                moved |= fault.kind == "bump" and getattr(match.step, "kind", "") == "compose"
        # After the faults: the attempt starts from the arm they left (a bump at the compose
        # step's start lands after the update that started it). A selection of every
        # attempt reads it; otherwise the composition starts again from it.
        if supervisor.reselects:
            supervisor.select_pending(simulator.get_mutable_context())
        elif moved:
            supervisor.restart_composition(simulator.get_mutable_context())
    execution_s = time.perf_counter() - started
    state = supervisor.state(context)
    connects = [asdict(c) for c in state.connects]
    for c in connects:
        if c["selection_s"] is None:
            c["selection_s"] = lookup_s.get(c["action"].strip("()").split()[0])
    if selector is None:
        selection_s = sum(lookup_s.values())
    else:  # online selection runs inside execution: count it once, as selection
        selection_s = sum(c["selection_s"] or 0.0 for c in connects)
        execution_s -= selection_s
    result = {
        "seed": scenario.seed,
        "plan": [str(a) for a in plan.actions],
        "method": method,
        "connects": connects,
        "success": bool(state.success),
        "failure": state.failure or (None if state.done else "time-out"),
        "planning_s": plan.planning_s,
        "selection_s": selection_s,
        "execution_s": execution_s,
        "sim_s": context.get_time(),
        "events": state.log,
        "faults": applied,  # the injected faults, with the time [s] each was applied
    }
    if record:
        result["recording"] = str(record)
        result["recording_bytes"] = write_recording(drawn_in, visualizer, record)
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
