"""The supervisor: a LeafSystem that steps the plan's temporal graphs on the station.

Every controller period it advances a state machine over the plan's actions, each expanded
into its temporal graph (Fig. 5 of the paper, from the causal control basis). Its `Mode` is
the kind of step running, between `START` (an action about to start) and `DONE` or `FAILED`;
each step kind has one handler (`ccb.systems.steps`):

- `gripper_open` / `gripper_close`: command the fingers (closing to the part's grip width);
  closing requests the grasp weld when the gripper frame is within `grasp_tolerance` of the
  part's grasp frame, and otherwise is a grasp that closed on nothing: the pick-up restarts;
- `move <target>`: the `pose` controller drives a frame to a pose set when the step starts:
  `pre_grasp` (the grasp pose backed off along the approach), `grasp`, `post_grasp` (lifted),
  `ready` (the held part's site above its target site, along the target's axis);
- `compose`: the composition selected for the action drives the held part's site onto the
  target site (goals: the site with its allowed angles; screw: the wrist turned by θ); with
  a selector of every attempt (conditioned selection) the entry may be a recovery chain,
  the escape's joint move to the ready configuration and then a composition;
- `connect`: the connection check of the IKEA environment (`ccb.connection`, our strict
  tolerances). On success it requests the connection weld (the grasp weld goes at the
  `gripper_open` after it); on failure it goes back to the action's first move and retries,
  with the same composition or the next best (a selector of every attempt: its best at the
  new state of the entries that have not failed).

The basis's `controller` and `action` steps have no handler: the supervisor raises a
ValueError when one starts.

Every step has a time-out. A part that leaves the hand while held, or a target that leaves
its place, restarts from the action that handles it (pick-up again), a bounded number of
times; then the trial fails and the supervisor stops. After any other action than the
pick-up the gripper backs off along its approach (`RETREAT`) before the next action.

Every step start and outcome is a typed `ccb.systems.events.Event` in the state's `events`;
`SupervisorState.log` is their readable text.

Drake's weld constraints are plant parameters, which a system cannot write into another
system's context: the supervisor *requests* welds on its `welds` output (names built by the
station's `Welds` API) and the assembly loop (`ccb.diagrams.assembly`) applies them between
controller periods.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, InputPortIndex, LeafSystem

from ccb.checks import is_finite
from ccb.composition import Composition
from ccb.controllers import FrameGoal, JointController, controllers_from_basis
from ccb.errors import ControllerError, ExecutionError
from ccb.models.furniture import site_in_gripper
from ccb.settings import CONTROLLER_PERIOD, SupervisorSettings
from ccb.systems.composition import STATUS_FIELDS, CompositionStatus, composition_status
from ccb.systems.events import ConnectRecord, Event, EventKind
from ccb.systems.steps import HANDLERS, JOINT, MOVE_TARGETS, POSE, RETREAT, Outcome

__all__ = [
    "JOINT", "POSE", "ConnectRecord", "Mode", "Supervisor", "SupervisorSettings",
    "SupervisorState", "move_controllers",
]  # fmt: skip


def move_controllers(basis, names) -> dict:
    """The basis's controllers `names`, plus the supervisor's own `joint` controller."""
    out = {"joint": JointController()} if "joint" in names else {}
    out.update(controllers_from_basis(basis, [n for n in names if n != "joint"]))
    return out


class Mode(Enum):
    """What the supervisor is doing: a step of the current action (one mode per step kind
    with a handler), the back-off after an action, or between and after actions."""

    START = "start"  # the current action starts at its first step on the next update
    GRIPPER_OPEN = "gripper_open"
    GRIPPER_CLOSE = "gripper_close"
    MOVE = "move"
    COMPOSE = "compose"
    CONNECT = "connect"
    RETREAT = "retreat"  # backing off after an action other than the pick-up
    DONE = "done"  # the plan is complete
    FAILED = "failed"  # the trial failed; `failure` says why


@dataclass
class SupervisorState:
    """The mutable abstract state (copied by Drake with the context)."""

    mode: Mode = Mode.START
    action: int = 0  # index into the plan
    step: int = 0  # index into the action's steps, of the running one
    step_started: float = 0.0  # [s]
    step_id: int = 0  # increases at every step start (restarts a composition)
    slot: int = 0  # which composition drives the arm
    goals: dict = field(default_factory=dict)  # controller name -> goal, for the slot
    X_GF: RigidTransform = field(default_factory=RigidTransform)
    gripper: float = 0.0  # [m] the finger opening commanded (the supervisor starts it open)
    welds: frozenset = frozenset()  # the requested weld names
    holding: str | None = None
    attempt: int = 0  # of the current connect action
    pickups: dict = field(default_factory=dict)  # part -> pick-ups so far
    connects: list = field(default_factory=list)  # ConnectRecords
    grasp_q: object = None  # [rad] the IK solution of the coming grasp, planned at pre-grasp
    waypoints: list = field(default_factory=list)  # [rad] joint goals left in this move
    start_error: tuple = (0.0, 0.0)  # ([m], [rad]) off the ready pose as compose starts
    compose_updates: int = 0  # controller updates the last compose step ran
    ranked: dict = field(default_factory=dict)  # str(action) -> online ranking, best first
    selecting: bool = False  # a compose step waits for its selection (`Supervisor.select_pending`)
    entry: tuple = ("", None)  # (label, p̂) of the running connect attempt's entry
    stages: tuple = ()  # the entry's stages (Compositions) still to run after the current one
    stale: bool = False  # the slot's status is its last run's until it updates (skip a poll)
    escape: dict | None = None  # the attempt's escape stage ({"ran", "met", "updates"}), or None
    escaping: bool = False  # the running stage is the escape
    compose_budget: int = 0  # the updates the compose step's stages have left
    carry_z: float = 0.0  # [m] the gripper's height, at least, while carrying (world z)
    failure: str = ""
    events: list = field(default_factory=list)  # Events, the trial's log

    @property
    def done(self) -> bool:
        """Whether the supervisor has stopped: the plan complete, or the trial failed."""
        return self.mode in (Mode.DONE, Mode.FAILED)

    @property
    def success(self) -> bool:
        """Whether the plan is complete."""
        return self.mode is Mode.DONE

    @property
    def log(self) -> list[tuple[float, str]]:
        """The events as (time [s], text), for people and the trial's row."""
        return [(e.t, e.text) for e in self.events]


