"""The supervisor's step handlers: one per kind of temporal-graph step, and the retreat.

A handler's `start` commands the step as it begins (fingers, goals, the slot that drives the
arm); its `poll`, every period after, says whether the step is still `RUNNING`, `DONE` (the
supervisor goes on to the next step), or `HANDLED`: it failed and the handler has already
moved the supervisor on (a retry, a recovery, or the trial's failure). Both act on the
`SupervisorState` in place, through the `Supervisor`'s view of the station (`sup`).
"""

from __future__ import annotations

from enum import Enum
from typing import TYPE_CHECKING

import numpy as np
from pydrake.math import RigidTransform

from ccb.composition import Chain, Composition
from ccb.connection import CCB, check_connection
from ccb.controllers import FrameGoal, GoalRequest, goals_for
from ccb.errors import ControllerError
from ccb.systems.events import ConnectRecord, EventKind

if TYPE_CHECKING:
    from ccb.systems.supervisor import Supervisor, SupervisorState

JOINT = Composition(("joint",))  # moves: to an IK solution, in joint space
POSE = Composition(("pose",))  # moves without an IK solution


class Outcome(Enum):
    """A running step's standing after a poll."""

    RUNNING = "running"
    DONE = "done"  # on to the next step
    HANDLED = "handled"  # failed; the handler moved the supervisor on itself


class StepHandler:
    """One kind of step: what starting it commands, and when it is over."""

    def start(self, sup: Supervisor, context, s: SupervisorState, action, step, q) -> None:
        """Command the step as it starts, from arm angles q [rad]."""

    def poll(self, sup: Supervisor, context, s, action, step, elapsed: float, q) -> Outcome:
        """The step's outcome `elapsed` [s] after it started."""
        raise NotImplementedError


class GripperOpen(StepHandler):
    """`gripper_open`: open the fingers."""

    def start(self, sup, context, s, action, step, q) -> None:
        """Open the fingers; out of the pick-up, let the held part go (no grasp weld)."""
        s.gripper = sup.fingers.open
        if s.holding and action.name != sup.settings.pick_up:
            s.welds = s.welds - {sup.grasp_weld(s.holding)}
            s.holding = None

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """Done after `gripper_time`."""
        return Outcome.DONE if elapsed >= sup.settings.gripper_time else Outcome.RUNNING


class GripperClose(StepHandler):
    """`gripper_close`: close the fingers on the action's part and grasp it."""

    def start(self, sup, context, s, action, step, q) -> None:
        """Close the fingers to the part's grip width."""
        s.gripper = sup.fingers.opening_for(sup.grip_width(action.args[0]))

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """After `gripper_time`, with the gripper within `grasp_tolerance` of the part's
        grasp frame: request the grasp weld, done. Else the grasp closed on nothing: the
        part's pick-up restarts (`Supervisor.recover_pickup`), handled."""
        if elapsed < sup.settings.gripper_time:
            return Outcome.RUNNING
        obj = action.args[0]
        X_err = sup.gripper().InvertAndCompose(sup.frame(obj, "grasp"))
        if np.linalg.norm(X_err.translation()) > sup.settings.grasp_tolerance:
            sup.log(context, s, EventKind.CLOSED_ON_NOTHING, part=obj)
            sup.recover_pickup(context, s, obj, q)
            return Outcome.HANDLED
        s.welds = s.welds | {sup.grasp_weld(obj)}
        s.holding = obj
        s.carry_z = float(sup.gripper().translation()[2]) + sup.carry_rise
        return Outcome.DONE


