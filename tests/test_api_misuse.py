"""Misuse of the public Python API is a typed error at the boundary, never a crash in Drake.

Bad controller parameters fail when the basis loads; a bug inside a walkout ends the run
instead of being counted as a failed walkout; NaN, misshapen or wrongly typed arguments
(a string for a Scenario, None for a context, 2.5 for a step count) are CcbErrors; and a
placement that cannot succeed ends in one sentence, however large its `max_tries`.
"""

from __future__ import annotations

import dataclasses
import math
import signal
from contextlib import contextmanager
from typing import ClassVar

import numpy as np
import pytest
import yaml
from pydrake.math import RigidTransform

from ccb import controllers as C
from ccb.basis import CausalControlBasis, ControllerSpec, default_basis
from ccb.composer import CompiledUpdate, Composer, Progress
from ccb.composition import Composition
from ccb.controllers import (
    FrameGoal,
    FrameState,
    PoseController,
    PositionController,
    RotationController,
    ScrewController,
)
from ccb.diagrams import station as S
from ccb.diagrams.compose import run_compose
from ccb.diagrams.runner import run_walkouts
from ccb.diagrams.scenario import Placement, Scenario
from ccb.diagrams.station import build_station, hold_inputs, sample_placement
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import BasisError, ControllerError, ExecutionError, ModelError, ScenarioError
from ccb.models.furniture import load_furniture
from ccb.models.robot import load_robot
from ccb.settings import ComposerSettings, SupervisorSettings
from ccb.stats import Outcome
from ccb.systems.composition import NullspaceComposition
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics

KIN = ArmKinematics("baxter", "right")
GRASP = RigidTransform([0.0, 0.0, 0.1])
Q = np.array([0.2, -0.4, 0.1, 1.2, 0.3, 0.8, -0.2])
KINEMATIC = WalkoutConfig(fidelity="kinematic", steps=5)
POS_ROT = Composition.parse("pos ◁ rot")


@contextmanager
def within(seconds: int):
    """Fail (TimeoutError) unless the block ends within `seconds` [s]: a hang is a failure."""

    def expire(signum, frame):
        raise TimeoutError(f"still running after {seconds} s")

    previous = signal.signal(signal.SIGALRM, expire)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, previous)


def basis_with(controller: str, **changes) -> str:
    """The default basis's YAML with `changes` to one controller's spec."""
    data = default_basis().to_dict()
    data["controllers"][controller].update(changes)
    return yaml.safe_dump(data, allow_unicode=True, sort_keys=False)


# ---- 1. controller parameters are checked when the basis loads ------------------------------


@pytest.mark.parametrize(
    ("controller", "changes", "message"),
    [
        ("pose", {"params": {"angle_tolerance": 0}}, "'pose' .* angle_tolerance .* not 0"),
        ("pose", {"params": {"angle_tolerance": -0.05}}, "angle_tolerance .* positive"),
        ("pose", {"params": {"max_angle_step": -0.1}}, "max_angle_step .* positive"),
        ("pos", {"kind": "pose", "params": {"angle_tolerance": 0.0}}, "'pos' \\(pose\\)"),
        ("pos", {"params": {"gain": 0}}, "'pos' .* gain must be a positive number"),
        ("pos", {"params": {"gain": True}}, "gain must be a positive number, not True"),
        ("pos", {"params": {"gain": 1.5}}, "gain must be at most 1"),
        ("rot", {"params": {"max_step": "0.1"}}, "'rot' .* max_step .* not '0.1'"),
        ("rot", {"params": {"max_step": 10**400}}, "a number of over 100 digits"),
        ("rot", {"params": {"speed": 2.0}}, "'rot' has no parameter 'speed'"),
        ("rot", {"params": {"tolerance": 0.1}}, "repeat its tolerance"),
        ("screw", {"params": {"theta": 0}}, "'screw' .* theta must be a positive number"),
        ("screw", {"params": {"theta": -1.5708}}, "theta must be a positive number"),
        ("screw", {"params": {"theta": 7.0}}, "theta must be less than a full turn"),
        ("screw", {"params": {"joint": 7}}, "joint must be an arm joint 0..6, not 7"),
        ("screw", {"params": {"joint": True}}, "joint must be an arm joint 0..6, not True"),
        ("screw", {"params": {"joint": 6.0}}, "joint must be an arm joint 0..6, not 6.0"),
    ],
)
def test_a_bad_controller_parameter_fails_when_the_basis_loads(controller, changes, message):
    with pytest.raises(BasisError, match=message):
        CausalControlBasis.from_yaml(basis_with(controller, **changes))