class Supervisor(LeafSystem):
    """Steps a plan's temporal graphs, choosing which composition drives the arm and how."""

    def __init__(
        self, station, plan, basis, ranked, slots, kinematics, settings=None, switch_indices=None,
        selector=None, period: float = CONTROLLER_PERIOD,
    ):  # fmt: skip
        """`ranked[action]`: the action's compositions best first, with their p̂;
        `slots`: composition -> the index of the NullspaceComposition driving it (0 = pose);
        `kinematics`: the ArmKinematics of the arm it drives (the station's robot's);
        `switch_indices[slot]`: the PortSwitch input port that slot's command arrives on;
        `selector(action, q, X_WS)`: online selection at a connect action's first attempt,
        from arm angles q [rad] and the target site's pose X_WS, returning (ranked, seconds)
        (None: `ranked`, a lookup). A selector whose `every_attempt` is true is called at
        every attempt instead, from the arm where the attempt's composition starts (see
        `select_pending`), and may rank recovery chains (`escape → c`) too: the attempt runs
        its best entry that has not failed in this action. `period` [s]: the update period,
        the compositions'.

        Each update is one transition; `CalcForcedUnrestrictedUpdate` runs one too."""
        super().__init__()
        self.set_name("supervisor")
        self.settings = s = (settings or SupervisorSettings()).validate()
        if not (is_finite(period) and period > 0):
            raise ControllerError(f"the supervisor's period must be positive, not {period!r}")
        self.period = float(period)  # [s]
        if kinematics.robot != station.robot:
            raise ControllerError(
                f"the supervisor's kinematics are of robot {kinematics.robot.name!r}, not the "
                f"station's {station.robot.name!r}"
            )
        self.arm = kinematics.name  # the arm it drives
        self.fingers = kinematics.arm.fingers
        self._station, self._plant = station, station.plant
        self._spec = station.spec
        self._welds = station.welds  # builds the weld names
        self._plan = list(plan.actions)
        _check_runnable(basis, self._plan)
        if s.pick_up not in {g.action for g in basis.temporal_graphs}:  # recoveries restart it
            raise ExecutionError(
                f"the supervisor's pick_up {s.pick_up!r} is no action of the basis; set "
                "supervisor.pick_up to the basis's grasping action"
            )
        self._basis = basis
        self._ranked = ranked
        self._selector = selector
        self._slots = slots
        self._kin = kinematics
        self._controllers = {}
        self._switch = list(switch_indices or [i + 1 for i in range(len(slots))])
        # While carrying, the gripper stays at least `carry_z` high: its height at the grasp
        # plus the tallest free part's grasp height plus `clearance`, so that the carried
        # part's bottom clears every part standing on the table (a table leg carried 0.15 m
        # up swept the standing legs over).
        tallest = max((self.grasp_height(p.name) for p in self._spec.free_parts), default=0.0)
        self.carry_rise = tallest + s.clearance  # [m] a carry's rise above the grasp
        self._joints = station.arm_joints(self.arm)
        self._gripper_frame = station.gripper_frame(self.arm)
        self._plant_context = self._plant.CreateDefaultContext()
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", self._plant.get_body_poses_output_port().Allocate()
        )
        self._arm_state = self.DeclareVectorInputPort("arm_state", 2 * kinematics.num_joints)
        self._status = [
            self.DeclareVectorInputPort(f"status_{i}", len(STATUS_FIELDS) + len(c))
            for c, i in slots.items()
        ]
        self._state = self.DeclareAbstractState(
            AbstractValue.Make(SupervisorState(gripper=self.fingers.open))
        )
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(self.period, 0.0, self._update)
        self.DeclareForcedUnrestrictedUpdateEvent(self._update)
        st = {self.abstract_state_ticket(self._state)}
        for composition, i in slots.items():
            for name in composition.priority:
                controller = self.controller(name)
                if controller.goal_type == "joint":
                    size = controller.goal_length(kinematics.num_joints)
                    self.DeclareVectorOutputPort(
                        f"goal_{i}_{name}", size, self._joint_goal(name, size),
                        prerequisites_of_calc=st,
                    )  # fmt: skip
                else:
                    self.DeclareAbstractOutputPort(
                        f"goal_{i}_{name}",
                        lambda: AbstractValue.Make(FrameGoal(np.eye(4))),
                        self._frame_goal(name),
                        prerequisites_of_calc=st,
                    )
            self.DeclareAbstractOutputPort(
                f"grasp_{i}",
                lambda: AbstractValue.Make(RigidTransform()),
                lambda context, out: out.set_value(self._get(context).X_GF),
                prerequisites_of_calc=st,
            )
            self.DeclareVectorOutputPort(f"step_{i}", 1, self._step_of(i), prerequisites_of_calc=st)
        self.DeclareAbstractOutputPort(
            "selector",
            lambda: AbstractValue.Make(InputPortIndex(0)),
            lambda context, out: out.set_value(
                InputPortIndex(self._switch[self._get(context).slot])
            ),
            prerequisites_of_calc=st,
        )
        self.DeclareVectorOutputPort(
            "gripper_position",
            1,
            lambda context, out: out.SetFromVector([self._get(context).gripper]),
            prerequisites_of_calc=st,
        )
        self.DeclareAbstractOutputPort(
            "welds",
            lambda: AbstractValue.Make(frozenset()),
            lambda context, out: out.set_value(self._get(context).welds),
            prerequisites_of_calc=st,
        )

    # --- outputs ----------------------------------------------------------------------

    def _get(self, context) -> SupervisorState:
        return context.get_abstract_state(0).get_value()

    def state(self, context) -> SupervisorState:
        """The supervisor's state in a root or own context."""
        return self._get(self.GetMyContextFromRoot(context))

    def _frame_goal(self, name):
        def calc(context, out):
            goal = self._get(context).goals.get(name)
            out.set_value(goal if isinstance(goal, FrameGoal) else FrameGoal(np.eye(4)))

        return calc

    def _joint_goal(self, name, size):
        def calc(context, out: BasicVector):
            goal = self._get(context).goals.get(name)
            out.SetFromVector(np.zeros(size) if goal is None else np.atleast_1d(goal))

        return calc

    def _step_of(self, slot):
        def calc(context, out: BasicVector):
            s = self._get(context)
            out.SetFromVector([float(s.step_id) if s.slot == slot and not s.done else -1.0])

        return calc

    # --- the state machine ------------------------------------------------------------

    def _initialize(self, context, state) -> EventStatus:
        s = SupervisorState(step_started=context.get_time())
        state.get_mutable_abstract_state(0).set_value(s)
        return EventStatus.Succeeded()

    def _update(self, context, state) -> EventStatus:
        s = _copied(self._get(context))
        if not s.done:
            self._advance(context, s)
        state.get_mutable_abstract_state(0).set_value(s)
        return EventStatus.Succeeded()

    def select_pending(self, root_context) -> bool:
        """Make the selection a compose step holds pending (a selector with `every_attempt`)
        now, from the arm as it is in `root_context`, and start the selected entry; whether
        one was pending. The assembly loop calls it between controller periods, after it
        injects its faults: the compose step starts in an update, whose events the loop sees
        only after it, so a fault at the step's start (a bump) lands after the start, and
        the selection must read the arm the fault left, where the composition starts. Left
        pending, the compose step's first poll makes it."""
        context = self.GetMyMutableContextFromRoot(root_context)
        s = self._get(context)
        if s.done or s.mode is not Mode.COMPOSE or not s.selecting:
            return False
        s = _copied(s)
        HANDLERS["compose"].select(self, context, s, self._plan[s.action], self._poses(context))
        s.stale = True  # between updates: the slot restarts at the next, after the next poll
        context.get_mutable_abstract_state(0).set_value(s)
        return True

    def restart_composition(self, root_context) -> bool:
        """Start the running compose step's composition again, from the arm as it is in
        `root_context`; whether one was restarted (not for a selector of every attempt,
        which selects after the fault: `select_pending`). The assembly loop calls it after a
        fault that moves the arm at a compose step's start (a bump), which it sees only after
        the update that started the step: else the composition's first command, made before
        the fault, would be tracked back to by the arm's PD, and the attempt would not start
        where the fault left the arm, as the walkouts it is compared with do."""
        context = self.GetMyMutableContextFromRoot(root_context)
        s = self._get(context)
        if s.done or s.mode is not Mode.COMPOSE or s.selecting or self.reselects:
            return False
        s = _copied(s)
        HANDLERS["compose"].restart(self, context, s, self._plan[s.action], self._poses(context))
        context.get_mutable_abstract_state(0).set_value(s)
        return True

    def _advance(self, context, s: SupervisorState) -> None:
        """One transition from `s`, in place: start the action, or check the hand, then poll
        the running step's handler and, when it is done, start what comes next."""
        q = self._poses(context)
        if s.mode is Mode.START:
            if s.action >= len(self._plan):
                s.mode = Mode.DONE
                self.log(context, s, EventKind.PLAN_COMPLETE)
            else:
                self.start_step(context, s, 0, q)
            return
        action = self._plan[s.action]
        if s.holding and not self.in_hand(s.holding):
            self.log(context, s, EventKind.LEFT_HAND, part=s.holding)
            self.recover_pickup(context, s, s.holding, q)
            return
        steps = self.steps(action)
        handler = RETREAT if s.mode is Mode.RETREAT else HANDLERS[s.mode.value]
        elapsed = context.get_time() - s.step_started
        if handler.poll(self, context, s, action, steps[s.step], elapsed, q) is not Outcome.DONE:
            return
        if s.mode is not Mode.RETREAT and s.step + 1 < len(steps):
            self.start_step(context, s, s.step + 1, q)
        elif s.mode is not Mode.RETREAT and action.name != self.settings.pick_up:
            s.mode = Mode.RETREAT
            s.step_started, s.step_id = context.get_time(), s.step_id + 1
            self.log(context, s, EventKind.RETREAT)
            RETREAT.start(self, context, s, action, None, q)
        else:
            s.action, s.mode = s.action + 1, Mode.START

    def start_step(self, context, s: SupervisorState, index: int, q) -> None:
        """Start step `index` of the current action: its mode, its event, its handler."""
        action = self._plan[s.action]
        step = self.steps(action)[index]
        s.step, s.step_started, s.step_id = index, context.get_time(), s.step_id + 1
        self.log(context, s, EventKind.STEP, step=step)
        if step.kind not in HANDLERS:
            raise ValueError(f"the supervisor cannot run a {step.kind!r} step")
        s.mode = Mode(step.kind)
        HANDLERS[step.kind].start(self, context, s, action, step, q)

    def recover_pickup(self, context, s: SupervisorState, part: str, q) -> None:
        """Release `part` and go back to its pick-up, at most `max_pickups` times."""
        s.pickups[part] = s.pickups.get(part, 0) + 1
        s.welds = s.welds - {self.grasp_weld(part)}
        s.holding = None
        if s.pickups[part] >= self.settings.max_pickups:
            self.fail(context, s, f"{part} could not be picked up")
            return
        for i in range(s.action, -1, -1):
            if self._plan[i].name == self.settings.pick_up and self._plan[i].args[0] == part:
                s.action, s.mode = i, Mode.START
                s.attempt = 0
                return
        self.fail(context, s, f"no pick-up of {part} to return to")

    def fail(self, context, s: SupervisorState, reason: str) -> None:
        """Stop: the trial failed for `reason`; the fingers open."""
        s.mode, s.failure = Mode.FAILED, reason
        s.gripper = self.fingers.open
        self.log(context, s, EventKind.TRIAL_FAILED, reason=reason)

    def log(self, context, s: SupervisorState, kind: EventKind, **what) -> None:
        """Append an event of `kind` now, about the current action and `what`."""
        action = str(self._plan[s.action]) if s.action < len(self._plan) else ""
        s.events.append(Event(round(context.get_time(), 3), kind, action, **what))

    # --- for the step handlers --------------------------------------------------------

    def steps(self, action):
        """The temporal graph's steps of `action`."""
        return self._basis.temporal(action.name).steps

    def status(self, context, slot: int) -> CompositionStatus:
        """The standing of the composition in `slot` (met, bad_progress, updates)."""
        return composition_status(self._status[slot].Eval(context))

    def grasp_weld(self, part: str) -> str:
        """The name of the weld of the arm's gripper holding `part`."""
        return self._welds.grasp_name(self.arm, part)

    def connection_weld(self, part: str, target: str) -> str:
        """The name of the weld of `part` connected to `target`."""
        return self._welds.connection_name(part, target)

    def frame(self, part, name) -> RigidTransform:
        """X_W of `part`'s frame `name`, as measured."""
        return self._station.frame(part, name).CalcPoseInWorld(self._plant_context)

    def gripper(self) -> RigidTransform:
        """X_W of the arm's gripper frame, as measured."""
        return self._gripper_frame.CalcPoseInWorld(self._plant_context)

    def site_in_gripper(self, part: str, site: str) -> RigidTransform:
        """X_GF: `part`'s `site` in the gripper frame, when the part is held at its grasp."""
        self._station.frame(part, site)  # a ModelError naming the part or site if unknown
        return site_in_gripper(self._station.plant, self._station.parts[part], site)

    def connection(self, action):
        """The furniture's connection that connect `action` makes."""
        part, target = action.args
        for c in self._spec.connections:
            if c.part == part and c.target == target:
                return c
        raise KeyError(f"no connection {part} -> {target}")

    def in_hand(self, part: str) -> bool:
        """Whether `part`'s grasp frame is within `in_hand` of the gripper frame."""
        X_err = self.gripper().InvertAndCompose(self.frame(part, "grasp"))
        return float(np.linalg.norm(X_err.translation())) < self.settings.in_hand

    def grasp_height(self, part: str) -> float:
        """[m] the grasp frame's height above the table when `part` rests upright."""
        body = self._station.part_body(part)
        X_PG = self._plant.GetFrameByName("grasp", body.model_instance()).GetFixedPoseInBodyFrame()
        return float(X_PG.translation()[2]) + self._spec.part(part).rest_height

    def controller(self, name):
        """The controller `name` of the basis (or the supervisor's `joint`), built once."""
        if name not in self._controllers:
            self._controllers.update(move_controllers(self._basis, [name]))
        return self._controllers[name]

    def composition_for(self, s: SupervisorState, action) -> tuple[Composition, float | None]:
        """(composition, p̂) of this attempt: the best, or with retry "next" the next."""
        ranked = s.ranked.get(str(action)) or self._ranked[action.name]
        k = s.attempt if self.settings.retry == "next" else 0
        return ranked[min(k, len(ranked) - 1)]

    @property
    def selector(self):
        """The online selection (see `__init__`), or None: a lookup in `ranked`."""
        return self._selector

    @property
    def reselects(self) -> bool:
        """Whether the selector selects at every connect attempt (see `__init__`)."""
        return bool(getattr(self._selector, "every_attempt", False))

    def escape_of(self, action) -> str | None:
        """The name of connect `action`'s escape controller, or None."""
        return self._basis.escape_of(action.name)

    def is_escape(self, action, stage: Composition) -> bool:
        """Whether `stage` of an entry of connect `action` is the action's escape move."""
        escape = self.escape_of(action)
        return escape is not None and stage.priority == (escape,)

    @property
    def slots(self) -> dict:
        """Composition -> the slot (index) of the composition that drives it."""
        return self._slots

    @property
    def kinematics(self):
        """The arm's kinematics (its IK, its joint limits)."""
        return self._kin

    def grip_width(self, part: str) -> float:
        """[m] the width the fingers close to on `part`."""
        return self._spec.part(part).grip_width

    def _poses(self, context):
        """Refresh the supervisor's plant context from the measured body poses and arm."""
        q = self._arm_state.Eval(context)[: self._kin.num_joints]
        for joint, angle in zip(self._joints, q, strict=True):
            joint.set_angle(self._plant_context, angle)
        poses = self._body_poses.Eval(context)
        for part in self._station.parts:
            body = self._station.part_body(part)
            if not self._spec.part(part).fixed:
                self._plant.SetFreeBodyPose(self._plant_context, body, poses[int(body.index())])
        return q