class Move(StepHandler):
    """`move <target>`: a frame to the target's pose (pre_grasp, grasp, post_grasp, ready)."""

    def start(self, sup, context, s, action, step, q) -> None:
        """Set the target's pose, and the moves to it: by IK and the joint controller
        through waypoints, else by the `pose` controller (`move_to`). The grasp goes down
        the approach planned at the pre-grasp; a ValueError for an unknown target."""
        cfg, target, obj = sup.settings, step.target, action.args[0]
        X_GF = RigidTransform()
        if target == "grasp" and s.grasp_q is not None:
            # Down the approach through IK waypoints, near a straight line: the fingers clear
            # a table leg by 7 mm a side, and one joint-space step swung them into it.
            X = sup.frame(obj, "grasp")
            # Each is solved from the one before (the grasp planned at the pre-grasp may lie
            # on another IK branch, and the swing between branches swept the leg over).
            path, q_prev = [], q
            for k in range(cfg.approach_steps - 1, -1, -1):
                back = k * cfg.pre_grasp / cfg.approach_steps
                q_k = sup.kinematics.solve_ik(X.multiply(RigidTransform([0.0, 0.0, -back])), q_prev)
                if q_k is not None and np.max(np.abs(q_k - q_prev)) < cfg.branch_jump:
                    path, q_prev = [*path, q_k], q_k
                elif k == 0:
                    path.append(s.grasp_q)  # the grasp planned at the pre-grasp
            s.slot, s.X_GF, s.goals = sup.slots[JOINT], RigidTransform(), {"joint": path[0]}
            s.grasp_q, s.waypoints = None, path[1:]
            return
        if target in ("pre_grasp", "grasp"):
            X = sup.frame(obj, "grasp")
            if target == "pre_grasp":
                # Solve the grasp first, then the pre-grasp (backed off along the gripper's z,
                # its approach) next to it: both on one IK branch, so the approach is short.
                s.grasp_q = sup.kinematics.solve_ik(X, q)
                if s.grasp_q is not None:
                    q = s.grasp_q
                X = X.multiply(RigidTransform([0.0, 0.0, -cfg.pre_grasp]))
            goal = FrameGoal(X.GetAsMatrix4())
        elif target == "post_grasp":
            X = sup.gripper()
            X_up = RigidTransform(X.rotation(), X.translation() + [0.0, 0.0, cfg.lift])
            goal = FrameGoal(X_up.GetAsMatrix4())
        elif target == "ready":
            c = sup.connection(action)
            X_GF = sup.site_in_gripper(c.part, c.part_site)
            X_WT = sup.frame(c.target, c.target_site)
            X = X_WT.multiply(RigidTransform([0.0, 0.0, cfg.ready]))
            goal = FrameGoal(X.GetAsMatrix4(), c.angles)
        else:
            raise ValueError(f"unknown move target {target!r}")
        move_to(sup, context, s, goal, X_GF, q, straight=target == "post_grasp")

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """Met with waypoints left: on to the next, running. Met at the last: done. On bad
        progress or after `move_timeout`: in the pick-up with no part in the hand, the
        pick-up restarts, handled; else done (a ready pose near enough lets compose try)."""
        status = sup.status(context, s.slot)
        if status.met and s.waypoints:  # on to the next waypoint: restart the composition
            s.goals, s.waypoints = {"joint": s.waypoints[0]}, s.waypoints[1:]
            s.step_id += 1
            return Outcome.RUNNING
        if status.met:
            return Outcome.DONE
        if status.bad_progress or elapsed > sup.settings.move_timeout:
            sup.log(context, s, EventKind.NOT_CONVERGED, step=step)
            if action.name == sup.settings.pick_up and not (s.holding and sup.in_hand(s.holding)):
                sup.recover_pickup(context, s, action.args[0], q)
                return Outcome.HANDLED
            return Outcome.DONE
        return Outcome.RUNNING


def move_to(sup, context, s, goal: FrameGoal, X_GF: RigidTransform, q, straight=False) -> None:
    """Drive frame X_GF (on the gripper) to `goal`. Moves go by IK and the joint controller
    (the pose controller from a pre-grasp often ends pinned at the elbow's limit);
    `straight` ones (the lifts off a part) by the pose controller, whose path is a straight
    line in space; so does a move with no IK solution."""
    cfg = sup.settings
    s.waypoints = []
    if straight:
        s.slot, s.X_GF, s.goals = sup.slots[POSE], X_GF, {"pose": goal}
        return
    R_WF = sup.gripper().multiply(X_GF).rotation().matrix()
    X_WG = RigidTransform(goal.nearest(R_WF)).multiply(X_GF.inverse())
    # Arrive from above: first to the pose `transit` higher, then down to it, both on one
    # IK branch, so the fingers and the held part do not sweep the table's parts. A
    # carried part first rises straight up to, and arrives from, `carry_z` (see Supervisor).
    path = []
    z_min = s.carry_z if s.holding else -np.inf
    X_now = sup.gripper()
    if X_now.translation()[2] < z_min - cfg.carry_slack:
        p_up = np.r_[X_now.translation()[:2], z_min]
        if (q_up := sup.kinematics.solve_ik(RigidTransform(X_now.rotation(), p_up), q)) is not None:
            path, q = [q_up], q_up
    z_above = max(X_WG.translation()[2] + cfg.transit, z_min)
    above = RigidTransform(X_WG.rotation(), np.r_[X_WG.translation()[:2], z_above])
    if (q_above := sup.kinematics.solve_ik(above, q)) is not None:
        path, q = [*path, q_above], q_above
    q_goal = sup.kinematics.solve_ik(X_WG, q)
    if q_goal is not None and JOINT in sup.slots:
        s.slot, s.X_GF = sup.slots[JOINT], RigidTransform()
        s.goals, s.waypoints = {"joint": [*path, q_goal][0]}, [*path, q_goal][1:]
    else:
        sup.log(context, s, EventKind.NO_IK)
        s.slot, s.X_GF, s.goals = sup.slots[POSE], X_GF, {"pose": goal}