def test_a_basis_built_in_python_checks_its_controllers_too():
    with pytest.raises(BasisError, match="'p' \\(pose\\): pose angle_tolerance"):
        ControllerSpec("p", "pose", 0.005, params={"angle_tolerance": 0.0})
    # A kind registered later (a user's) is checked where its controllers are made.
    ControllerSpec("mine", "not_registered_yet", 0.01, params={"anything": 1})


@pytest.mark.parametrize(
    "make",
    [
        lambda: PoseController(angle_tolerance=0.0),
        lambda: PoseController(max_angle_step=-0.1),
        lambda: PositionController(tolerance=math.inf),
        lambda: RotationController(gain="fast"),
        lambda: ScrewController(theta=math.nan),
        lambda: ScrewController(joint=True),
        lambda: C.make_controller("pose", angle_tolerance=-1.0),
    ],
)
def test_every_parameter_is_checked_where_a_controller_is_made(make):
    with pytest.raises(ControllerError, match="must be|joint"):
        make()


def test_parameters_are_stored_as_floats():
    c = PoseController(tolerance=1, angle_tolerance=np.float32(0.5))
    assert type(c.tolerance) is float and type(c.angle_tolerance) is float
    assert ScrewController(joint=np.int64(5)).joint == 5


# ---- 2. a bug inside a walkout ends the run; a fault is a failed walkout ------------------


@dataclasses.dataclass(frozen=True)
class Raising(PositionController):
    """A position controller whose step raises `error` (a user's buggy Python step)."""

    error: BaseException | None = None

    def step(self, frame, goal):
        raise self.error


@pytest.fixture(scope="module")
def worker():
    controllers = {"pos": PositionController(), "rot": RotationController()}
    return WalkoutWorker(KINEMATIC, controllers=controllers)


@pytest.fixture
def raising(worker):
    """Set the worker's pos controller to one that raises the given error."""

    def use(error):
        worker.controllers["pos"] = Raising(error=error)
        return worker

    yield use
    worker.controllers["pos"] = PositionController()


