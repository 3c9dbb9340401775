"""Numerical faults (issue 8): singular Jacobians give bounded commands, and no NaN or
infinity reaches the plant, on Baxter's real kinematics and Drake systems."""

import math

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder

from ccb.composer import Composer, Progress
from ccb.composition import Composition
from ccb.controllers import (
    FrameGoal,
    PoseController,
    PositionController,
    RotationController,
    ScrewController,
    TaskStep,
)
from ccb.nullspace import DEFAULT_DAMPING, DEFAULT_THRESHOLD, compose, damped_pinv, step_bounds
from ccb.settings import ComposerSettings
from ccb.systems.composition import NullspaceComposition
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics

KIN = ArmKinematics("baxter", "right")
GRASP = RigidTransform([0.0, 0.0, 0.1])  # F 10 cm ahead of the gripper frame [m]
SETTINGS = ComposerSettings()
# An outstretched arm whose gripper cannot move along one direction: σ_min(J_v) ≈ 0.
STRETCHED = np.array([-0.6808, 0.3715, 1.5708, 0.1294, 0.0, 0.0267, -0.0466])  # [rad]
STRAIGHT = np.zeros(7)  # every joint at 0: the arm held straight out [rad]
WRIST = np.array([0.3, -0.5, 0.2, 1.0, 0.4, 0.0, 0.3])  # w1 = 0: w0 and w2 axes aligned [rad]
SINGULAR = {"stretched": STRETCHED, "straight": STRAIGHT, "wrist": WRIST}
# ‖J⁺‖ of the damped inverse is at most 1/(2 λ √(1 - λ²/ε²)) (ccb.nullspace.damped_pinv).
PINV_BOUND = 1.0 / (2 * DEFAULT_DAMPING * math.sqrt(1 - (DEFAULT_DAMPING / DEFAULT_THRESHOLD) ** 2))


def _frame(q):
    return KIN.frame_state(np.asarray(q, float), RigidTransform())


def _goal_along_weakest(q, distance=0.3):
    """A goal pose `distance` [m] away along the direction the arm moves F worst, turned."""
    frame = _frame(q)
    U, _, _ = np.linalg.svd(frame.J_WF[3:])
    X = np.eye(4)
    X[:3, :3] = frame.R_WF @ np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    X[:3, 3] = frame.p_WF + distance * U[:, -1]
    return FrameGoal(X)


def _bounds(q):
    return step_bounds(q, KIN.q_lo, KIN.q_hi, KIN.v_max, SETTINGS.period, SETTINGS.margin)


def test_the_configurations_are_singular():
    assert np.linalg.svd(_frame(STRETCHED).J_WF[3:], compute_uv=False)[-1] < 1e-3
    assert np.linalg.svd(_frame(STRAIGHT).J_WF, compute_uv=False)[-1] < DEFAULT_THRESHOLD
    w0, w2 = _frame(WRIST).J_WF[:3, 4], _frame(WRIST).J_WF[:3, 6]
    assert np.linalg.norm(np.cross(w0, w2)) < 1e-9  # the two wrist roll axes coincide


@pytest.mark.parametrize("name", SINGULAR)
def test_damped_commands_are_bounded_at_singularities(name):
    J = _frame(SINGULAR[name]).J_WF
    for task in (J, J[3:], J[:3], np.vstack([J[3:], J[3:]])):  # last: exactly rank deficient
        P = damped_pinv(task)
        assert np.isfinite(P).all()
        assert np.linalg.norm(P, 2) <= PINV_BOUND * (1 + 1e-9)


@pytest.mark.parametrize("name", SINGULAR)
def test_projection_commands_are_bounded_by_the_damped_inverse(name):
    frame = _frame(SINGULAR[name])
    goal = _goal_along_weakest(SINGULAR[name])
    steps = [RotationController().step(frame, goal), PositionController().step(frame, goal)]
    dq = compose([(t.J, t.dx) for t in steps], formula="projection").dq
    assert np.isfinite(dq).all()
    assert np.linalg.norm(dq) <= PINV_BOUND * sum(np.linalg.norm(t.dx) for t in steps)