class Compose(StepHandler):
    """`compose`: the selected composition drives the held part's site onto the target's.

    With a selector that selects at every attempt (`Supervisor.reselects`), the entry may be
    a chain `escape → c`: its stages run in turn within `compose_updates` in all, as its
    walkouts do within T (`WalkoutWorker.run_stages`). The escape is a joint-space move, by
    the supervisor's joint slot, to the escape controller's goal (`ReadyController`: the
    held site `distance` above its goal, by the arm's IK near where the arm is), skipped
    when no IK reaches it; a composition that meets its objectives ends the step, and one
    that does not goes on to the next stage, if any."""

    def start(self, sup, context, s, action, step, q) -> None:
        """Select the composition (online at the action's first attempt, with a selector;
        else the ranking's best, or with retry "next" the next), set its goals and slot,
        and at the first attempt open the action's ConnectRecord. A selector of every
        attempt selects later, from the arm where the entry starts (`select`): until then
        the arm holds where it is."""
        s.escape, s.stages, s.escaping, s.stale = None, (), False, False
        if sup.reselects:
            s.selecting, s.waypoints = True, []
            s.slot, s.X_GF, s.goals = sup.slots[JOINT], RigidTransform(), {"joint": np.array(q)}
            return
        c = sup.connection(action)
        X_WT = sup.frame(c.target, c.target_site)
        selection_s = None
        if s.attempt == 0 and sup.selector is not None:
            ranked, selection_s = sup.selector(action, q, X_WT)
            s.ranked = {**s.ranked, str(action): ranked}  # new: the state is copied shallowly
        composition, p_hat = sup.composition_for(s, action)
        s.entry, s.compose_budget = (composition.label, p_hat), sup.settings.compose_updates
        self._compose(sup, s, action, composition, q)
        s.start_error = ready_error(sup, X_WT, s.X_GF, c.angles)
        if s.attempt == 0:  # the first attempt of this connect action
            s.connects.append(
                ConnectRecord(
                    str(action), c.part, c.target, composition.label, p_hat, [], selection_s
                )
            )

    def select(self, sup, context, s, action, q) -> None:
        """Rank the action's entries at arm angles q [rad] (`sup.selector`), take the best
        that has not failed in this action (all have: the best), record it (the action's
        ConnectRecord opens at its first attempt; later ones add their selection time) and
        start its first stage."""
        c = sup.connection(action)
        X_WT = sup.frame(c.target, c.target_site)
        ranked, seconds = sup.selector(action, q, X_WT)
        record = s.connects[-1] if s.attempt > 0 else None
        failed = {a["composition"] for a in record.attempts} if record is not None else set()
        entry, p_hat = ([(e, p) for e, p in ranked if e.label not in failed] or ranked)[0]
        s.selecting, s.entry = False, (entry.label, p_hat)
        s.stages = entry.stages if isinstance(entry, Chain) else (entry,)
        s.compose_budget = sup.settings.compose_updates
        s.start_error = ready_error(sup, X_WT, sup.site_in_gripper(c.part, c.part_site), c.angles)
        if record is None:
            s.connects.append(
                ConnectRecord(str(action), c.part, c.target, entry.label, p_hat, [], seconds)
            )
        else:
            record.selection_s = (record.selection_s or 0.0) + seconds
        self._next_stage(sup, context, s, action, q)

    def restart(self, sup, context, s, action, q) -> None:
        """Start this attempt's composition again from arm angles q [rad], with its goals
        and start error made there and its slot restarted (its commanded configuration
        from the measured arm), after a fault moved the arm as the step started."""
        composition, _ = sup.composition_for(s, action)
        s.step_id += 1  # restart the slot
        self._compose(sup, s, action, composition, q)
        c = sup.connection(action)
        s.start_error = ready_error(sup, sup.frame(c.target, c.target_site), s.X_GF, c.angles)
        s.stale = True  # between updates: the slot restarts at the next, after the next poll

    def _next_stage(self, sup, context, s, action, q) -> None:
        """Start the first of `s.stages` from arm angles q [rad]: the escape, or a
        composition."""
        stage, s.stages = s.stages[0], s.stages[1:]
        s.step_id += 1  # restart the slot
        s.escaping = sup.is_escape(action, stage)
        if not s.escaping:
            self._compose(sup, s, action, stage, q)
            return
        try:
            goal = escape_goal(sup, action, q)
        except ControllerError:  # no IK reaches the ready pose: on without it, as walkouts do
            s.escape, s.escaping = {"ran": False, "met": False, "updates": 0}, False
            sup.log(context, s, EventKind.ESCAPE, reason="no IK solution reaches the ready pose")
            self._next_stage(sup, context, s, action, q)
            return
        sup.log(context, s, EventKind.ESCAPE)
        s.slot, s.X_GF, s.goals = sup.slots[JOINT], RigidTransform(), {"joint": goal}

    def _compose(self, sup, s, action, composition: Composition, q) -> None:
        """Drive the held site onto the target's by `composition`, from arm angles q [rad]."""
        c = sup.connection(action)
        X_WT = sup.frame(c.target, c.target_site)
        s.slot = sup.slots[composition]
        s.X_GF = sup.site_in_gripper(c.part, c.part_site)
        kin = sup.kinematics
        request = GoalRequest(FrameGoal(X_WT.GetAsMatrix4(), c.angles), q, kin.q_lo, kin.q_hi)
        controllers = {name: sup.controller(name) for name in composition.priority}
        s.goals, s.compose_updates = goals_for(controllers, request), 0

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """Done when the composition meets its objectives, on bad progress, or after
        `compose_updates` updates (recorded for the connect attempt). A chain's escape ends
        likewise, or within the escape controller's tolerance of its goal, and its next
        stage starts with the updates left; so does a composition that is not its last."""
        if s.selecting:
            self.select(sup, context, s, action, q)
            return Outcome.RUNNING
        if s.stale:  # selected between updates: the slot has not updated since
            s.stale = False
            return Outcome.RUNNING
        status = sup.status(context, s.slot)
        met = bool(status.met)
        if s.escaping:  # met also within the escape controller's own tolerance
            tolerance = sup.controller(sup.escape_of(action)).tolerance
            met = met or float(np.max(np.abs(q - s.goals["joint"]))) <= tolerance
        if not (met or status.bad_progress or status.updates >= s.compose_budget):
            return Outcome.RUNNING
        updates, escaped = int(status.updates), s.escaping
        if escaped:
            s.escape, s.escaping = {"ran": True, "met": met, "updates": updates}, False
        s.compose_budget -= updates
        if s.stages and s.compose_budget > 0 and (escaped or not met):
            self._next_stage(sup, context, s, action, q)  # a met composition ends the entry
            return Outcome.RUNNING
        s.compose_updates = 0 if escaped else updates  # the connect's composition's updates
        return Outcome.DONE