@pytest.mark.parametrize(
    "error",
    [
        ZeroDivisionError("division by zero"),
        TypeError("unsupported operand"),
        AttributeError("no attribute 'J'"),
        NameError("name 'q' is not defined"),
        KeyError("pos"),
        IndexError("index 7 is out of bounds"),
        AssertionError("never"),
        ValueError("operands could not be broadcast"),
        NotImplementedError("no step"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_a_bug_inside_a_walkout_ends_the_run(raising, error):
    worker = raising(error)
    with pytest.raises(type(error)) as info:
        worker.run("pos ◁ rot", 3, 0)
    assert "in walkout 3 of pos ◁ rot" in " ".join(getattr(info.value, "__notes__", []))


@pytest.mark.parametrize(
    "error",
    [
        RuntimeError("SAP did not converge"),
        ControllerError("the goal is outside the workspace"),
        FloatingPointError("overflow"),
        OverflowError("math range error"),
        np.linalg.LinAlgError("SVD did not converge"),
    ],
    ids=lambda e: type(e).__name__,
)
def test_a_numerical_fault_is_still_a_failed_walkout(raising, error):
    result = raising(error).run("pos ◁ rot", 0, 0)
    assert result.outcome is Outcome.FAILED
    assert result.error == f"{type(error).__name__}: {error}"


def test_a_walkout_run_fails_with_the_bug_of_a_user_controller(monkeypatch):
    @dataclasses.dataclass(frozen=True)
    class Buggy(PositionController):
        kind: ClassVar[str] = "buggy"

        def step(self, frame, goal):
            return 1 / 0

    monkeypatch.setitem(C.CONTROLLER_KINDS, "buggy", Buggy)
    basis = CausalControlBasis.from_yaml(basis_with("pos", kind="buggy"))
    with pytest.raises(ExecutionError, match="ZeroDivisionError") as info:  # one sentence
        run_walkouts(KINEMATIC, ["pos ◁ rot"], 2, 0, workers=1, progress=False, basis=basis)
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    with pytest.raises(ExecutionError, match="ZeroDivisionError"):  # the point-wise method too
        run_walkouts(KINEMATIC, ["pos ◁ rot"], 1, 0, workers=1, progress=False, basis=basis,
                     method="pointwise")  # fmt: skip


# ---- 3. typed errors at the public Python boundary -----------------------------------------


@pytest.mark.parametrize("scenario", ["table", 3, {"furniture": "table"}])
def test_build_station_takes_a_scenario(scenario):
    with pytest.raises(ScenarioError, match="takes a Scenario, not .*load_scenario") as info:
        build_station(scenario)
    if scenario == "table":
        assert "load_scenario(furniture='table')" in str(info.value)


@pytest.fixture(scope="module")
def table_station():
    station = build_station(Scenario(furniture="table"))
    return station, station.CreateDefaultContext()


@pytest.mark.parametrize(
    ("args", "error", "message"),
    [
        ((None,), ModelError, "must be a Drake Context"),
        (("context",), ModelError, "must be a Drake Context"),
        (("plant",), ModelError, "the station's own context"),
        (("ok", {"right": [0.1] * 6}), ControllerError, "right arm's pose must be 7 finite"),
        (("ok", {"right": [math.nan] * 7}), ControllerError, "right arm's pose must be 7 finite"),
        (("ok", {"left": "bent"}), ControllerError, "left arm's pose must be 7 joint angles"),
        (("ok", {"middle": [0.0] * 7}), ControllerError, r"q maps arm names \(right, left\)"),
        (("ok", [0.0] * 7), ControllerError, r"q maps arm names \(right, left\)"),
        (("ok", None, math.nan), ControllerError, "gripper's opening"),
        (("ok", None, 0.5), ControllerError, "gripper's opening"),
    ],
)
def test_hold_inputs_checks_its_context_and_poses(table_station, args, error, message):
    station, context = table_station
    first = {"ok": context, "plant": station.plant.CreateDefaultContext()}.get(args[0], args[0])
    with pytest.raises(error, match=message):
        hold_inputs(station, first, *args[1:])


def test_station_helpers_check_their_context(table_station):
    station, context = table_station
    with pytest.raises(ModelError, match="must be a Drake Context"):
        station.welds.set(None, station.welds.names[0], True)
    with pytest.raises(ModelError, match="no part 'sofa'"):
        station.frame("sofa", "grasp")
    with pytest.raises(ModelError, match="robot 'baxter' has no arm 'middle'; it has: right, left"):
        S.arm_positions(station, context, "middle")


@pytest.mark.parametrize(
    ("changes", "error", "message"),
    [
        ({"steps": 2.5}, ControllerError, "steps must be a positive integer, not 2.5"),
        ({"steps": True}, ControllerError, "steps must be a positive integer, not True"),
        ({"steps": "300"}, ControllerError, "steps must be a positive integer"),
        ({"action": 3}, ControllerError, "3 is not a connect action"),
        ({"composition": 42}, ControllerError, "A composition is a label or a list"),
        ({"part": 7}, ControllerError, "the part must be a part's name"),
        ({"record": 1}, ControllerError, "a recording is written to a path"),
        ({"basis": "furniture"}, ControllerError, "must be a CausalControlBasis"),
        ({"scenario": "table"}, ScenarioError, "takes a Scenario"),
    ],
)
def test_run_compose_checks_its_arguments_before_building(changes, error, message):
    args = {"scenario": Scenario(), "action": "insert", "composition": POS_ROT} | changes
    with pytest.raises(error, match=message):
        run_compose(**args)


def _start(worker):
    return worker.sample(np.random.default_rng(0))


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda s: (s[0] * math.nan, s[1], s[2]), "q_start must be finite"),
        (lambda s: (s[0], np.r_[s[1][:3], math.inf, s[1][4:]], s[2]), "q_goal must be finite"),
        (lambda s: (s[0][:6], s[1], s[2]), "q_start must be the right arm's 7 joint angles"),
        (lambda s: (s[0], s[1], "X"), "target pose X_WT must be numbers"),
        (lambda s: (s[0], s[1], np.full((4, 4), math.nan)), "X_WT contains NaN"),
        (lambda s: (s[0], s[1], 2 * np.eye(4)), "X_WT is not a rigid transform"),
        (lambda s: (s[0], s[1]), "a walkout start is \\(q_start, q_goal, X_WT\\)"),
        (lambda s: 7, "a walkout start is"),
    ],
)
def test_a_walkout_start_must_be_finite_and_shaped(worker, edit, message):
    with pytest.raises(ControllerError, match=message):
        worker.run("pos ◁ rot", start=edit(_start(worker)))