@pytest.mark.parametrize("formula", ["task_priority", "projection"])
@pytest.mark.parametrize("name", SINGULAR)
def test_composer_steps_stay_finite_and_inside_the_limits(name, formula):
    """Walk pos ◁ rot and pose from the singular configuration towards a goal along the
    direction it cannot move: every step is finite and inside the step bounds."""
    settings = ComposerSettings(formula=formula)
    composer = Composer(KIN.q_lo, KIN.q_hi, KIN.v_max, settings)
    goal = _goal_along_weakest(SINGULAR[name])
    for controllers in ([RotationController(), PositionController()], [PoseController()]):
        q, progress = SINGULAR[name].copy(), Progress()
        for _ in range(60):
            frame = KIN.frame_state(q, GRASP)
            dq = composer.step([c.step(frame, goal) for c in controllers], q, progress)
            lo, hi = _bounds(q)
            assert np.isfinite(dq).all()
            assert np.all(dq >= lo - 1e-12) and np.all(dq <= hi + 1e-12)
            q = q + dq
            assert np.all(q >= KIN.q_lo) and np.all(q <= KIN.q_hi)
            if progress.done:
                break
        assert progress.faults == 0 and progress.updates > 1


def _nan_goal():
    X = np.eye(4)
    X[0, 3] = math.nan
    return FrameGoal(X)


def _inf_rotation_goal():
    X = np.eye(4)
    X[:3, :3] = math.inf
    return FrameGoal(X, angles=(0.0, 90.0))


def _with_nan_jacobian(step: TaskStep) -> TaskStep:
    J = step.J.copy()
    J[1, 2] = math.nan
    return TaskStep(J, step.dx, step.phi, step.normalized, step.met)


@pytest.mark.filterwarnings("ignore:invalid value:RuntimeWarning")
@pytest.mark.parametrize(
    "fault", ["nan goal", "inf rotation goal", "nan screw goal", "nan jacobian", "nan q"]
)
def test_a_non_finite_input_gives_a_zero_step_and_bad_progress(fault):
    q = np.array([0.2, -0.4, 0.1, 1.2, 0.3, 0.8, -0.2])
    frame = KIN.frame_state(q, GRASP)
    goal = _goal_along_weakest(q, 0.1)
    pos, rot, screw = PositionController(), RotationController(), ScrewController()
    steps = [rot.step(frame, goal), pos.step(frame, goal), screw.step(frame, 0.5)]
    if fault == "nan goal":
        steps[1] = pos.step(frame, _nan_goal())
    elif fault == "inf rotation goal":
        steps[0] = rot.step(frame, _inf_rotation_goal())
    elif fault == "nan screw goal":
        steps[2] = screw.step(frame, math.nan)
    elif fault == "nan jacobian":
        steps[0] = _with_nan_jacobian(steps[0])
    else:
        q = q.copy()
        q[3] = math.nan
    composer = Composer(KIN.q_lo, KIN.q_hi, KIN.v_max, SETTINGS)
    progress = Progress()
    dq = composer.step(steps, q, progress)
    assert np.array_equal(dq, np.zeros(7))
    assert progress.faults == 1 and progress.bad_progress and not progress.met
    # The same update without the fault does move the arm.
    clean = [rot.step(frame, goal), pos.step(frame, goal), screw.step(frame, 0.5)]
    q_ok = np.nan_to_num(q, nan=1.2)
    assert np.linalg.norm(composer.step(clean, q_ok, Progress())) > 1e-3


def test_a_nan_screw_goal_is_not_turned_into_a_full_speed_command():
    step = ScrewController().step(_frame(WRIST), math.nan)
    assert not np.isfinite(step.dx).any() and not step.met