def escape_goal(sup, action, q) -> np.ndarray:
    """The escape controller's goal [rad] (`ReadyController.goal`): the held site raised
    along its goal's z axis, by the supervisor's IK (of the gripper pose, composed with the
    site in the gripper), seeded at arm angles q [rad]; the goal is the target site at the
    allowed rotation nearest the held site's. ControllerError when no IK reaches it."""
    c = sup.connection(action)
    X_GF = sup.site_in_gripper(c.part, c.part_site)
    X_FG = X_GF.inverse()
    X_WT = sup.frame(c.target, c.target_site)
    R_WF = sup.gripper().multiply(X_GF).rotation().matrix()
    site = FrameGoal(FrameGoal(X_WT.GetAsMatrix4(), c.angles).nearest(R_WF), c.angles)
    kin = sup.kinematics

    def ik(X_WF, seed):
        return kin.solve_ik(RigidTransform(X_WF).multiply(X_FG), seed)

    request = GoalRequest(site, q, kin.q_lo, kin.q_hi, ik=ik)
    return sup.controller(sup.escape_of(action)).goal(request)


def ready_error(sup, X_WT: RigidTransform, X_GF: RigidTransform, angles) -> tuple:
    """([m], [rad]) between the held site and the ideal ready pose as the composition
    starts: the tracking error the walkouts' `ready` starts model."""
    X_WF = sup.gripper().multiply(X_GF)
    X_ready = X_WT.multiply(RigidTransform([0.0, 0.0, sup.settings.ready]))
    X_goal = RigidTransform(
        FrameGoal(X_ready.GetAsMatrix4(), angles).nearest(X_WF.rotation().matrix())
    )
    X_err = X_goal.InvertAndCompose(X_WF)
    angle = X_err.rotation().ToAngleAxis().angle()
    return float(np.linalg.norm(X_err.translation())), float(angle)