def test_walkout_worker_entries_check_their_arguments(worker):
    q_start, q_goal, X_WT = _start(worker)
    with pytest.raises(ControllerError, match="must be finite"):
        worker.collision_free(q_start * math.nan, X_WT)  # Drake aborted the process here
    with pytest.raises(ControllerError, match="7 joint angles"):
        worker.collision_free(q_start[:6], X_WT)
    with pytest.raises(ControllerError, match="numpy Generator"):
        worker.sample(0)
    with pytest.raises(ControllerError, match="dynamic walkouts only"):
        worker.run("pos ◁ rot", path=[])
    with pytest.raises(ControllerError, match="X_WS contains NaN"):
        worker.start_at(q_start, RigidTransform([math.nan, 0.0, 0.0]))
    with pytest.raises(ControllerError, match="Controllers"):
        WalkoutWorker(KINEMATIC, controllers={"pos": "fast"})


def _frame(q=Q):
    return KIN.frame_state(q, GRASP)


def _goal():
    X = np.eye(4)
    X[:3, 3] = _frame().p_WF + [0.05, 0.0, 0.0]
    return X


@pytest.mark.parametrize(
    ("call", "message"),
    [
        # These read or wrote past the arrays' ends in compiled code, or crashed in numpy.
        (lambda: KIN.frame_state(Q[:6], GRASP), "7 joint angles .* shape \\(6,\\)"),
        (lambda: KIN.frame_state(np.r_[Q, 0.0], GRASP), "shape \\(8,\\)"),
        (lambda: KIN.frame_state(Q, None), "X_GF must be a RigidTransform"),
        (lambda: KIN.gripper_pose(Q[:6]), "7 joint angles"),
        (lambda: KIN.solve_ik(KIN.gripper_pose(Q), Q * math.nan), "IK seed must be finite"),
        (lambda: KIN.check_reachable([0.5, 0.0], GRASP), "goal position is \\(x, y, z\\)"),
        (
            lambda: ScrewController().step(
                FrameState(np.eye(3), np.zeros(3), np.zeros((6, 3)), np.zeros(3)), 0.3
            ),
            "screw joint 6 is not one of the arm's 3 joints",
        ),
        (lambda: PositionController().step(_frame(), "x"), "goal pose must be numbers"),
        (lambda: ScrewController().step(_frame(), "x"), "screw goal must be numbers"),
        (lambda: PositionController().step(Q, _goal()), "steps from a FrameState"),
        (lambda: FrameGoal(np.eye(4), angles="abc"), "angles are None or a list"),
        (lambda: FrameGoal(np.eye(4), angles=(math.nan,)), "angles are None or a list"),
        (lambda: ScrewController().goal_from(math.nan, -3.0, 3.0), "finite angles"),
    ],
)
def test_controller_and_kinematics_entries_refuse_misshapen_input(call, message):
    with pytest.raises(ControllerError, match=message):
        call()


