"""The supervisor's transitions, one update at a time, against the swivel chair's station.

No simulation runs: the supervisor's inputs (the arm's angles, the parts' poses and each
composition's status) are fixed by the test, and `CalcForcedUnrestrictedUpdate` runs one
transition, as one controller period does. For every step kind: success, its time-out, and
the retry or recovery that follows a failure. The assemblies end to end are in
tests/test_assembly.py.
"""

import dataclasses

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform

from ccb.basis import Step, default_basis
from ccb.diagrams.assembly import Fault
from ccb.diagrams.scenario import load_scenario
from ccb.diagrams.station import ConnectionWeld, GraspWeld, Welds, build_station
from ccb.errors import ControllerError, ExecutionError, ModelError
from ccb.models.robot import load_robot
from ccb.pddl import Action, Plan
from ccb.settings import CONTROLLER_PERIOD, SupervisorSettings
from ccb.systems.composition import STATUS_FIELDS, composition_status
from ccb.systems.events import Event, EventKind, EventMatch
from ccb.systems.kinematics import ArmKinematics
from ccb.systems.supervisor import (
    JOINT,
    POSE,
    Mode,
    Supervisor,
    SupervisorState,
)

PICK_UP = Action("pick-up", ("column",))
INSERT = Action("insert", ("column", "base"))
PLAN = Plan((PICK_UP, INSERT, Action("pick-up", ("seat",))), 0.0)
PERIOD = CONTROLLER_PERIOD  # [s]
RIGHT = load_robot("baxter").arm("right")
NEUTRAL_ARM_Q = RIGHT.neutral
FINGER_OPEN = RIGHT.fingers.open


@pytest.fixture(scope="module")
def station():
    return build_station(load_scenario(furniture="swivel_chair", seed=0))


@pytest.fixture(scope="module")
def kinematics():
    return ArmKinematics("baxter", "right")


@pytest.fixture(scope="module")
def inserted(station, kinematics):
    """Arm angles [rad] and column pose with the column on the base's site, held at its grasp."""
    (c,) = (c for c in station.spec.connections if (c.part, c.target) == ("column", "base"))
    context = station.plant.CreateDefaultContext()
    X_WT = station.frame("base", c.target_site).CalcPoseInWorld(context)
    X_PS = station.frame("column", c.part_site).GetFixedPoseInBodyFrame()
    X_WP = X_WT.multiply(X_PS.inverse())
    X_PG = station.frame("column", "grasp").GetFixedPoseInBodyFrame()
    q = kinematics.solve_ik(X_WP.multiply(X_PG), np.array(NEUTRAL_ARM_Q))
    assert q is not None
    return q, X_WP


