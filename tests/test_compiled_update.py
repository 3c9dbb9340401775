"""The compiled update (`CompiledUpdate`, `CompiledComposition`) is the Python path's arithmetic:
the controllers' own steps composed by the Composer, and ControllerSystems feeding a
NullspaceComposition, to the last bit."""

import dataclasses
import math
from typing import ClassVar

import numpy as np
import pytest
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform, RollPitchYaw

from ccb.composer import CompiledUpdate, Composer, Progress
from ccb.composition import Composition
from ccb.controllers import (
    Controller,
    FrameGoal,
    FrameState,
    PositionController,
    make_controller,
)
from ccb.diagrams.walkout import WalkoutConfig, WalkoutWorker
from ccb.errors import ControllerError
from ccb.systems.composition import CompiledComposition
from ccb.systems.kinematics import ArmKinematics

KIN = ArmKinematics("baxter", "right")
X_GF = RigidTransform(RollPitchYaw(0.3, -0.2, 0.5), [0.02, -0.01, 0.12])


@dataclasses.dataclass(frozen=True)
class PythonController(Controller):
    """A user's controller: its step in Python (here, another controller's)."""

    inner: Controller | None = None
    kind: ClassVar[str] = "python"

    def step(self, frame, goal):
        return self.inner.step(frame, goal)

    def goal(self, request):
        return self.inner.goal(request)

    def start_for(self, goal, q_lo, q_hi):
        return self.inner.start_for(goal, q_lo, q_hi)

    def __getattr__(self, name):  # joint, theta: the inner controller's
        return getattr(self.inner, name)


@dataclasses.dataclass(frozen=True)
class PythonJointController(PythonController):
    goal_type: ClassVar[str] = "joint"


def _python(controller: Controller) -> PythonController:
    cls = PythonJointController if controller.goal_type == "joint" else PythonController
    return cls(tolerance=controller.tolerance, inner=controller)


def _goal(kind, rng, angles):
    if kind == "screw":
        return float(rng.uniform(-2, 2))
    if kind == "joint":
        return rng.uniform(KIN.q_lo, KIN.q_hi)
    frame = KIN.frame_state(rng.uniform(KIN.q_lo, KIN.q_hi), X_GF)
    X = np.eye(4)
    X[:3, :3], X[:3, 3] = frame.R_WF, frame.p_WF
    return FrameGoal(X, angles)


@pytest.mark.parametrize("angles", [None, (), (0.0, 90.0, 180.0, 270.0)])
@pytest.mark.parametrize(
    "kinds", [("rot", "pos"), ("pos", "rot"), ("pose",), ("screw", "pos", "rot"), ("joint",)]
)
def test_one_compiled_call_is_the_controllers_steps_composed(kinds, angles):
    rng = np.random.default_rng(len(kinds))
    controllers = [make_controller(k, gain=rng.uniform(0.2, 1.0)) for k in kinds]
    composer = Composer(KIN.q_lo, KIN.q_hi, KIN.v_max)
    compiled = CompiledUpdate(composer, controllers, KIN.chain)
    for _ in range(40):
        goals = [_goal(k, rng, angles) for k in kinds]
        tasks = compiled.pack(goals)
        q = rng.uniform(KIN.q_lo, KIN.q_hi)
        q_cmd = np.clip(q + rng.normal(0, 0.02, 7), KIN.q_lo, KIN.q_hi)
        python, fast = Progress(), Progress()
        frame = KIN.frame_state(q, X_GF)
        steps = [c.step(frame, g) for c, g in zip(controllers, goals, strict=True)]
        expected = composer.step(steps, q_cmd, python)
        dq, normalized = compiled.update(q, q_cmd, X_GF.GetAsMatrix4(), tasks, fast)
        assert np.array_equal(dq, expected)
        assert normalized.tolist() == [t.normalized for t in steps]
        assert fast == python


def test_a_non_finite_measurement_is_a_fault_and_no_step_as_in_python():
    controllers = [make_controller("rot"), make_controller("pos")]
    composer = Composer(KIN.q_lo, KIN.q_hi, KIN.v_max)
    compiled = CompiledUpdate(composer, controllers, KIN.chain)
    goal = _goal("pos", np.random.default_rng(0), None)
    q = np.array([0.1, math.nan, 0.0, 0.5, 0.0, 0.3, 0.0])
    progress = Progress()
    dq, normalized = compiled.update(
        q, np.zeros(7), X_GF.GetAsMatrix4(), compiled.pack([goal, goal]), progress
    )
    assert np.array_equal(dq, np.zeros(7)) and progress.faults == 1
    assert np.isnan(normalized).all() and not progress.met