def test_a_nan_goal_or_q_is_still_a_fault_not_an_error():
    step = PositionController().step(_frame(), _goal() * math.nan)
    assert not np.isfinite(step.dx).any()
    composer = Composer(KIN.q_lo, KIN.q_hi, KIN.v_max)
    progress = Progress()
    assert np.array_equal(composer.step([step], Q, progress), np.zeros(7))
    assert progress.faults == 1


@pytest.fixture(scope="module")
def composer():
    return Composer(KIN.q_lo, KIN.q_hi, KIN.v_max)


def test_composer_entries_refuse_misshapen_input(composer):
    step = PositionController().step(_frame(), _goal())
    with pytest.raises(ControllerError, match="q_cmd needs the arm's 7 joint angles"):
        composer.step([step], Q[:6], Progress())
    with pytest.raises(ControllerError, match="q_cmd needs the arm's 7"):
        composer.step([step], np.r_[Q, 1.0, 2.0], Progress())
    wide = C.TaskStep(np.ones((3, 6)), np.ones(3), 1.0, 1.0, False)
    with pytest.raises(ControllerError, match="Jacobians need the arm's 7 columns, not 6"):
        composer.step([wide], Q, Progress())
    with pytest.raises(ControllerError, match="one TaskStep or more"):
        composer.step([(step.J, step.dx)], Q, Progress())
    with pytest.raises(ControllerError, match="progress is a Progress"):
        composer.step([step], Q, None)
    with pytest.raises(ControllerError, match="one entry a joint"):
        Composer(KIN.q_lo[:6], KIN.q_hi, KIN.v_max)
    compiled = CompiledUpdate(composer, [PositionController(), RotationController()], KIN.chain)
    tasks = compiled.pack([_goal(), _goal()])
    X_EF = GRASP.GetAsMatrix4()
    with pytest.raises(ControllerError, match="q needs the arm's 7 joint angles"):
        compiled.update(Q[:6], Q[:6], X_EF, tasks, Progress())
    with pytest.raises(ControllerError, match="X_EF is a 4x4 pose"):
        compiled.update(Q, Q, np.eye(3), tasks, Progress())
    with pytest.raises(ControllerError, match="as many goals, not 1"):
        compiled.pack([_goal()])
    other = CompiledUpdate(composer, [PositionController()], KIN.chain).pack([_goal()])
    with pytest.raises(ControllerError, match="what its pack"):
        compiled.update(Q, Q, X_EF, other, Progress())
    with pytest.raises(ControllerError, match="chain of the composer's 7 joints"):
        CompiledUpdate(composer, [PositionController()], (KIN.chain[0][:5], KIN.chain[1]))


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: ComposerSettings(window=2.5), "window must be a positive integer"),
        (lambda: ComposerSettings(window=True), "window must be a positive integer"),
        (lambda: ComposerSettings(formula="fastest"), "unknown formula"),
        (lambda: ComposerSettings(progress=1.5), "progress must be a fraction"),
        (lambda: ComposerSettings(period=math.nan), r"period must be in \(0, 1\] s"),
        (lambda: ComposerSettings(margin=-0.01), "margin must be a number >= 0"),
        (
            lambda: NullspaceComposition(Composition.parse("pos"), KIN, end_after=2.5),
            "end_after must be an integer",
        ),
        (lambda: NullspaceComposition("pos", KIN), "needs a Composition"),
        (lambda: ControllerSystem("pos", "pos", KIN), "wraps a Controller"),
        (lambda: WalkoutConfig(steps=True).validate(), "steps must be a positive integer"),
        (lambda: WalkoutConfig(sample_tries=0.5).validate(), "sample_tries must be a positive"),
        (lambda: WalkoutConfig(time_step="0.05").validate(), "time step must be positive"),
        (lambda: WalkoutConfig(arm="middle").validate(), "robot 'baxter' has no arm 'middle'"),
        (lambda: WalkoutConfig(robot=42).validate(), "robot must be a description, not 42"),
        (lambda: WalkoutConfig(ready_distance=(0.07, 0.05)).validate(), "ready distance"),
        (lambda: SupervisorSettings(compose_updates=2.5), "compose_updates must be a positive"),
        (lambda: SupervisorSettings(move_timeout=-1.0), "move_timeout must be positive"),
        (lambda: SupervisorSettings(retry="again"), "unknown retry"),
    ],
)
def test_settings_of_the_wrong_type_or_range_are_refused(make, message):
    with pytest.raises(ControllerError, match=message):
        make()