class Rig:
    """A supervisor with its inputs fixed: every composition's status, the arm, the parts."""

    def __init__(self, station, kinematics, plan=PLAN, **settings):
        basis = default_basis()
        self.space = basis.action_space("insert")
        self.slots = {JOINT: 0, POSE: 1, **{c: i + 2 for i, c in enumerate(self.space)}}
        ranked = {"insert": [(self.space[0], 0.9), (self.space[1], 0.8)]}
        self.settings = SupervisorSettings(**settings)
        self.station, self.plant = station, station.plant
        self.sup = Supervisor(station, plan, basis, ranked, self.slots, kinematics, self.settings)
        self.context = self.sup.CreateDefaultContext()
        self.plant_context = self.plant.CreateDefaultContext()
        self.arm(np.array(NEUTRAL_ARM_Q))
        self.status()

    def arm(self, q) -> None:
        self.q = np.asarray(q, dtype=float)
        self.sup.GetInputPort("arm_state").FixValue(self.context, np.r_[self.q, np.zeros(7)])
        for name, angle in zip(RIGHT.joints, self.q, strict=True):
            self.plant.GetJointByName(name).set_angle(self.plant_context, angle)
        self._fix_poses()

    def place(self, part: str, X_WP: RigidTransform) -> None:
        self.plant.SetFreeBodyPose(self.plant_context, self.station.part_body(part), X_WP)
        self._fix_poses()

    def at_gripper(self, part: str) -> None:
        """Put `part` where the gripper holds it: its grasp frame on the gripper frame."""
        X_WG = self.station.gripper_frame("right").CalcPoseInWorld(self.plant_context)
        X_PG = self.station.frame(part, "grasp").GetFixedPoseInBodyFrame()
        self.place(part, X_WG.multiply(X_PG.inverse()))

    def _fix_poses(self) -> None:
        poses = self.plant.get_body_poses_output_port().Eval(self.plant_context)
        self.sup.GetInputPort("body_poses").FixValue(self.context, AbstractValue.Make(poses))

    def status(self, met=False, bad=False, updates=0) -> None:
        """The status every composition reports."""
        for composition, i in self.slots.items():
            x = np.r_[0.0, float(met), float(bad), float(updates), np.zeros(len(composition))]
            self.sup.GetInputPort(f"status_{i}").FixValue(self.context, x)

    @property
    def s(self) -> SupervisorState:
        return self.sup.state(self.context)

    def set(self, **fields) -> SupervisorState:
        s = SupervisorState(step_started=self.context.get_time(), **fields)
        self.context.SetAbstractState(0, s)
        return s

    def edit(self, **fields) -> SupervisorState:
        """The state with `fields` changed."""
        s = dataclasses.replace(self.s, **fields)
        self.context.SetAbstractState(0, s)
        return s

    def tick(self, t: float | None = None) -> SupervisorState:
        """One update at `t` [s] (default: a period on)."""
        self.context.SetTime(self.context.get_time() + PERIOD if t is None else t)
        scratch = self.context.Clone()
        state = scratch.get_mutable_state()
        self.sup.CalcForcedUnrestrictedUpdate(self.context, state)
        self.context.SetAbstractState(0, state.get_abstract_state(0).get_value())
        return self.s

    def at(self, action: int, index: int, **fields) -> SupervisorState:
        """Step `index` of plan action `action` just started, with the state's `fields`."""
        self.set(action=action, **fields)
        s = self.tick()  # the action's first step, with the supervisor's view refreshed
        if index:
            self.sup.start_step(self.context, s, index, self.q)
            self.context.SetAbstractState(0, s)
        return self.s

    def until(self, mode: Mode, ticks: int = 5) -> SupervisorState:
        """Updates until the supervisor is in `mode` (at most `ticks`)."""
        for _ in range(ticks):
            if self.tick().mode is mode:
                break
        return self.s

    def after(self, seconds: float) -> SupervisorState:
        """One update `seconds` after the running step started."""
        return self.tick(self.s.step_started + seconds)

    def texts(self) -> list[str]:
        return [text for _, text in self.s.log]


@pytest.fixture
def rig(station, kinematics):
    return Rig(station, kinematics)


def kinds(s: SupervisorState) -> list[EventKind]:
    return [e.kind for e in s.events]


# ---- the machine around the steps ------------------------------------------------------


def test_an_action_starts_at_its_first_step(rig):
    s = rig.tick()
    assert (s.mode, s.action, s.step, s.step_id) == (Mode.GRIPPER_OPEN, 0, 0, 1)
    (event,) = s.events
    assert event == Event(PERIOD, EventKind.STEP, "(pick-up column)", Step("gripper_open"))
    assert s.log == [(PERIOD, "(pick-up column) gripper_open")]


def test_the_plan_completes_after_its_last_action(rig):
    rig.set(action=len(PLAN.actions))
    s = rig.tick()
    assert s.mode is Mode.DONE and s.done and s.success
    assert s.events[-1].kind is EventKind.PLAN_COMPLETE and rig.texts()[-1] == "plan complete"
    assert rig.tick().events == s.events  # stopped: no more transitions


def test_a_part_that_leaves_the_hand_restarts_its_pick_up(rig):
    grasp = Welds.grasp_name("right", "column")
    rig.at(1, 0, holding="column", welds=frozenset({grasp}), pickups={"column": 1})
    s = rig.tick()  # the column stands where it was placed, far from the fingers
    assert s.mode is Mode.START and s.action == 0
    assert kinds(s)[-1] is EventKind.LEFT_HAND and rig.texts()[-1] == "column left the hand"
    assert s.holding is None and grasp not in s.welds and s.pickups == {"column": 2}


def test_recoveries_are_bounded_by_max_pickups(station, kinematics):
    rig = Rig(station, kinematics, max_pickups=2)
    rig.at(1, 0, holding="column", pickups={"column": 1})
    s = rig.tick()
    assert s.mode is Mode.FAILED and s.done and not s.success
    assert s.failure == "column could not be picked up"
    failed = "trial failed: column could not be picked up"
    assert rig.texts()[-2:] == ["column left the hand", failed]
    assert s.gripper == FINGER_OPEN


def test_a_step_kind_without_a_handler_is_an_error(rig, monkeypatch):
    monkeypatch.setattr(rig.sup, "steps", lambda action: (Step("controller", "pos"),))
    with pytest.raises(ValueError, match="cannot run a 'controller' step"):
        rig.tick()