def _composition_diagram(q, goals: dict):
    """Controllers for `goals` and their NullspaceComposition, the arm state held at q."""
    builder = DiagramBuilder()
    composition = Composition(tuple(goals))
    composer = builder.AddSystem(NullspaceComposition(composition, KIN, SETTINGS))
    systems = {}
    makers = {"rot": RotationController, "pos": PositionController, "screw": ScrewController}
    for name in composition.priority:
        system = builder.AddSystem(ControllerSystem(name, makers[name](), KIN))
        builder.Connect(system.GetOutputPort("task"), composer.GetInputPort(f"task_{name}"))
        builder.ExportInput(system.GetInputPort("arm_state"), f"arm_state_{name}")
        builder.ExportInput(system.GetInputPort("goal"), f"goal_{name}")
        builder.ExportInput(system.GetInputPort("grasp"), f"grasp_{name}")
        systems[name] = system
    builder.ExportInput(composer.GetInputPort("arm_state"), "arm_state")
    builder.ExportInput(composer.GetInputPort("step"), "step")
    diagram = builder.Build()
    context = diagram.CreateDefaultContext()
    state = np.concatenate([q, np.zeros(7)])
    diagram.GetInputPort("arm_state").FixValue(context, state)
    diagram.GetInputPort("step").FixValue(context, [1.0])
    for name, goal in goals.items():
        diagram.GetInputPort(f"arm_state_{name}").FixValue(context, state)
        value = [goal] if name == "screw" else AbstractValue.Make(goal)
        diagram.GetInputPort(f"goal_{name}").FixValue(context, value)
        diagram.GetInputPort(f"grasp_{name}").FixValue(context, GRASP)
    return diagram, context, composer, systems


def test_the_composition_system_never_commands_nan():
    """A NaN goal through the LeafSystems: the desired state stays finite, faults counted."""
    q = np.array([0.2, -0.4, 0.1, 1.2, 0.3, 0.8, -0.2])
    goal = _goal_along_weakest(q, 0.1)
    diagram, context, composer, systems = _composition_diagram(
        q, {"rot": goal, "pos": _nan_goal(), "screw": 0.5}
    )
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.5)
    sub = composer.GetMyContextFromRoot(context)
    desired = composer.GetOutputPort("desired_state").Eval(sub)
    assert np.isfinite(desired).all() and np.allclose(desired[:7], q)
    status = composer.status(context)
    assert status["faults"] >= 1 and status["bad_progress"]
    pos = systems["pos"]
    command = pos.GetOutputPort("command").Eval(pos.GetMyContextFromRoot(context))
    assert np.array_equal(command, np.zeros(7))


def test_a_nan_measured_state_is_not_commanded():
    q = np.array([0.2, -0.4, 0.1, math.nan, 0.3, 0.8, -0.2])
    goal = _goal_along_weakest(np.nan_to_num(q, nan=1.2), 0.1)
    diagram, context, composer, _ = _composition_diagram(q, {"rot": goal, "pos": goal})
    simulator = Simulator(diagram, context)
    simulator.AdvanceTo(0.3)
    sub = composer.GetMyContextFromRoot(context)
    desired = composer.GetOutputPort("desired_state").Eval(sub)
    assert np.isfinite(desired).all()
    assert np.all(desired[:7] >= KIN.q_lo) and np.all(desired[:7] <= KIN.q_hi)
    assert composer.status(context)["faults"] >= 1


@pytest.mark.parametrize("formula", ["task_priority", "projection"])
def test_the_identity_task_shortcut_matches_the_general_solve(formula):
    """compose() solves a J = I task without an eigen-decomposition; a J a rounding away
    from I takes the general path, and both agree on Baxter tasks, with and without SNS."""
    rng = np.random.default_rng(3)
    near_eye = np.eye(7) * (1.0 + 2.0**-52)
    for _ in range(40):
        q = rng.uniform(KIN.q_lo, KIN.q_hi)
        frame = KIN.frame_state(q, GRASP)
        goal = _goal_along_weakest(rng.uniform(KIN.q_lo, KIN.q_hi), 0.05)
        steps = [RotationController().step(frame, goal), PositionController().step(frame, goal)]
        centring = 0.05 * rng.standard_normal(7)
        for bounds in (None, _bounds(q)):
            fast = compose(
                [(t.J, t.dx) for t in steps] + [(np.eye(7), centring)], bounds, formula=formula
            )
            slow = compose(
                [(t.J, t.dx) for t in steps] + [(near_eye, centring)], bounds, formula=formula
            )
            assert fast.saturated == slow.saturated
            assert np.allclose(fast.dq, slow.dq, rtol=0, atol=1e-8)