def test_a_walkout_robot_with_bad_gains_is_refused():
    """The arm's gains are its description's (they were WalkoutConfig.arm_kp, arm_kd)."""
    panda = load_robot("panda")
    bad = dataclasses.replace(panda, arms=[dataclasses.replace(panda.arms[0], kd=-40.0)])
    with pytest.raises(ControllerError, match="kd of arm 'panda' of robot 'panda' must be"):
        WalkoutWorker(WalkoutConfig(robot=bad, fidelity="kinematic"))


# ---- 4. placement ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"x": [-math.inf, math.inf]}, "placement.x must be finite"),
        ({"y": [-0.7, math.inf]}, "placement.y must be finite"),
        ({"yaw": [math.nan, math.nan]}, "placement.yaw must be finite"),
        ({"reach_center": [0.0, math.inf]}, "reach_center must be finite"),
        ({"reach_radius": math.inf}, "reach_radius must be positive"),
        ({"clearance": math.nan}, "clearance must be >= 0"),
        ({"max_tries": 2.5}, "max_tries must be a positive integer"),
        ({"max_tries": True}, "max_tries must be a positive integer"),
    ],
)
def test_placement_bounds_must_be_finite(changes, message):
    with pytest.raises(ScenarioError, match=message):
        sample_placement(load_furniture("table"), Scenario(placement=Placement(**changes)))


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"clearance": 5.0}, "cannot fit on the work table with a clearance of 5 m"),
        ({"reach_center": [3.0, 3.0], "reach_radius": 0.5}, "outside the reach disc"),
    ],
)
def test_an_impossible_placement_is_refused_at_once(changes, message):
    with within(20), pytest.raises(ScenarioError, match=message):
        placement = Placement(max_tries=10**9, **changes)
        sample_placement(load_furniture("table"), Scenario(placement=placement))


def test_an_impossible_placement_stops_within_its_draw_budget(monkeypatch):
    # With 0.5 m of clearance no leg fits beside the table top in the 0.30 x 0.65 m region
    # the free parts are drawn in, though the discs' area would fit on the work table:
    # rejection sampling finds out only by drawing, and used to draw 20 x 10⁹ times.
    monkeypatch.setattr(S, "PLACEMENT_DRAWS", 5000)
    placement = Placement(clearance=0.5, max_tries=10**9)
    with within(30), pytest.raises(ScenarioError, match="without overlap in 5000 draws"):
        sample_placement(load_furniture("table"), Scenario(placement=placement))