def test_the_step_output_drives_only_the_active_slot(rig):
    s = rig.at(1, 1)  # compose: the selected composition's slot
    for composition, i in rig.slots.items():
        out = rig.sup.GetOutputPort(f"step_{i}").Eval(rig.context)[0]
        assert out == (s.step_id if i == s.slot else -1.0), composition


# ---- gripper_open ----------------------------------------------------------------------


def test_gripper_open_waits_for_the_fingers(rig):
    rig.tick()
    assert rig.after(0.9 * rig.settings.gripper_time).mode is Mode.GRIPPER_OPEN
    s = rig.after(1.1 * rig.settings.gripper_time)
    assert (s.mode, s.step) == (Mode.MOVE, 1)
    assert rig.texts()[-1] == "(pick-up column) move pre_grasp"


def test_gripper_open_keeps_the_part_in_the_pick_up(rig):
    rig.at_gripper("column")
    grasp = Welds.grasp_name("right", "column")
    s = rig.at(0, 0, holding="column", welds=frozenset({grasp}))
    assert s.holding == "column" and grasp in s.welds


def test_gripper_open_releases_the_part_after_a_connect_then_retreats(rig, inserted):
    q, X_WP = inserted
    rig.arm(q)
    rig.place("column", X_WP)
    grasp = Welds.grasp_name("right", "column")
    s = rig.at(1, 3, holding="column", welds=frozenset({grasp}), gripper=0.0)
    assert s.mode is Mode.GRIPPER_OPEN and s.gripper == FINGER_OPEN
    assert s.holding is None and grasp not in s.welds
    s = rig.after(1.1 * rig.settings.gripper_time)
    assert s.mode is Mode.RETREAT and s.slot == rig.slots[POSE] and s.action == 1
    assert rig.texts()[-1] == "retreat"
    lifted = s.goals["pose"].X_WG[2, 3] - rig.sup.gripper().translation()[2]
    assert lifted == pytest.approx(rig.settings.retreat)
    assert rig.after(0.9 * rig.settings.gripper_time).mode is Mode.RETREAT
    s = rig.after(1.1 * rig.settings.gripper_time)
    assert (s.mode, s.action) == (Mode.START, 2)


def test_the_pick_up_ends_without_a_retreat(rig):
    rig.at_gripper("column")
    rig.at(0, 4, holding="column")  # move post_grasp: lifts by the pose controller
    assert rig.s.slot == rig.slots[POSE]
    rig.status(met=True)
    s = rig.tick()
    assert (s.mode, s.action) == (Mode.START, 1) and EventKind.RETREAT not in kinds(s)


# ---- gripper_close ---------------------------------------------------------------------


def test_gripper_close_on_the_part_grasps_it(rig):
    rig.at_gripper("column")
    s = rig.at(0, 3)
    width = rig.station.spec.part("column").grip_width
    assert s.mode is Mode.GRIPPER_CLOSE and s.gripper == RIGHT.fingers.opening_for(width)
    assert rig.after(0.9 * rig.settings.gripper_time).holding is None
    s = rig.after(1.1 * rig.settings.gripper_time)
    assert s.holding == "column" and s.welds == {Welds.grasp_name("right", "column")}
    assert s.carry_z > rig.sup.gripper().translation()[2]
    assert (s.mode, s.step) == (Mode.MOVE, 4)


def test_gripper_close_on_nothing_restarts_the_pick_up(rig):
    s = rig.at(0, 3)  # the column stands on the table, away from the fingers
    s = rig.after(1.1 * rig.settings.gripper_time)
    assert (s.mode, s.action, s.holding, s.welds) == (Mode.START, 0, None, frozenset())
    assert s.events[-1] == Event(
        s.events[-1].t, EventKind.CLOSED_ON_NOTHING, "(pick-up column)", part="column"
    )
    assert rig.texts()[-1] == "the grasp closed on nothing (column not at the fingers)"
    assert s.pickups == {"column": 1}
    assert rig.tick().mode is Mode.GRIPPER_OPEN  # the pick-up again, from its first step


# ---- move ------------------------------------------------------------------------------


def test_move_converged_starts_the_next_step(rig):
    s = rig.at(0, 2)  # move grasp; with no pre-grasp plan, a move by IK
    assert s.mode is Mode.MOVE and s.slot in (rig.slots[JOINT], rig.slots[POSE])
    rig.edit(waypoints=[])
    rig.status(met=True)
    s = rig.tick()
    assert (s.mode, s.step) == (Mode.GRIPPER_CLOSE, 3)