def _copied(s: SupervisorState) -> SupervisorState:
    """A copy of `s` to update: its mutable containers copied too (Drake's copy of the
    abstract state is shallow)."""
    s = copy.copy(s)
    s.goals, s.pickups = dict(s.goals), dict(s.pickups)
    s.connects, s.events, s.waypoints = list(s.connects), list(s.events), list(s.waypoints)
    return s


def _check_runnable(basis, actions) -> None:
    """Raise ExecutionError, before any simulation, unless the supervisor can run every step
    of the temporal graphs of `actions`: a step kind with a handler, a move to a target it
    knows (to `ready` only in a connect action)."""
    for name in dict.fromkeys(a.name for a in actions):
        connect = name in basis.connect_actions
        for step in basis.temporal(name).steps:
            where = f"step '{step.kind}' of the temporal graph {name!r}"
            if step.kind not in HANDLERS:
                kinds = ", ".join(HANDLERS)
                raise ExecutionError(f"the supervisor cannot run {where}; it runs {kinds}")
            if step.kind == "move" and (
                step.target not in MOVE_TARGETS or (step.target == "ready" and not connect)
            ):
                raise ExecutionError(
                    f"the supervisor cannot move to {step.target!r} in {where}; it moves to "
                    f"{', '.join(MOVE_TARGETS)} (ready in connect actions only)"
                )