def test_the_draw_budget_leaves_every_default_placement_as_it_was(monkeypatch):
    # The defaults' worst case, 20 restarts of 5 parts at 2000 tries, fits in the budget.
    assert S.PLACEMENT_DRAWS >= S.PLACEMENT_RESTARTS * 5 * Placement().max_tries
    spec = load_furniture("table")
    budgeted = [sample_placement(spec, Scenario(seed=seed)) for seed in range(3)]
    monkeypatch.setattr(S, "PLACEMENT_DRAWS", 10**12)
    unbounded = [sample_placement(spec, Scenario(seed=seed)) for seed in range(3)]
    for a, b in zip(budgeted, unbounded, strict=True):
        assert all(np.array_equal(a[n].GetAsMatrix4(), b[n].GetAsMatrix4()) for n in a)


# ---- 4. arguments that used to escape as Python's or Drake's errors ------------------------


def test_build_station_takes_a_meshcat_or_none():
    with pytest.raises(ScenarioError, match="meshcat must be a pydrake Meshcat or None"):
        build_station(None, meshcat=5)


def test_a_recording_path_is_checked_before_any_simulation(tmp_path, monkeypatch):
    def never(*args, **kwargs):
        raise AssertionError("built a station before checking the recording path")

    monkeypatch.setattr(S, "build_station", never)
    with pytest.raises(ScenarioError, match="the recording .* is a directory"):
        S.run_station(Scenario(), 0.01, record=tmp_path)
    with pytest.raises(ControllerError, match="the recording .* is a directory"):
        run_compose(Scenario(), "insert", "pos ◁ rot", steps=1, record=tmp_path)


def test_make_controller_refuses_kind_as_a_parameter():
    with pytest.raises(ControllerError, match="'pos' has no parameter 'kind'"):
        C.make_controller("pos", kind="rot")


def test_an_unknown_kind_says_where_to_register_it():
    with pytest.raises(ControllerError, match="unknown controller kind 'zdiv'.*workers=1"):
        C.make_controller("zdiv")


@pytest.mark.parametrize(
    "make", [lambda: Composition(5), lambda: POS_ROT.validate_for(5)], ids=["init", "validate"]
)
def test_a_composition_refuses_a_number_for_names(make):
    with pytest.raises(ControllerError, match="sequence of controller names, not 5"):
        make()


def test_action_space_takes_an_action_name_and_lists_each_once():
    basis = default_basis()
    with pytest.raises(BasisError, match="an action is named by a string"):
        basis.action_space(["insert"])
    with pytest.raises(BasisError, match="unknown action 'x'") as info:
        basis.action_space("x")
    listed = str(info.value).split("the basis has ")[1].rstrip(".").split(", ")
    assert len(listed) == len(set(listed)) and {"insert", "screw"} <= set(listed)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"spec": "table"},
        {"spec": None},
        {"goal": 5},
        {"connected": 5},
        {"search": []},
        {"heuristic": {}},
    ],
    ids=lambda k: f"{next(iter(k))}={next(iter(k.values()))!r}",
)
def test_plan_arguments_are_planning_errors(kwargs):
    from ccb.errors import PlanningError
    from ccb.pddl import plan

    kwargs = {"spec": load_furniture("swivel_chair"), **kwargs}
    with pytest.raises(PlanningError):
        plan(**kwargs)


def test_a_walkout_worker_takes_a_mapping_of_controllers():
    with pytest.raises(ControllerError, match="map names to Controllers, not 5"):
        WalkoutWorker(KINEMATIC, controllers=5)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("a", "b", 1), "q_lo must be numbers"),
        (([1.0] * 7, [0.0] * 7, 1.0), "q_lo must not exceed q_hi"),
        (([0.0] * 7, [1.0] * 7, -1.0), "v_max must be finite and >= 0"),
        (([0.0] * 7, [1.0] * 7, math.nan), "v_max must be finite and >= 0"),
    ],
)
def test_composer_limits_are_checked(args, message):
    with pytest.raises(ControllerError, match=message):
        Composer(*args)


def test_a_composer_takes_one_velocity_limit_for_all_joints():
    composer = Composer([0.0] * 7, [1.0] * 7, 1.0)
    assert composer.v_max.tolist() == [1.0] * 7