def test_move_goes_through_its_waypoints(rig):
    rig.at(0, 1)
    waypoints = [np.full(7, 0.1), np.full(7, 0.2)]
    s = rig.edit(slot=rig.slots[JOINT], waypoints=list(waypoints))
    step_id = s.step_id
    rig.status(met=True)
    s = rig.tick()
    assert s.mode is Mode.MOVE and s.step_id == step_id + 1  # the composition restarts
    assert np.array_equal(s.goals["joint"], waypoints[0]) and len(s.waypoints) == 1
    s = rig.tick()
    assert s.step_id == step_id + 2 and s.waypoints == []
    assert rig.tick().step == 2


def test_move_running_until_its_time_out(rig):
    rig.at(0, 1)
    timeout = rig.settings.move_timeout
    assert rig.after(0.99 * timeout).mode is Mode.MOVE
    s = rig.after(timeout + PERIOD)
    assert rig.texts()[-1] == "move pre_grasp did not converge"
    assert s.events[-1].kind is EventKind.NOT_CONVERGED
    assert (s.mode, s.action, s.pickups) == (Mode.START, 0, {"column": 1})  # pick-up again


def test_move_on_bad_progress_in_the_pick_up_restarts_it(rig):
    rig.at(0, 2)
    rig.status(bad=True)
    s = rig.tick()
    assert (s.mode, s.pickups) == (Mode.START, {"column": 1})
    assert rig.texts()[-1] == "move grasp did not converge"


def test_move_ready_timed_out_lets_compose_try(rig):
    s = rig.at(1, 0)  # move ready; nothing held (no in-hand check)
    assert s.mode is Mode.MOVE and rig.texts()[-1] == "(insert column base) move ready"
    s = rig.after(rig.settings.move_timeout + PERIOD)
    assert (s.mode, s.step) == (Mode.COMPOSE, 1)
    assert rig.texts()[-2:] == ["move ready did not converge", "(insert column base) compose"]


# ---- compose ---------------------------------------------------------------------------


def test_compose_starts_the_best_composition_and_records_the_connect(rig):
    s = rig.at(1, 1)
    assert s.mode is Mode.COMPOSE and s.slot == rig.slots[rig.space[0]]
    assert set(s.goals) == set(rig.space[0].priority)
    (record,) = s.connects
    assert (record.action, record.part, record.target) == ("(insert column base)", "column", "base")
    assert (record.composition, record.p_hat, record.attempts) == (rig.space[0].label, 0.9, [])


@pytest.mark.parametrize(
    "status", [dict(met=True, updates=12), dict(bad=True, updates=7), dict(updates=300)]
)
def test_compose_ends_met_on_bad_progress_or_after_its_updates(rig, status):
    rig.at(1, 1)
    rig.status(updates=299)
    assert rig.tick().mode is Mode.COMPOSE
    rig.status(**status)
    s = rig.tick()
    assert (s.mode, s.step, s.compose_updates) == (Mode.CONNECT, 2, status["updates"])


# ---- connect ---------------------------------------------------------------------------


def test_connect_on_the_site_requests_the_connection_weld(rig, inserted):
    q, X_WP = inserted
    rig.arm(q)
    rig.place("column", X_WP)
    rig.at(1, 1)
    rig.status(met=True, updates=10)
    assert rig.tick().mode is Mode.CONNECT
    s = rig.tick()
    assert (s.mode, s.step, s.attempt) == (Mode.GRIPPER_OPEN, 3, 0)
    assert Welds.connection_name("column", "base") in s.welds
    (attempt,) = s.connects[0].attempts
    assert attempt["success"] and attempt["updates"] == 10
    assert attempt["composition"] == rig.space[0].label
    assert rig.texts()[-2:] == ["connected column to base", "(insert column base) gripper_open"]


def test_connect_off_the_site_retries_from_the_ready_pose(rig):
    rig.at(1, 1)
    rig.status(met=True)
    rig.tick()
    s = rig.tick()  # the column stands on the table, not on the base
    assert (s.mode, s.step, s.attempt) == (Mode.MOVE, 0, 1)
    assert s.events[-2].kind is EventKind.CONNECT_FAILED
    assert rig.texts()[-1] == "(insert column base) move ready"
    assert not s.connects[0].attempts[0]["success"]
    assert rig.until(Mode.COMPOSE).mode is Mode.COMPOSE
    assert rig.s.slot == rig.slots[rig.space[0]]  # retry "same": the same composition again
    assert len(rig.s.connects) == 1  # one record per connect action, with its attempts


