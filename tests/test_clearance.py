"""The `clearance` controller (signed distances): its maths, and the composer's take on it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform

from ccb.clearance import ClearanceController
from ccb.composer import Composer, Progress
from ccb.controllers import (
    CONTROLLER_KINDS,
    FrameGoal,
    FrameState,
    GoalRequest,
    PositionController,
    Witnesses,
    make_controller,
)
from ccb.errors import ControllerError
from ccb.settings import ComposerSettings

H = 1e-6  # [rad] the finite-difference step on each arm joint
N = 7


def _frame(d, rows, n=N) -> FrameState:
    q = np.zeros(n)
    return FrameState(np.eye(3), np.zeros(3), np.zeros((6, n)), q, Witnesses(d, rows))


# --- the maths, no Drake -----------------------------------------------------------------


def test_registered_and_not_compiled():
    c = make_controller("clearance", tolerance=0.03, influence=0.05)
    assert CONTROLLER_KINDS["clearance"] is ClearanceController
    assert c.safe == pytest.approx(0.02) and c.tolerance == 0.05 - c.safe
    assert c.kernel is None and not c.compiled
    site = FrameGoal(np.eye(4))
    request = GoalRequest(site, np.zeros(N), -np.ones(N), np.ones(N))
    assert c.goal(request) is site  # carried, unused


@pytest.mark.parametrize("safe", [0.01, 0.015, 0.0])  # [m]
def test_normalized_is_at_most_one_exactly_when_every_distance_is_safe(safe):
    rng = np.random.default_rng(0)
    c = ClearanceController(influence=0.05, safe=safe)
    below = np.nextafter(c.safe, -1.0)  # one float under d_safe
    if safe == 0.015:  # where d₀ − d rounds onto the tolerance: φ̃ is nudged above 1
        assert c.influence - below == c.tolerance
    for _ in range(300):
        k = int(rng.integers(0, 6))
        d = rng.uniform(-0.02, 0.08, k)
        if k and rng.random() < 0.3:  # on the boundary, or one float below it
            d[0] = (c.safe, below)[int(rng.integers(2))]
        t = c.step(_frame(d, rng.normal(size=(k, N))))
        safe = bool(np.all(d >= c.safe))
        assert (t.normalized <= 1.0) == safe == t.met
        e = np.maximum(c.influence - d, 0.0)  # [m] the shortfalls
        assert t.phi == pytest.approx(0.5 * float(e @ e), rel=1e-12, abs=1e-18)
        expected = float(e.max(initial=0.0) / c.tolerance) ** 2
        if safe or expected > 1.0:  # else rounded onto 1, and nudged above it
            assert t.normalized == pytest.approx(expected, rel=1e-12, abs=1e-18)


def test_rows_are_the_active_pairs_with_capped_steps():
    c = ClearanceController(influence=0.05, safe=0.01, gain=0.5, max_step=0.01)
    rng = np.random.default_rng(1)
    d = np.array([0.045, 0.2, -0.01, 0.05, 0.03])  # active: 0, 2, 4 (0.05 is not inside)
    rows = rng.normal(size=(5, N))
    t = c.step(_frame(d, rows), None)
    np.testing.assert_array_equal(t.J, rows[[0, 2, 4]])
    np.testing.assert_allclose(t.dx, [0.5 * 0.005, 0.01, 0.5 * 0.02], rtol=1e-12)
    assert not t.met  # -0.01 < safe
    far = c.step(_frame([0.2, 0.06], rows[:2]))
    np.testing.assert_array_equal(far.J, np.zeros((1, N)))
    np.testing.assert_array_equal(far.dx, np.zeros(1))
    assert far.met and far.phi == 0.0 and far.normalized == 0.0
    none = c.step(_frame(np.empty(0), np.empty((0, N))))
    assert none.J.shape == (1, N) and none.met
    nan = c.step(_frame([math.nan, 0.02], rows[:2]))
    assert not nan.met and np.isnan(nan.J).all() and math.isnan(nan.normalized)


@pytest.mark.parametrize(
    "params",
    [
        dict(safe=0.05),
        dict(safe=0.08),
        dict(safe=-0.01),
        dict(safe=math.nan),
        dict(influence=-0.05),
        dict(influence=math.nan),
        dict(influence=0.0),
        dict(tolerance=0.06),
        dict(tolerance=-0.01),
        dict(tolerance=0.03, safe=0.01),
        dict(gain=0.0),
        dict(gain=1.5),
        dict(max_step=-0.01),
        dict(max_step=math.inf),
    ],
)
def test_bad_parameters_are_one_sentence_errors(params):
    with pytest.raises(ControllerError) as e:
        make_controller("clearance", **params)
    message = str(e.value)
    assert "\n" not in message and message.count(". ") == 0 and "clearance" in message


def test_bad_inputs_are_one_sentence_errors():
    c = ClearanceController()
    plain = FrameState(np.eye(3), np.zeros(3), np.zeros((6, N)), np.zeros(N))
    for frame in (plain, "frame", _frame([0.01], np.zeros((1, 5)))):
        with pytest.raises(ControllerError):
            c.step(frame)
    for d, rows in (([0.01, 0.02], np.zeros((1, N))), ([0.01], np.zeros(N)), ("x", [[1.0]])):
        with pytest.raises(ControllerError):
            Witnesses(d, rows)


def test_the_composer_takes_several_rows_and_the_zero_row():
    """Both orders compose: the higher task gets what it asks (exact projectors), and the
    zero row of a clearance with no active pair leaves the other task's step as if alone."""
    rng = np.random.default_rng(2)
    composer = Composer(-np.full(N, 3.0), np.full(N, 3.0), 2.0, ComposerSettings(centering=0.0))
    pos = PositionController()
    other = pos.step(
        FrameState(np.eye(3), np.zeros(3), rng.normal(size=(6, N)), np.zeros(N)),
        FrameGoal(RigidTransform([0.01, -0.005, 0.004]).GetAsMatrix4()),
    )
    c = ClearanceController()
    clearance = c.step(_frame([0.02, 0.03, 0.3], rng.normal(size=(3, N))))
    assert clearance.J.shape == (2, N)
    for high, low in ((clearance, other), (other, clearance)):
        dq = composer.step([high, low], np.zeros(N), Progress())
        np.testing.assert_allclose(high.J @ dq, high.dx, atol=1e-12)
    zero = c.step(_frame([0.3], rng.normal(size=(1, N))))
    alone = composer.step([other], np.zeros(N), Progress())
    for steps in ([zero, other], [other, zero]):
        np.testing.assert_allclose(composer.step(steps, np.zeros(N), Progress()), alone, atol=1e-15)
