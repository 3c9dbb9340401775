"""The compiled composition kernel: its small linear algebra against numpy, and properties of
compose() that hold whatever the implementation (feasible top task met, bounds, priority,
the identity shortcut, determinism, no NaN)."""

import math

import numpy as np
import pytest

from ccb import nullspace_kernel as kernel
from ccb.composer import Composer, Progress
from ccb.controllers import TaskStep
from ccb.nullspace import (
    FORMULAS,
    compose,
    damped_pinv,
    nullspace_projector,
    step_bounds,
)
from ccb.settings import ComposerSettings

N = 7


def _tasks(rng, sizes, n=N):
    return [(rng.standard_normal((m, n)), 0.05 * rng.standard_normal(m)) for m in sizes]


def _tight_bounds(rng, n=N):
    q = rng.uniform(-1.0, 1.0, n)
    q[: n // 2] = np.sign(q[: n // 2]) * 0.995  # some joints at their margin
    return step_bounds(q, -np.ones(n), np.ones(n), 0.05, 0.05, margin=0.01)


# --- small linear algebra ----------------------------------------------------------------


@pytest.mark.parametrize("m", [1, 2, 3, 6, 7])
def test_jacobi_eigenvalues_match_numpy(m):
    rng = np.random.default_rng(m)
    for _ in range(20):
        A = rng.standard_normal((m, N)) * rng.choice([1e-3, 1.0, 1e3])
        G = A @ A.T
        work, U = G.copy(), np.empty((m, m))
        kernel._eigh(work, U)
        w = np.diag(work)
        assert np.allclose(np.sort(w), np.linalg.eigvalsh(G), rtol=0, atol=1e-13 * np.abs(w).max())
        assert np.allclose(U @ np.diag(w) @ U.T, G, rtol=0, atol=1e-13 * np.abs(G).max())
        assert np.allclose(U.T @ U, np.eye(m), atol=1e-14)


@pytest.mark.parametrize("shape", [(1, 7), (3, 7), (6, 7), (7, 7), (9, 7), (4, 3)])
def test_exact_pseudo_inverse_and_projector_match_numpy(shape):
    rng = np.random.default_rng(sum(shape))
    m, n = shape
    for rank in range(0, min(shape) + 1):
        J = rng.standard_normal((m, rank)) @ rng.standard_normal((rank, n))
        assert np.allclose(damped_pinv(J, damping=0.0), np.linalg.pinv(J, rcond=1e-6), atol=1e-9)
        _, s, Vt = np.linalg.svd(J)
        basis = Vt[: int(np.sum(s > 1e-10 * np.linalg.norm(J)))]
        assert np.allclose(nullspace_projector(J), np.eye(n) - basis.T @ basis, atol=1e-12)
        X, tau = np.ascontiguousarray(J.T), np.empty(min(shape))
        assert kernel._pivoted_qr(X, 1e-10 * np.linalg.norm(J), tau) == rank


def test_the_cholesky_command_matches_the_eigen_command():
    """A well-conditioned task (every σ > ε) takes the Cholesky shortcut; it must give what
    the eigen-decomposition gives."""
    rng = np.random.default_rng(0)
    for m in (1, 2, 3, 6):
        A = rng.standard_normal((m, N)) + 3.0 * np.eye(m, N)
        x = rng.standard_normal(m)
        step, b = np.empty(N), np.empty(N)
        G, U, d, Y = np.empty((m, m)), np.empty((m, m)), np.empty(m), np.empty((4, m))
        kernel._command(A, 1e-12, 0.0025, 0.01, x, x, step, b, G, U, d, Y)
        assert np.allclose(step, np.linalg.pinv(A) @ x, rtol=0, atol=1e-13)
        assert np.array_equal(step, b)
        assert np.allclose(damped_pinv(A) @ x, step, rtol=0, atol=1e-13)


# --- properties of compose ---------------------------------------------------------------


@pytest.mark.parametrize("formula", FORMULAS)
def test_a_feasible_top_task_is_met_exactly(formula):
    rng = np.random.default_rng(1)
    for sizes in ([3], [3, 3], [1, 6], [2, 3, 1]):
        tasks = _tasks(rng, sizes)
        J, dx = tasks[0][0] + 3.0 * np.eye(sizes[0], N), tasks[0][1]  # σ > ε: not damped
        tasks[0] = (J, dx)
        step = compose(tasks + [(np.eye(N), 0.01 * rng.standard_normal(N))], formula=formula)
        assert np.allclose(J @ step.dq, dx, rtol=0, atol=1e-12)
        loose = (-np.ones(N), np.ones(N))
        bounded = compose(tasks, loose, formula=formula)
        assert bounded.saturated == () and np.allclose(J @ bounded.dq, dx, atol=1e-12)


@pytest.mark.parametrize("formula", FORMULAS)
def test_lower_tasks_never_move_the_top_one(formula):
    """J_1 N_1 = 0: adding tasks below the first changes the step only in J_1's nullspace."""
    rng = np.random.default_rng(2)
    for sizes in ([3, 3], [2, 1, 6], [6, 1], [1, 1, 1]):
        tasks = _tasks(rng, sizes)
        top = compose(tasks[:1], formula=formula).dq
        full = compose(tasks + [(np.eye(N), 0.01 * rng.standard_normal(N))], formula=formula)
        assert np.allclose(tasks[0][0] @ (full.dq - top), 0.0, atol=1e-12)


@pytest.mark.parametrize("formula", FORMULAS)
def test_steps_stay_within_bounds_and_finite(formula):
    rng = np.random.default_rng(3)
    saturated = 0
    for _ in range(300):
        sizes = list(rng.choice([1, 2, 3, 6], size=rng.integers(1, 4)))
        tasks = _tasks(rng, sizes)
        if rng.random() < 0.3:  # rank deficient: a duplicated row and a zeroed column
            J = tasks[-1][0]
            J[-1], J[:, rng.integers(N)] = J[0], 0.0
        tasks.append((np.eye(N), 0.05 * rng.standard_normal(N)))
        lo, hi = _tight_bounds(rng)
        step = compose(tasks, (lo, hi), formula=formula)
        assert np.isfinite(step.dq).all()
        assert np.all(step.dq >= lo) and np.all(step.dq <= hi)
        assert all(0.0 <= s <= 1.0 for s in step.task_scales) and len(step.task_scales) == len(
            tasks
        )
        assert len(set(step.saturated)) == len(step.saturated)
        saturated += bool(step.saturated)
    assert saturated > 100  # the bounds are tight enough to exercise SNS


@pytest.mark.parametrize("formula", FORMULAS)
def test_the_identity_shortcut_equals_a_general_solve(formula):
    """J = I skips the decomposition; I scaled by (1 + 2⁻⁵²) is not recognised and takes the
    general path, which must agree."""
    rng = np.random.default_rng(4)
    near = np.eye(N) * (1.0 + 2.0**-52)
    for _ in range(50):
        tasks = _tasks(rng, [3, 2])
        centring = 0.05 * rng.standard_normal(N)
        for bounds in (None, _tight_bounds(rng)):
            fast = compose(tasks + [(np.eye(N), centring)], bounds, formula=formula)
            slow = compose(tasks + [(near, centring)], bounds, formula=formula)
            assert fast.saturated == slow.saturated
            assert np.allclose(fast.dq, slow.dq, rtol=0, atol=1e-12)


def test_compose_is_deterministic():
    rng = np.random.default_rng(5)
    for _ in range(50):
        tasks = _tasks(rng, [3, 3]) + [(np.eye(N), 0.05 * rng.standard_normal(N))]
        bounds = _tight_bounds(rng)
        a, b = compose(tasks, bounds), compose(tasks, bounds)
        assert np.array_equal(a.dq, b.dq) and a.saturated == b.saturated
        assert a.task_scales == b.task_scales


def test_degenerate_finite_input_never_gives_nan():
    zero = np.zeros((3, N))
    pinned = (np.zeros(N), np.zeros(N))  # every joint at a bound
    for tasks in ([(zero, np.ones(3))], [(zero, np.zeros(3)), (np.eye(N), np.zeros(N))]):
        for bounds in (None, pinned):
            for formula in FORMULAS:
                step = compose(tasks, bounds, formula=formula)
                assert np.isfinite(step.dq).all()
    assert np.array_equal(compose([(np.eye(N), np.ones(N))], pinned).dq, np.zeros(N))


# --- the Composer ------------------------------------------------------------------------


def _composer():
    q_lo, q_hi = -np.ones(N), np.ones(N)
    return Composer(q_lo, q_hi, np.full(N, 0.5), ComposerSettings())


def test_the_composer_step_is_compose_with_step_bounds_and_centring():
    rng = np.random.default_rng(6)
    composer, s = _composer(), ComposerSettings()
    for _ in range(50):
        q = rng.uniform(-0.995, 0.995, N)
        tasks = _tasks(rng, [3, 3])
        steps = [TaskStep(J, dx, 1.0, 2.0, False) for J, dx in tasks]
        u = (q - composer._mid) / composer._half
        centring = (np.eye(N), -s.centering * composer._half * u**3)
        bounds = step_bounds(q, composer.q_lo, composer.q_hi, composer.v_max, s.period, s.margin)
        expected = compose(tasks + [centring], bounds, formula=s.formula).dq
        assert np.allclose(composer.step(steps, q, Progress()), expected, rtol=0, atol=1e-15)


@pytest.mark.parametrize("where", ["J", "dx", "q"])
def test_a_nan_gives_the_composer_a_zero_step(where):
    composer = _composer()
    J, dx, q = np.ones((3, N)), np.full(3, 0.01), np.zeros(N)
    {"J": J, "dx": dx, "q": q}[where][0] = math.nan
    progress = Progress()
    dq = composer.step([TaskStep(J, dx, 1.0, 2.0, False)], q, progress)
    assert np.array_equal(dq, np.zeros(N)) and progress.faults == 1