def test_connect_retry_next_takes_the_next_best(station, kinematics):
    rig = Rig(station, kinematics, retry="next")
    rig.at(1, 1)
    rig.status(met=True)
    rig.tick()
    assert rig.tick().attempt == 1  # failed
    s = rig.until(Mode.COMPOSE)  # move ready converged: compose again
    assert s.mode is Mode.COMPOSE and s.slot == rig.slots[rig.space[1]]


def test_connect_attempts_are_bounded(station, kinematics):
    rig = Rig(station, kinematics, max_connect_attempts=2)
    rig.at(1, 1)
    rig.status(met=True)
    s = rig.until(Mode.FAILED, ticks=10)
    assert s.mode is Mode.FAILED and s.failure == "(insert column base) failed 2 times"
    assert [e.kind for e in s.events].count(EventKind.CONNECT_FAILED) == 2
    assert len(s.connects[0].attempts) == 2


# ---- settings, events, welds, status ---------------------------------------------------


@pytest.mark.parametrize(
    "settings, message",
    [
        (dict(pick_up=""), "pick_up names an action"),
        (dict(in_hand=0.0), "in_hand must be positive"),
        (dict(branch_jump=-0.5), "branch_jump must be positive"),
        (dict(carry_slack=float("nan")), "carry_slack must be >= 0 m"),
    ],
)
def test_settings_are_checked(settings, message):
    with pytest.raises(ControllerError, match=message):
        SupervisorSettings(**settings)


def test_the_kinematics_are_those_of_the_stations_robot(station):
    with pytest.raises(ControllerError, match="kinematics are of robot 'panda', not the station's"):
        Rig(station, ArmKinematics("panda"))


def test_the_supervisor_drives_the_arm_of_its_kinematics(station):
    left = Rig(station, ArmKinematics("baxter", "left")).sup
    assert left.arm == "left" and left.grasp_weld("column") == "grasp/left/column"
    assert left.fingers == load_robot("baxter").arm("left").fingers
    assert left.state(left.CreateDefaultContext()).gripper == left.fingers.open


def test_events_read_as_the_log_and_match_as_faults_spell_them():
    move = Event(1.0, EventKind.STEP, "(insert seat column)", Step("move", "ready"))
    connect = Event(2.0, EventKind.STEP, "(insert seat column)", Step("connect"))
    done = Event(2.05, EventKind.CONNECTED, "(insert seat column)", part="seat", target="column")
    assert [e.text for e in (move, connect, done)] == [
        "(insert seat column) move ready",
        "(insert seat column) connect",
        "connected seat to column",
    ]
    assert [EventMatch.parse("connect")(e) for e in (move, connect, done)] == [0, 1, 0]
    assert EventMatch.parse("(insert seat column) move ready")(move)
    assert not EventMatch.parse("(insert column base) move ready")(move)
    assert EventMatch.parse("connected")(done) and EventMatch.parse("(insert seat column)")(done)
    assert EventMatch.parse("")(move)
    failed = Event(3.0, EventKind.CONNECT_FAILED, reason="too far")
    assert failed.text == "connect failed: too far"
    assert EventMatch.parse("connect failed")(failed)
    for bad in ("banana", "(insert seat column) teleport", 3):
        with pytest.raises(ExecutionError):
            EventMatch.parse(bad)
    with pytest.raises(ExecutionError, match="no event is 'banana'"):
        Fault("banana", "bump")


def test_weld_names_are_built_and_parsed_by_the_welds_api():
    assert Welds.grasp_name("right", "seat") == "grasp/right/seat"
    assert Welds.connection_name("seat", "column") == "connect/seat/column"
    assert Welds.parse("grasp/right/seat") == GraspWeld("right", "seat")
    assert Welds.parse("connect/seat/column") == ConnectionWeld("seat", "column")
    for bad in ("grasp/right", "weld/a/b", "connect//b", None):
        with pytest.raises(ModelError, match="not a weld name"):
            Welds.parse(bad)


def test_a_composition_status_is_named():
    x = np.array([0.5, 1.0, 0.0, 12.0, 0.2, 0.3])
    status = composition_status(x)
    assert (status.phi, status.met, status.bad_progress, status.updates) == (0.5, 1.0, 0.0, 12.0)
    assert len(STATUS_FIELDS) == 4
    status.updates = 13.0  # a view, not a copy
    assert x[3] == 13.0