def test_a_walkout_config_stays_hashable_and_takes_numpy_numbers():
    import pickle

    config = WalkoutConfig(ready_distance=[0.05, 0.07]).validate()
    assert config.ready_distance == (0.05, 0.07)
    assert pickle.loads(pickle.dumps(config)) == config and hash(config) is not None
    config = WalkoutConfig(steps=np.int64(5), time_step=np.float32(0.05)).validate()
    assert type(config.steps) is int and config.time_step == 0.05


@pytest.mark.parametrize(
    "kwargs",
    [{"index": True}, {"index": -1}, {"seed": -5}, {"seed": 2**70}, {"seed": np.bool_(True)}],
    ids=repr,
)
def test_a_walkout_index_and_seed_are_non_negative_integers(worker, kwargs):
    from ccb.errors import EstimatesError

    with pytest.raises(EstimatesError, match="must be"):
        worker.run("pos ◁ rot", **kwargs)
    with pytest.raises(EstimatesError, match="must be"):
        worker.pointwise("pos ◁ rot", **kwargs)


def test_a_walkout_takes_numpy_integers(worker):
    result = worker.run("pos ◁ rot", np.int64(2), np.int64(3))
    assert result == dataclasses.replace(worker.run("pos ◁ rot", 2, 3), seconds=result.seconds)
    assert math.isfinite(worker.pointwise("pos ◁ rot", np.int64(2), np.uint32(3)))


def test_a_start_outside_the_joint_limits_is_refused(worker, table_station):
    with pytest.raises(ControllerError, match="q_start must be within the arm's joint limits"):
        worker.run("pos ◁ rot", start=([1e300] * 7, [0.0] * 7, RigidTransform()))
    with pytest.raises(ControllerError, match="q_goal must be within the arm's joint limits"):
        worker.run("pos ◁ rot", start=(KIN.q_lo, KIN.q_hi + 0.1, RigidTransform()))
    station, context = table_station
    with pytest.raises(ControllerError, match="right arm's pose must be within its joint"):
        hold_inputs(station, context, {"right": [100.0] * 7})
    hold_inputs(station, context, {"left": KIN.q_hi + 1e-9})  # a hair over: clipped elsewhere


@dataclasses.dataclass(frozen=True)
class Returning(PositionController):
    """A position controller whose step returns `what(step)` (a user's bad return)."""

    what: object = None

    def step(self, frame, goal):
        return self.what(PositionController.step(self, frame, goal))


def _narrow(s):
    return C.TaskStep(s.J[:, :6], s.dx, s.phi, s.normalized, s.met)


def _short_dx(s):
    return C.TaskStep(s.J, s.dx[:2], s.phi, s.normalized, s.met)


@pytest.mark.parametrize(
    ("what", "message"),
    [
        (lambda s: None, "one TaskStep or more.*NoneType"),
        (_narrow, "Jacobians need the arm's 7 columns"),
        (_short_dx, "needs dx of shape \\(3,\\)"),
    ],
    ids=["None", "narrow J", "short dx"],
)
def test_a_bad_task_step_ends_the_run(worker, what, message):
    worker.controllers["pos"] = Returning(what=what)
    try:
        with pytest.raises(ControllerError, match=message) as info:
            worker.run("pos ◁ rot", 3, 0)
    finally:
        worker.controllers["pos"] = PositionController()
    assert isinstance(info.value, TypeError)  # a bug, not a failed walkout
    assert "in walkout 3 of pos ◁ rot" in " ".join(getattr(info.value, "__notes__", []))


def test_a_bad_task_step_ends_a_dynamic_run_too():
    controllers = {"pos": Returning(what=lambda s: None), "rot": RotationController()}
    worker = WalkoutWorker(WalkoutConfig(steps=2), controllers=controllers)
    with pytest.raises(ControllerError, match="one TaskStep or more"):
        worker.run("pos ◁ rot", 0, 0)
