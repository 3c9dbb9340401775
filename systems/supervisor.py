"""The supervisor: a LeafSystem that steps the plan's temporal graphs on the station.

Every controller period it advances a small state machine over the plan's actions, each
expanded into its temporal graph (Fig. 5 of the paper, from the causal control basis):

- `gripper_open` / `gripper_close`: command the fingers (closing to the part's grip width);
  closing requests the grasp weld when the gripper frame is within `grasp_tolerance` of the
  part's grasp frame, and otherwise is a grasp that closed on nothing: the pick-up restarts;
- `move <target>`: the `pose` controller drives a frame to a pose set when the step starts:
  `pre_grasp` (the grasp pose backed off along the approach), `grasp`, `post_grasp` (lifted),
  `ready` (the held part's site above its target site, along the target's axis);
- `compose`: the composition selected for the action drives the held part's site onto the
  target site (goals: the site with its allowed angles; screw: the wrist turned by θ);
- `connect`: the connection check of the IKEA environment (`ccb.connection`, our strict
  tolerances). On success it requests the connection weld and releases the grasp weld; on
  failure it goes back to `ready` and retries, with the same composition or the next best.

Every step has a time-out. A part that leaves the hand while held, or a target that leaves
its place, restarts from the action that handles it (pick-up again), a bounded number of
times; then the trial fails and the supervisor stops. After a connect action opens the
gripper, the gripper backs off along its approach before the next action.

Drake's weld constraints are plant parameters, which a system cannot write into another
system's context: the supervisor *requests* welds on its `welds` output and the assembly loop
(`ccb.diagrams.assembly`) applies them between controller periods.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, EventStatus, InputPortIndex, LeafSystem

from ccb.checks import is_finite
from ccb.composition import Composition
from ccb.connection import CCB, check_connection
from ccb.controllers import FrameGoal, JointController, controllers_from_basis
from ccb.errors import ControllerError
from ccb.models.baxter import FINGER_OPEN, arm_joint_names, finger_opening_for

JOINT = Composition(("joint",))  # moves: to an IK solution, in joint space
POSE = Composition(("pose",))  # moves without an IK solution


def move_controllers(basis, names) -> dict:
    """The basis's controllers `names`, plus the supervisor's own `joint` controller."""
    out = {"joint": JointController()} if "joint" in names else {}
    out.update(controllers_from_basis(basis, [n for n in names if n != "joint"]))
    return out


@dataclass(frozen=True)
class SupervisorSettings:
    """Time-outs [s], offsets [m] and retry bounds of the supervisor."""

    period: float = 0.05  # [s] update period, that of the compositions
    move_timeout: float = 8.0
    compose_updates: int = 300  # T of the compose step
    gripper_time: float = 0.4  # [s] for the fingers to open or close
    pre_grasp: float = 0.10  # [m] back-off along the gripper's approach axis
    lift: float = 0.15  # [m] post-grasp lift, world up, at least
    ready: float = 0.06  # [m] the held part's site above its target site
    transit: float = 0.10  # [m] moves arrive from this much higher, at least
    clearance: float = 0.05  # [m] a carried part's bottom above the tallest standing part
    approach_steps: int = 4  # IK waypoints from the pre-grasp down to the grasp
    retreat: float = 0.10  # [m] after releasing a connected part
    grasp_tolerance: float = 0.01  # [m] gripper frame to grasp frame, to close on the part
    max_connect_attempts: int = 3
    max_pickups: int = 3  # per part: the first pick-up and the recoveries
    retry: str = "same"  # after a failed connect: "same" composition or "next" best

    def __post_init__(self):
        """Raise ControllerError on the first setting of the wrong type or out of range:
        times [s] and the grasp tolerance [m] positive, distances [m] >= 0, counts
        positive integers, retry "same" or "next"."""
        for name in ("period", "move_timeout", "gripper_time", "grasp_tolerance"):
            if not (is_finite(value := getattr(self, name)) and value > 0):
                raise ControllerError(f"the supervisor's {name} must be positive, not {value!r}")
        for name in ("pre_grasp", "lift", "ready", "transit", "clearance", "retreat"):
            if not (is_finite(value := getattr(self, name)) and value >= 0):
                raise ControllerError(f"the supervisor's {name} must be >= 0 m, not {value!r}")
        for name in ("compose_updates", "approach_steps", "max_connect_attempts", "max_pickups"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ControllerError(
                    f"the supervisor's {name} must be a positive integer, not {value!r}"
                )
        if self.retry not in ("same", "next"):
            raise ControllerError(f"unknown retry {self.retry!r}; choose same or next")


@dataclass
class ConnectRecord:
    """One connect action of a trial, with its attempts."""

    action: str
    part: str
    target: str
    composition: str
    p_hat: float | None
    attempts: list = field(default_factory=list)
    selection_s: float | None = None  # [s] choosing the composition (online: its walkouts)


@dataclass
class SupervisorState:
    """The mutable abstract state (copied by Drake with the context)."""

    action: int = 0  # index into the plan
    step: int = -1  # index into the action's steps; -1 = about to start the action
    step_started: float = 0.0  # [s]
    step_id: int = 0  # increases at every step start (restarts a composition)
    slot: int = 0  # which composition drives the arm
    goals: dict = field(default_factory=dict)  # controller name -> goal, for the slot
    X_GF: RigidTransform = field(default_factory=RigidTransform)
    gripper: float = FINGER_OPEN
    welds: frozenset = frozenset()
    holding: str | None = None
    attempt: int = 0  # of the current connect action
    pickups: dict = field(default_factory=dict)  # part -> pick-ups so far
    connects: list = field(default_factory=list)  # ConnectRecords
    retreating: bool = False  # the back-off after a connect action
    grasp_q: object = None  # [rad] the IK solution of the coming grasp, planned at pre-grasp
    waypoints: list = field(default_factory=list)  # [rad] joint goals left in this move
    start_error: tuple = (0.0, 0.0)  # ([m], [rad]) off the ready pose as compose starts
    ranked: dict = field(default_factory=dict)  # str(action) -> online ranking, best first
    carry_z: float = 0.0  # [m] the gripper's height, at least, while carrying (world z)
    done: bool = False
    success: bool = False
    failure: str = ""
    events: list = field(default_factory=list)  # (time, text), the trial's log


class Supervisor(LeafSystem):
    """Steps a plan's temporal graphs, choosing which composition drives the arm and how."""

    def __init__(
        self, station, plan, basis, ranked, slots, kinematics, settings=None, switch_indices=None,
        selector=None,
    ):  # fmt: skip
        """`ranked[action]`: the action's compositions best first, with their p̂;
        `slots`: composition -> the index of the NullspaceComposition driving it (0 = pose);
        `switch_indices[slot]`: the PortSwitch input port that slot's command arrives on;
        `selector(action, q, X_WS)`: online selection at a connect action's first attempt,
        from arm angles q [rad] and the target site's pose X_WS, returning (ranked, seconds)
        (None: `ranked`, a lookup)."""
        super().__init__()
        self.set_name("supervisor")
        self.settings = s = settings or SupervisorSettings()
        self._station, self._plant = station, station.plant
        self._spec = station.spec
        self._plan = list(plan.actions)
        self._basis = basis
        self._ranked = ranked
        self._selector = selector
        self._slots = slots
        self._kin = kinematics
        self._controllers = {}
        self._switch = list(switch_indices or [i + 1 for i in range(len(slots))])
        self._side = "right"
        # While carrying, the gripper stays at least `carry_z` high: its height at the grasp
        # plus the tallest free part's grasp height plus `clearance`, so that the carried
        # part's bottom clears every part standing on the table (a table leg carried 0.15 m
        # up swept the standing legs over).
        tallest = max((self._grasp_height(p.name) for p in self._spec.free_parts), default=0.0)
        self._carry_rise = tallest + s.clearance  # [m] a carry's rise above the grasp
        self._joints = [self._plant.GetJointByName(n) for n in arm_joint_names(self._side)]
        self._gripper_frame = station.gripper_frame(self._side)
        self._plant_context = self._plant.CreateDefaultContext()
        self._body_poses = self.DeclareAbstractInputPort(
            "body_poses", self._plant.get_body_poses_output_port().Allocate()
        )
        self._arm_state = self.DeclareVectorInputPort("arm_state", 14)
        self._status = [
            self.DeclareVectorInputPort(f"status_{i}", 4 + len(c)) for c, i in slots.items()
        ]
        self._state = self.DeclareAbstractState(AbstractValue.Make(SupervisorState()))
        self.DeclareInitializationUnrestrictedUpdateEvent(self._initialize)
        self.DeclarePeriodicUnrestrictedUpdateEvent(s.period, 0.0, self._update)
        st = {self.abstract_state_ticket(self._state)}
        for composition, i in slots.items():
            for name in composition.priority:
                controller = self._controller(name)
                if controller.goal_type == "joint":
                    self.DeclareVectorOutputPort(
                        f"goal_{i}_{name}",
                        controller.goal_size,
                        self._joint_goal(name, controller.goal_size),
                        prerequisites_of_calc=st,
                    )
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
        s = copy.copy(self._get(context))
        s.goals, s.pickups = dict(s.goals), dict(s.pickups)
        s.connects, s.events, s.waypoints = list(s.connects), list(s.events), list(s.waypoints)
        if not s.done:
            self._advance(context, s)
        state.get_mutable_abstract_state(0).set_value(s)
        return EventStatus.Succeeded()

    def _steps(self, action):
        return self._basis.temporal(action.name).steps

    def _log(self, context, s: SupervisorState, text: str) -> None:
        s.events.append((round(context.get_time(), 3), text))

    def _poses(self, context):
        """Refresh the supervisor's plant context from the measured body poses and arm."""
        q = self._arm_state.Eval(context)[:7]
        for joint, angle in zip(self._joints, q, strict=True):
            joint.set_angle(self._plant_context, angle)
        poses = self._body_poses.Eval(context)
        for part in self._station.parts:
            body = self._station.part_body(part)
            if not self._spec.part(part).fixed:
                self._plant.SetFreeBodyPose(self._plant_context, body, poses[int(body.index())])
        return q

    def _frame(self, part, name) -> RigidTransform:
        return self._station.frame(part, name).CalcPoseInWorld(self._plant_context)

    def _gripper(self) -> RigidTransform:
        return self._gripper_frame.CalcPoseInWorld(self._plant_context)

    def _site_in_gripper(self, part: str, site: str) -> RigidTransform:
        X_PG = self._station.frame(part, "grasp").GetFixedPoseInBodyFrame()
        X_PS = self._station.frame(part, site).GetFixedPoseInBodyFrame()
        return X_PG.InvertAndCompose(X_PS)

    def _connection(self, action):
        part, target = action.args
        for c in self._spec.connections:
            if c.part == part and c.target == target:
                return c
        raise KeyError(f"no connection {part} -> {target}")

    def _status_of(self, context, slot: int) -> np.ndarray:
        return self._status[slot].Eval(context)

    def _advance(self, context, s: SupervisorState) -> None:
        t = context.get_time()
        q = self._poses(context)
        if s.action >= len(self._plan):
            s.done, s.success = True, True
            self._log(context, s, "plan complete")
            return
        action = self._plan[s.action]
        steps = self._steps(action)
        if s.step < 0:
            self._start_step(context, s, action, 0, q)
            return
        if s.holding and not self._in_hand(s.holding):
            self._log(context, s, f"{s.holding} left the hand")
            self._recover_pickup(context, s, s.holding, q)
            return
        step = steps[s.step]
        elapsed = t - s.step_started
        finished, failed = self._step_finished(context, s, action, step, elapsed, q)
        if failed:
            return
        if finished:
            if s.step + 1 < len(steps):
                self._start_step(context, s, action, s.step + 1, q)
            elif action.name != "pick-up" and not s.retreating:
                self._start_retreat(context, s, q)
            else:
                s.action, s.step, s.retreating = s.action + 1, -1, False

    # --- steps ------------------------------------------------------------------------

    def _start_step(self, context, s, action, index, q) -> None:
        s.step, s.step_started, s.step_id = index, context.get_time(), s.step_id + 1
        step = self._steps(action)[index]
        self._log(context, s, f"{action} {step.text}")
        obj = action.args[0]
        if step.kind == "gripper_open":
            s.gripper = FINGER_OPEN
            if s.holding and action.name != "pick-up":
                s.welds = s.welds - {f"grasp/{self._side}/{s.holding}"}
                s.holding = None
        elif step.kind == "gripper_close":
            s.gripper = finger_opening_for(self._spec.part(obj).grip_width)
        elif step.kind == "move":
            self._start_move(context, s, action, step.target, q)
        elif step.kind == "compose":
            self._start_compose(s, action, q)
        elif step.kind != "connect":
            raise ValueError(f"the supervisor cannot run a {step.kind!r} step")

    def _start_move(self, context, s, action, target: str, q) -> None:
        """Move a frame to the step's pose: by IK and the joint controller, else by `pose`."""
        obj = action.args[0]
        X_GF = RigidTransform()
        if target == "grasp" and s.grasp_q is not None:
            # Down the approach through IK waypoints, near a straight line: the fingers clear
            # a table leg by 7 mm a side, and one joint-space step swung them into it.
            X = self._frame(obj, "grasp")
            # Each is solved from the one before (the grasp planned at the pre-grasp may lie
            # on another IK branch, and the swing between branches swept the leg over).
            path, q_prev = [], q
            for k in range(self.settings.approach_steps - 1, -1, -1):
                back = k * self.settings.pre_grasp / self.settings.approach_steps
                q_k = self._kin.solve_ik(X.multiply(RigidTransform([0.0, 0.0, -back])), q_prev)
                if q_k is not None and np.max(np.abs(q_k - q_prev)) < 0.5:  # [rad] same branch
                    path, q_prev = [*path, q_k], q_k
                elif k == 0:
                    path.append(s.grasp_q)  # the grasp planned at the pre-grasp
            s.slot, s.X_GF, s.goals = self._slots[JOINT], RigidTransform(), {"joint": path[0]}
            s.grasp_q, s.waypoints = None, path[1:]
            return
        if target in ("pre_grasp", "grasp"):
            X = self._frame(obj, "grasp")
            if target == "pre_grasp":
                # Solve the grasp first, then the pre-grasp (backed off along the gripper's z,
                # its approach) next to it: both on one IK branch, so the approach is short.
                s.grasp_q = self._kin.solve_ik(X, q)
                if s.grasp_q is not None:
                    q = s.grasp_q
                X = X.multiply(RigidTransform([0.0, 0.0, -self.settings.pre_grasp]))
            goal = FrameGoal(X.GetAsMatrix4())
        elif target == "post_grasp":
            X = self._gripper()
            X_up = RigidTransform(X.rotation(), X.translation() + [0.0, 0.0, self.settings.lift])
            goal = FrameGoal(X_up.GetAsMatrix4())
        elif target == "ready":
            c = self._connection(action)
            X_GF = self._site_in_gripper(c.part, c.part_site)
            X_WT = self._frame(c.target, c.target_site)
            X = X_WT.multiply(RigidTransform([0.0, 0.0, self.settings.ready]))
            goal = FrameGoal(X.GetAsMatrix4(), c.angles)
        else:
            raise ValueError(f"unknown move target {target!r}")
        self._move_to(context, s, goal, X_GF, q, straight=target == "post_grasp")

    def _move_to(self, context, s, goal: FrameGoal, X_GF: RigidTransform, q, straight=False):
        """Moves go by IK and the joint controller (the pose controller from a pre-grasp
        often ends pinned at the elbow's limit); `straight` ones (the lifts off a part) by
        the pose controller, whose path is a straight line in space."""
        s.waypoints = []
        if straight:
            s.slot, s.X_GF, s.goals = self._slots[POSE], X_GF, {"pose": goal}
            return
        R_WF = self._gripper().multiply(X_GF).rotation().matrix()
        X_WG = RigidTransform(goal.nearest(R_WF)).multiply(X_GF.inverse())
        # Arrive from above: first to the pose `transit` higher, then down to it, both on one
        # IK branch, so the fingers and the held part do not sweep the table's parts. A
        # carried part first rises straight up to, and arrives from, `carry_z` (see __init__).
        path = []
        z_min = s.carry_z if s.holding else -np.inf
        X_now = self._gripper()
        if X_now.translation()[2] < z_min - 0.01:
            p_up = np.r_[X_now.translation()[:2], z_min]
            if (q_up := self._kin.solve_ik(RigidTransform(X_now.rotation(), p_up), q)) is not None:
                path, q = [q_up], q_up
        z_above = max(X_WG.translation()[2] + self.settings.transit, z_min)
        above = RigidTransform(X_WG.rotation(), np.r_[X_WG.translation()[:2], z_above])
        if (q_above := self._kin.solve_ik(above, q)) is not None:
            path, q = [*path, q_above], q_above
        q_goal = self._kin.solve_ik(X_WG, q)
        if q_goal is not None and JOINT in self._slots:
            s.slot, s.X_GF = self._slots[JOINT], RigidTransform()
            s.goals, s.waypoints = {"joint": [*path, q_goal][0]}, [*path, q_goal][1:]
        else:
            self._log(context, s, "no IK solution: moving by the pose controller")
            s.slot, s.X_GF, s.goals = self._slots[POSE], X_GF, {"pose": goal}

    def _start_retreat(self, context, s, q) -> None:
        s.step_started, s.step_id, s.retreating = context.get_time(), s.step_id + 1, True
        self._log(context, s, "retreat")
        X = self._gripper()
        X_up = RigidTransform(X.rotation(), X.translation() + [0.0, 0.0, self.settings.retreat])
        self._move_to(context, s, FrameGoal(X_up.GetAsMatrix4()), RigidTransform(), q, True)

    def _composition_for(self, s, action) -> tuple[Composition, float | None]:
        ranked = s.ranked.get(str(action)) or self._ranked[action.name]
        k = s.attempt if self.settings.retry == "next" else 0
        return ranked[min(k, len(ranked) - 1)]

    def _start_compose(self, s, action, q) -> None:
        c = self._connection(action)
        X_WT = self._frame(c.target, c.target_site)
        selection_s = None
        if s.attempt == 0 and self._selector is not None:
            ranked, selection_s = self._selector(action, q, X_WT)
            s.ranked = {**s.ranked, str(action): ranked}  # new: the state is copied shallowly
        composition, p_hat = self._composition_for(s, action)
        s.slot = self._slots[composition]
        s.X_GF = self._site_in_gripper(c.part, c.part_site)
        goals = {}
        for name in composition.priority:
            controller = self._controller(name)
            if controller.goal_type == "joint":
                j = controller.joint
                goals[name] = controller.goal_from(
                    float(q[j]), self._kin.q_lo[j], self._kin.q_hi[j]
                )
            else:
                goals[name] = FrameGoal(X_WT.GetAsMatrix4(), c.angles)
        s.goals = goals
        s.start_error = self._ready_error(X_WT, s.X_GF, c.angles)
        if s.attempt == 0:  # the first attempt of this connect action
            s.connects.append(
                ConnectRecord(
                    str(action), c.part, c.target, composition.label, p_hat, [], selection_s
                )
            )

    def _ready_error(self, X_WT: RigidTransform, X_GF: RigidTransform, angles) -> tuple:
        """([m], [rad]) between the held site and the ideal ready pose as the composition
        starts: the tracking error the walkouts' `ready` starts model."""
        X_WF = self._gripper().multiply(X_GF)
        X_ready = X_WT.multiply(RigidTransform([0.0, 0.0, self.settings.ready]))
        X_goal = RigidTransform(
            FrameGoal(X_ready.GetAsMatrix4(), angles).nearest(X_WF.rotation().matrix())
        )
        X_err = X_goal.InvertAndCompose(X_WF)
        angle = X_err.rotation().ToAngleAxis().angle()
        return float(np.linalg.norm(X_err.translation())), float(angle)

    def _grasp_height(self, part: str) -> float:
        """[m] the grasp frame's height above the table when `part` rests upright."""
        body = self._station.part_body(part)
        X_PG = self._plant.GetFrameByName("grasp", body.model_instance()).GetFixedPoseInBodyFrame()
        return float(X_PG.translation()[2]) + self._spec.part(part).rest_height

    def _controller(self, name):
        if name not in self._controllers:
            self._controllers.update(move_controllers(self._basis, [name]))
        return self._controllers[name]

    def _step_finished(self, context, s, action, step, elapsed, q) -> tuple[bool, bool]:
        """(finished, failed-and-handled) for the running step."""
        cfg = self.settings
        if step.kind == "gripper_open":
            return elapsed >= cfg.gripper_time, False
        if step.kind == "gripper_close":
            if elapsed < cfg.gripper_time:
                return False, False
            obj = action.args[0]
            X_err = self._gripper().InvertAndCompose(self._frame(obj, "grasp"))
            if np.linalg.norm(X_err.translation()) > cfg.grasp_tolerance:
                self._log(context, s, f"the grasp closed on nothing ({obj} not at the fingers)")
                self._recover_pickup(context, s, obj, q)
                return False, True
            s.welds = s.welds | {f"grasp/{self._side}/{obj}"}
            s.holding = obj
            s.carry_z = float(self._gripper().translation()[2]) + self._carry_rise
            return True, False
        status = self._status_of(context, s.slot)
        if step.kind == "move":
            if status[1] and s.waypoints:  # on to the next waypoint: restart the composition
                s.goals, s.waypoints = {"joint": s.waypoints[0]}, s.waypoints[1:]
                s.step_id += 1
                return False, False
            if status[1]:
                return True, False
            if status[2] or elapsed > cfg.move_timeout:
                self._log(context, s, f"{step.text} did not converge")
                if action.name == "pick-up" and not (s.holding and self._in_hand(s.holding)):
                    self._recover_pickup(context, s, action.args[0], q)
                    return False, True
                return True, False  # a ready pose near enough: let compose try
            return False, False
        if step.kind == "compose":
            done = status[1] or status[2] or status[3] >= cfg.compose_updates
            if done:
                s.goals["_updates"] = int(status[3])
            return bool(done), False
        if step.kind == "connect":
            return self._connect(context, s, action, q)
        return True, False

    def _connect(self, context, s, action, q) -> tuple[bool, bool]:
        c = self._connection(action)
        check = check_connection(
            self._frame(c.part, c.part_site).GetAsMatrix4(),
            self._frame(c.target, c.target_site).GetAsMatrix4(),
            c.angles,
            CCB,
        )
        record = s.connects[-1]
        composition, _ = self._composition_for(s, action)
        record.attempts.append(
            {
                "success": bool(check.passed),
                "composition": composition.label,
                "distance_m": float(check.distance),
                "reason": check.reason,
                "updates": int(s.goals.get("_updates", 0)),
                "start_error_m": round(s.start_error[0], 5),
                "start_error_rad": round(s.start_error[1], 5),
                "t": round(context.get_time(), 3),
            }
        )
        if check.passed:
            s.welds = s.welds | {f"connect/{c.part}/{c.target}"}
            self._log(context, s, f"connected {c.part} to {c.target}")
            s.attempt = 0
            return True, False
        s.attempt += 1
        self._log(context, s, f"connect failed: {check.reason}")
        if s.attempt >= self.settings.max_connect_attempts:
            self._fail(context, s, f"{action} failed {s.attempt} times")
            return False, True
        ready = [i for i, st in enumerate(self._steps(action)) if st.kind == "move"][0]
        self._start_step(context, s, action, ready, q)
        return False, True

    def _in_hand(self, part: str) -> bool:
        X_err = self._gripper().InvertAndCompose(self._frame(part, "grasp"))
        return float(np.linalg.norm(X_err.translation())) < 0.03

    def _recover_pickup(self, context, s, part, q) -> None:
        s.pickups[part] = s.pickups.get(part, 0) + 1
        s.welds = s.welds - {f"grasp/{self._side}/{part}"}
        s.holding = None
        if s.pickups[part] >= self.settings.max_pickups:
            self._fail(context, s, f"{part} could not be picked up")
            return
        for i in range(s.action, -1, -1):
            if self._plan[i].name == "pick-up" and self._plan[i].args[0] == part:
                s.action, s.step = i, -1
                s.attempt = 0
                return
        self._fail(context, s, f"no pick-up of {part} to return to")

    def _fail(self, context, s, reason: str) -> None:
        s.done, s.success, s.failure = True, False, reason
        s.gripper = FINGER_OPEN
        self._log(context, s, f"trial failed: {reason}")