def test_a_controller_without_a_compiled_task_is_refused():
    controllers = {"rot": make_controller("rot"), "pos": _python(make_controller("pos"))}
    assert not CompiledUpdate.supports(controllers.values())
    with pytest.raises(ControllerError, match="compiled task"):
        CompiledComposition(Composition.parse("rot ◁ pos"), KIN, controllers)


def test_the_compiled_composition_follows_a_new_goal():
    """Its packed goals are a cache entry of the goal inputs: a new goal is used at once."""
    controllers = {"rot": make_controller("rot"), "pos": make_controller("pos")}
    system = CompiledComposition(Composition.parse("rot ◁ pos"), KIN, controllers)
    rng = np.random.default_rng(3)
    q = rng.uniform(KIN.q_lo, KIN.q_hi)
    goals = [_goal("pos", rng, None) for _ in range(2)]

    def desired(context, goal):
        for name in ("rot", "pos"):
            system.GetInputPort(f"goal_{name}").FixValue(context, AbstractValue.Make(goal))
        return system.GetOutputPort("desired_state").Eval(context).copy()

    context = system.CreateDefaultContext()
    system.GetInputPort("arm_state").FixValue(context, np.concatenate([q, np.zeros(7)]))
    system.GetInputPort("grasp").FixValue(context, AbstractValue.Make(X_GF))
    first, second = desired(context, goals[0]), desired(context, goals[1])
    fresh = system.CreateDefaultContext()
    fresh.SetTimeStateAndParametersFrom(context)
    system.GetInputPort("arm_state").FixValue(fresh, np.concatenate([q, np.zeros(7)]))
    system.GetInputPort("grasp").FixValue(fresh, AbstractValue.Make(X_GF))
    assert not np.array_equal(first, second)
    assert np.array_equal(second, desired(fresh, goals[1]))


@pytest.mark.parametrize("fidelity", ["kinematic", "dynamic"])
@pytest.mark.parametrize("action", ["insert", "screw"])
def test_walkouts_compiled_and_in_python_are_identical(action, fidelity):
    """The same walkouts through the compiled composition and through ControllerSystems (the
    controllers wrapped as a user's Python ones): same outcome, updates and final φ_a."""
    config = WalkoutConfig(
        furniture={"insert": "swivel_chair", "screw": "table"}[action],
        action=action,
        fidelity=fidelity,
        starts="ready",
        steps=60,
    )
    compiled = WalkoutWorker(config)
    python = WalkoutWorker(
        config, controllers={n: _python(c) for n, c in compiled.controllers.items()}
    )
    label = compiled.basis.action_space(action)[0].label
    assert CompiledUpdate.supports(compiled.controllers.values())
    assert not CompiledUpdate.supports(python.controllers.values())
    if fidelity == "dynamic":
        composer = compiled._simulation(Composition.parse(label)).diagram.composer
        assert isinstance(composer, CompiledComposition)
    for index in range(2):
        a, b = compiled.run(label, index), python.run(label, index)
        assert a.error is None and b.error is None
        assert (a.outcome, a.updates, a.phi_end) == (b.outcome, b.updates, b.phi_end)


def test_a_subclass_that_overrides_step_runs_in_python():
    @dataclasses.dataclass(frozen=True)
    class Nudged(PositionController):  # a user's variant of a built-in kind
        def step(self, frame, goal):
            step = super().step(frame, goal)
            return dataclasses.replace(step, dx=0.5 * step.dx)

    assert PositionController().compiled and not Nudged().compiled
    assert not CompiledUpdate.supports([make_controller("rot"), Nudged()])


def test_a_malformed_frame_state_or_goal_is_a_clear_error():
    frame = KIN.frame_state(np.zeros(7), X_GF)
    short = FrameState(frame.R_WF, frame.p_WF, frame.J_WF[:, :5], frame.q)
    with pytest.raises(ControllerError, match="frame state needs"):
        PositionController().step(short, FrameGoal(np.eye(4)))
    with pytest.raises(ControllerError, match="7 joint angle"):
        make_controller("joint").step(frame, np.zeros(6))
    with pytest.raises(ControllerError, match="4x4"):
        PositionController().step(frame, FrameGoal(np.eye(3)))