class Connect(StepHandler):
    """`connect`: the IKEA environment's connection check (`ccb.connection`)."""

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """Check at once, recorded as an attempt. Passed: request the connection weld,
        done. Failed, handled: the action again from its first move, or after
        `max_connect_attempts` the trial's failure."""
        c = sup.connection(action)
        check = check_connection(
            sup.frame(c.part, c.part_site).GetAsMatrix4(),
            sup.frame(c.target, c.target_site).GetAsMatrix4(),
            c.angles,
            CCB,
        )
        record = s.connects[-1]
        label, p_hat = s.entry
        record.attempts.append(
            {
                "success": bool(check.passed),
                "composition": label,  # the entry: a composition, or a chain "escape → c"
                "p_hat": p_hat,  # its p̂ (conditioned: at the state the attempt started from)
                "escape": s.escape,  # a chain's escape stage, or None
                "distance_m": float(check.distance),
                "reason": check.reason,
                "updates": s.compose_updates,
                "start_error_m": round(s.start_error[0], 5),
                "start_error_rad": round(s.start_error[1], 5),
                "t": round(context.get_time(), 3),
            }
        )
        if check.passed:
            s.welds = s.welds | {sup.connection_weld(c.part, c.target)}
            sup.log(context, s, EventKind.CONNECTED, part=c.part, target=c.target)
            s.attempt = 0
            return Outcome.DONE
        s.attempt += 1
        sup.log(
            context, s, EventKind.CONNECT_FAILED, part=c.part, target=c.target, reason=check.reason
        )
        if s.attempt >= sup.settings.max_connect_attempts:
            sup.fail(context, s, f"{action} failed {s.attempt} times")
            return Outcome.HANDLED
        ready = [i for i, st in enumerate(sup.steps(action)) if st.kind == "move"][0]
        sup.start_step(context, s, ready, q)
        return Outcome.HANDLED


class Retreat(StepHandler):
    """The back-off after an action other than the pick-up (not a step of the basis)."""

    def start(self, sup, context, s, action, step, q) -> None:
        """The gripper backs off `retreat` along world up, by the pose controller (a
        straight line)."""
        X = sup.gripper()
        X_up = RigidTransform(X.rotation(), X.translation() + [0.0, 0.0, sup.settings.retreat])
        move_to(sup, context, s, FrameGoal(X_up.GetAsMatrix4()), RigidTransform(), q, True)

    def poll(self, sup, context, s, action, step, elapsed, q) -> Outcome:
        """Done after `gripper_time`: the fingers, opened just before, are clear."""
        return Outcome.DONE if elapsed >= sup.settings.gripper_time else Outcome.RUNNING


MOVE_TARGETS = ("pre_grasp", "grasp", "post_grasp", "ready")  # ready: connect actions only

HANDLERS: dict[str, StepHandler] = {
    "gripper_open": GripperOpen(),
    "gripper_close": GripperClose(),
    "move": Move(),
    "compose": Compose(),
    "connect": Connect(),
}
"""The handler of each step kind the supervisor runs (the basis's `controller` and `action`
steps have none)."""

RETREAT = Retreat()
