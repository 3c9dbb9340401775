"""Nullspace composition: projectors, both formulas, damping, SNS joint limits, point-wise."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccb.errors import ControllerError
from ccb.nullspace import (
    DEFAULT_DAMPING,
    DEFAULT_THRESHOLD,
    FORMULAS,
    ComposedStep,
    compose,
    damped_pinv,
    nullspace_projector,
    pointwise_prediction,
    project_onto_nullspace_of,
    step_bounds,
)

PROPERTY = settings(deadline=None, derandomize=True, max_examples=150)
seeds = st.integers(0, 2**32 - 1)


def random_jacobian(rng, m, n, rank=None, scale=1.0):
    """An m x n matrix of the given rank, singular values in [0.2, 3] * scale."""
    rank = min(m, n) if rank is None else rank
    U = np.linalg.qr(rng.standard_normal((m, m)))[0][:, :rank]
    V = np.linalg.qr(rng.standard_normal((n, n)))[0][:, :rank]
    return scale * (U * rng.uniform(0.2, 3.0, rank)) @ V.T


def random_tasks(rng, n, sizes):
    return [(rng.standard_normal((m, n)), rng.standard_normal(m)) for m in sizes]


# --- projectors ------------------------------------------------------------------------


@PROPERTY
@given(seeds, st.integers(1, 6), st.integers(1, 8), st.data())
def test_projector_annihilates_its_jacobian(seed, m, n, data):
    rng = np.random.default_rng(seed)
    rank = data.draw(st.integers(0, min(m, n)), label="rank")
    scale = data.draw(st.sampled_from([1e-3, 1.0, 1e3]), label="scale")
    J = random_jacobian(rng, m, n, rank, scale)
    N = nullspace_projector(J)
    assert np.linalg.norm(J @ N) <= 1e-9 * max(1.0, np.linalg.norm(J))
    assert np.allclose(N, N.T, atol=1e-12) and np.allclose(N @ N, N, atol=1e-12)
    assert round(np.trace(N)) == n - rank


def test_projector_of_a_zero_jacobian_is_identity():
    assert np.array_equal(nullspace_projector(np.zeros((3, 5))), np.eye(5))


@PROPERTY
@given(seeds, st.lists(st.integers(1, 3), min_size=1, max_size=3))
def test_project_onto_nullspace_of_all_higher_tasks(seed, sizes):
    rng = np.random.default_rng(seed)
    jacobians = [rng.standard_normal((m, 7)) for m in sizes]
    dq = rng.standard_normal(7)
    out = project_onto_nullspace_of(jacobians, dq)
    for J in jacobians:
        assert np.linalg.norm(J @ out) <= 1e-9 * np.linalg.norm(J)
    assert np.allclose(out, nullspace_projector(np.vstack(jacobians)) @ dq)
    assert np.array_equal(project_onto_nullspace_of([], dq), dq)


# --- the two formulas ------------------------------------------------------------------


@PROPERTY
@given(seeds, st.sampled_from(FORMULAS), st.lists(st.integers(1, 3), min_size=2, max_size=3))
def test_lower_tasks_never_move_higher_ones(seed, formula, sizes):
    """J_1..k (Δq - Δq_1..k) = 0: what tasks below k add moves none of tasks 1..k."""
    rng = np.random.default_rng(seed)
    tasks = random_tasks(rng, 7, sizes)
    full = compose(tasks, formula=formula).dq
    for k in range(1, len(tasks)):
        head = compose(tasks[:k], formula=formula).dq
        for J, _ in tasks[:k]:
            assert np.linalg.norm(J @ (full - head)) <= 1e-9 * (1 + np.linalg.norm(full))


def test_single_task_is_its_damped_pseudo_inverse():
    rng = np.random.default_rng(1)
    J, dx = rng.standard_normal((3, 7)), rng.standard_normal(3)
    for formula in FORMULAS:
        assert np.allclose(compose([(J, dx)], formula=formula).dq, damped_pinv(J) @ dx)


@PROPERTY
@given(seeds, st.sampled_from([(3, 3), (3, 3, 1), (2, 1, 1), (6, 1)]))
def test_task_priority_tracks_compatible_tasks_exactly(seed, sizes):
    rng = np.random.default_rng(seed)
    J = random_jacobian(rng, sum(sizes), 7)  # augmented Jacobian of full row rank
    rows = np.cumsum((0, *sizes))
    tasks = [(J[a:b], rng.standard_normal(b - a)) for a, b in zip(rows, rows[1:], strict=False)]
    dq = compose(tasks, formula="task_priority", damping=0.0).dq
    for Jk, dxk in tasks:
        assert np.allclose(Jk @ dq, dxk, atol=1e-9)


def test_projection_does_not_compensate_but_task_priority_does():
    """The paper's form projects each controller's own command; it does not correct it."""
    J1, J2 = np.array([[1.0, 1.0, 0.0]]), np.array([[1.0, 0.0, 1.0]])
    tasks = [(J1, np.array([1.0])), (J2, np.array([0.0]))]
    paper = compose(tasks, formula="projection").dq
    assert np.allclose(J1 @ paper, 1.0)
    assert not np.allclose(J2 @ paper, 0.0)  # J2 is moved by task 1 and not corrected
    exact = compose(tasks).dq  # the default, as every composition in ccb runs
    assert np.allclose([J1 @ exact, J2 @ exact], [[1.0], [0.0]])


def test_disjoint_tasks_compose_independently():
    J1, J2 = np.eye(4)[:2], np.eye(4)[2:]
    tasks = [(J1, np.array([0.1, 0.2])), (J2, np.array([0.3, -0.4]))]
    for formula in FORMULAS:
        assert np.allclose(compose(tasks, formula=formula).dq, [0.1, 0.2, 0.3, -0.4])


# --- damping ---------------------------------------------------------------------------


def dls_bound(lam=DEFAULT_DAMPING, eps=DEFAULT_THRESHOLD):
    return 1 / (2 * lam * np.sqrt(1 - lam**2 / eps**2)) if eps >= np.sqrt(2) * lam else 1 / eps


def test_damped_pinv_is_bounded_at_an_exact_singularity():
    rng = np.random.default_rng(0)
    J = random_jacobian(rng, 3, 7, rank=2)  # exactly singular
    Jp = damped_pinv(J)
    assert np.isfinite(Jp).all()
    assert np.linalg.norm(Jp, 2) <= dls_bound() + 1e-9
    assert dls_bound() <= 1.16 / (2 * DEFAULT_DAMPING)  # "1/(2 λ_max)-ish"
    u_singular = np.linalg.svd(J)[0][:, -1]
    assert np.linalg.norm(Jp @ u_singular) < 1e-6  # nothing commanded along it


@PROPERTY
@given(seeds, st.floats(0.0, 0.3))
def test_damped_pinv_is_bounded_near_singularities(seed, sigma_min):
    rng = np.random.default_rng(seed)
    U = np.linalg.qr(rng.standard_normal((3, 3)))[0]
    V = np.linalg.qr(rng.standard_normal((7, 7)))[0][:, :3]
    J = (U * [2.0, 0.7, sigma_min]) @ V.T
    assert np.linalg.norm(damped_pinv(J), 2) <= dls_bound() + 1e-9


def test_damped_pinv_is_exact_away_from_singularities():
    rng = np.random.default_rng(2)
    J = random_jacobian(rng, 3, 7)  # σ >= 0.2 > ε
    assert np.allclose(damped_pinv(J), np.linalg.pinv(J))
    J[:, :] *= 1e-3  # now every σ < ε: damped
    assert not np.allclose(damped_pinv(J), np.linalg.pinv(J))
    assert np.allclose(damped_pinv(J, damping=0.0), np.linalg.pinv(J))


@pytest.mark.parametrize("size", [0.05, 0.5])
def test_a_single_row_is_damped_like_any_matrix(size):
    row = np.array([[size, 0.0, 0.0]])
    padded = np.vstack([row, np.zeros((1, 3))])  # takes the general (eigen) path
    assert np.allclose(damped_pinv(row)[:, 0], damped_pinv(padded)[:, 0])
    lam2 = DEFAULT_DAMPING**2 * max(0.0, 1 - size**2 / DEFAULT_THRESHOLD**2)
    assert damped_pinv(row)[0, 0] == pytest.approx(size / (size**2 + lam2))


def test_commands_near_a_singularity_stay_bounded():
    J = np.array([[1.0, 0.0, 0.0], [0.0, 1e-9, 0.0]])
    dq = compose([(J, np.array([0.1, 0.1]))]).dq
    assert np.abs(dq).max() < 1.0


# --- joint limits (SNS) ----------------------------------------------------------------


@PROPERTY
@given(seeds, st.sampled_from(FORMULAS), st.lists(st.integers(1, 3), min_size=1, max_size=4))
def test_steps_never_leave_the_limits(seed, formula, sizes):
    rng = np.random.default_rng(seed)
    n = 7
    q_lo = -rng.uniform(0.05, 2.0, n)
    q_hi = rng.uniform(0.05, 2.0, n)
    q = rng.uniform(q_lo, q_hi)
    j = rng.integers(n)
    q[j] = q_hi[j] if rng.random() < 0.5 else q_lo[j]  # one joint at a limit
    v_max, dt = rng.uniform(0.1, 2.0, n), 0.02
    tasks = [(J, dx * rng.uniform(0.01, 10.0)) for J, dx in random_tasks(rng, n, sizes)]
    lo, hi = step_bounds(q, q_lo, q_hi, v_max, dt)
    step = compose(tasks, (lo, hi), formula=formula)
    assert isinstance(step, ComposedStep) and np.isfinite(step.dq).all()
    assert np.all(step.dq >= lo) and np.all(step.dq <= hi)
    assert np.all(np.abs(step.dq) <= v_max * dt + 1e-15)
    assert np.all(q + step.dq >= q_lo) and np.all(q + step.dq <= q_hi)
    assert len(step.task_scales) == len(tasks)
    assert all(0.0 <= s <= 1.0 for s in step.task_scales)
    assert len(set(step.saturated)) == len(step.saturated)


def test_loose_bounds_change_nothing():
    rng = np.random.default_rng(3)
    tasks = random_tasks(rng, 7, (3, 3, 1))
    free = compose(tasks)
    bounded = compose(tasks, (np.full(7, -100.0), np.full(7, 100.0)))
    assert np.array_equal(free.dq, bounded.dq)
    assert bounded.saturated == () and bounded.task_scales == (1.0, 1.0, 1.0)


@pytest.mark.parametrize("formula", FORMULAS)
def test_a_locked_joint_is_handed_to_the_others(formula):
    """SNS pins the joint and the free joints still meet the task exactly (6 free > 3 rows)."""
    rng = np.random.default_rng(4)
    J, dx = rng.standard_normal((3, 7)), rng.standard_normal(3) * 0.1
    j = int(np.argmax(np.abs(damped_pinv(J) @ dx)))
    lo, hi = np.full(7, -1.0), np.full(7, 1.0)
    lo[j] = hi[j] = 0.0
    step = compose([(J, dx)], (lo, hi), formula=formula)
    assert step.saturated == (j,) and step.dq[j] == 0.0
    assert np.allclose(J @ step.dq, dx) and step.task_scales == (1.0,)
    clipped = np.clip(compose([(J, dx)]).dq, lo, hi)
    assert not np.allclose(J @ clipped, dx)  # what a naive clip loses


def test_an_infeasible_task_is_scaled_along_its_direction():
    J, dx = np.eye(2), np.array([0.4, 0.1])
    step = compose([(J, dx)], (np.full(2, -0.1), np.full(2, 0.1)), formula="task_priority")
    assert step.task_scales == (pytest.approx(0.25),)
    assert np.allclose(step.dq, 0.25 * dx)  # direction kept, unlike a clip's (0.1, 0.1)


def test_a_direction_no_free_joint_can_make_is_met_in_least_squares():
    """Scaling alone would stall (s = 0); the free joint still does its part."""
    lo, hi = np.array([0.0, -0.1]), np.array([0.0, 0.1])
    step = compose([(np.eye(2), np.array([1.0, 1.0]))], (lo, hi), formula="task_priority")
    assert np.allclose(step.dq, [0.0, 0.1])
    assert step.task_scales == (pytest.approx(0.05),)


def test_the_lowest_task_is_scaled_before_a_higher_one():
    J1, J2 = np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 1.0, 1.0]])
    tasks = [(J1, np.array([0.05])), (J2, np.array([1.0]))]
    step = compose(tasks, (np.full(3, -0.1), np.full(3, 0.1)), formula="task_priority")
    assert step.task_scales[0] == 1.0 and 0.0 < step.task_scales[1] < 1.0
    assert np.allclose(J1 @ step.dq, 0.05)
    assert np.allclose(J2 @ step.dq, 0.2)  # both free joints at their bound


# --- convergence on a planar arm -------------------------------------------------------

LINKS = np.array([0.4, 0.35, 0.3, 0.2])  # [m]


def planar_pose(q):
    """End-effector position [m] and orientation [rad] of a planar 4-link arm, with Jacobians."""
    angles = np.cumsum(q)
    x, y = LINKS * np.cos(angles), LINKS * np.sin(angles)
    J_pos = np.vstack([-np.cumsum(y[::-1])[::-1], np.cumsum(x[::-1])[::-1]])
    return np.array([x.sum(), y.sum()]), angles[-1], J_pos, np.ones((1, q.size))


def walkout(q, goal, q_lo, q_hi, sns, formula, gain=0.1, reach=0.05, updates=300):
    """Gradient steps of pos + rot (pos highest); True if both converge within ``updates``."""
    p_goal, theta_goal = goal
    for _ in range(updates):
        p, theta, J_pos, J_rot = planar_pose(q)
        e_p, e_r = p_goal - p, (theta_goal - theta + np.pi) % (2 * np.pi) - np.pi
        if np.linalg.norm(e_p) < 1e-3 and abs(e_r) < 1e-3:
            return True
        tasks = [(J_pos, gain * e_p), (J_rot, np.array([gain * e_r]))]
        bounds = step_bounds(q, q_lo, q_hi, reach, 1.0)
        if sns:
            dq = compose(tasks, bounds, formula=formula).dq
        else:  # the naive way: compose freely, then clip
            dq = np.clip(compose(tasks, formula=formula).dq, *bounds)
        q = q + dq
        assert np.all(q >= q_lo) and np.all(q <= q_hi)
    return False


def convergence_rates(formula, trials=40):
    """The base joint's limit is active at the goal; starts are within 1 rad of the goal."""
    q_lo, q_hi = np.array([-0.3, -2.0, -2.0, -2.0]), np.array([0.3, 2.0, 2.0, 2.0])
    rng = np.random.default_rng(0)
    wins = {True: 0, False: 0}
    for _ in range(trials):
        q_goal = rng.uniform(q_lo, q_hi)
        q_goal[0] = q_hi[0] - 1e-3 if rng.random() < 0.5 else q_lo[0] + 1e-3
        q_start = np.clip(q_goal + rng.uniform(-1.0, 1.0, 4), q_lo, q_hi)
        p, theta, _, _ = planar_pose(q_goal)
        for sns in wins:
            wins[sns] += walkout(q_start, (p, theta), q_lo, q_hi, sns, formula)
    return wins[True] / trials, wins[False] / trials


def test_sns_converges_where_clipping_stalls():
    sns, clip = convergence_rates("task_priority")
    assert sns >= 0.95
    assert clip <= sns - 0.25


# --- point-wise prediction -------------------------------------------------------------


def test_pointwise_is_one_for_decoupled_tasks():
    J1, J2, J3 = np.eye(5)[:2], np.eye(5)[2:4], np.eye(5)[4:]
    tasks = [(J1, np.ones(2)), (J2, np.ones(2)), (J3, np.ones(1))]
    assert pointwise_prediction(tasks) == pytest.approx(1.0)
    assert pointwise_prediction(tasks[:2]) == pytest.approx(1.0)


def test_pointwise_pair_matches_the_paper():
    rng = np.random.default_rng(5)
    J1, J2 = rng.standard_normal((3, 7)), rng.standard_normal((3, 7))
    dq2 = rng.standard_normal(7)
    expected = np.linalg.norm(nullspace_projector(J1) @ dq2) / np.linalg.norm(dq2)
    assert pointwise_prediction([J1, J2], [np.zeros(7), dq2]) == pytest.approx(expected)
    assert 0.0 < expected < 1.0  # conflicting tasks lose part of the lower command


def test_pointwise_chain_is_the_product_of_shares():
    rng = np.random.default_rng(6)
    Js = [rng.standard_normal((2, 7)) for _ in range(3)]
    dqs = [rng.standard_normal(7) for _ in range(3)]
    r2 = np.linalg.norm(nullspace_projector(Js[0]) @ dqs[1]) / np.linalg.norm(dqs[1])
    r3 = np.linalg.norm(nullspace_projector(np.vstack(Js[:2])) @ dqs[2]) / np.linalg.norm(dqs[2])
    assert pointwise_prediction(Js, dqs) == pytest.approx(r2 * r3)
    dqs[2] = np.zeros(7)  # a task already at its goal contributes 1
    assert pointwise_prediction(Js, dqs) == pytest.approx(r2)


def test_pointwise_is_zero_for_a_fully_blocked_task():
    J = np.eye(3)
    assert pointwise_prediction([(J, np.ones(3)), (J[:1], np.ones(1))]) == pytest.approx(0.0)


@PROPERTY
@given(seeds, st.lists(st.integers(1, 4), min_size=1, max_size=4))
def test_pointwise_is_a_probability(seed, sizes):
    rng = np.random.default_rng(seed)
    value = pointwise_prediction(random_tasks(rng, 7, sizes))
    assert 0.0 <= value <= 1.0


# --- input guards ----------------------------------------------------------------------


@pytest.mark.parametrize("where", ["J", "dx"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_tasks_are_refused(where, bad):
    J, dx = np.eye(3), np.ones(3)
    (J if where == "J" else dx)[1] = bad
    with pytest.raises(ControllerError, match="NaN or infinite"):
        compose([(J, dx)])
    with pytest.raises(ControllerError):
        pointwise_prediction([(J, dx), (np.eye(3), np.ones(3))])


@pytest.mark.parametrize(
    ("tasks", "bounds", "kw", "words"),
    [
        ([], None, {}, "at least one task"),
        ([(np.eye(3), np.ones(2))], None, {}, "shape"),
        ([(np.eye(3), np.ones(3)), (np.eye(4), np.ones(4))], None, {}, "shape"),
        ([np.eye(3)], None, {}, "pair"),
        ([(np.eye(3), np.ones(3))], None, {"formula": "magic"}, "Unknown formula"),
        ([(np.eye(3), np.ones(3))], None, {"damping": -1.0}, "damping"),
        ([(np.eye(3), np.ones(3))], (np.zeros(2), np.ones(2)), {}, "3 entries"),
        ([(np.eye(3), np.ones(3))], (np.ones(3), np.ones(3)), {}, "zero step"),
        ([(np.eye(3), np.ones(3))], (np.zeros(3), np.full(3, np.nan)), {}, "NaN"),
        ([(np.eye(3), np.ones(3))], np.zeros(3), {}, "pair"),
    ],
)
def test_bad_input_is_one_clear_error(tasks, bounds, kw, words):
    with pytest.raises(ControllerError, match=words):
        compose(tasks, bounds, **kw)


def test_step_bounds_contain_zero_and_respect_limits():
    q_lo, q_hi = np.array([-1.0, -1.0, -1.0]), np.array([1.0, 1.0, 1.0])
    q = np.array([0.0, 1.0, -1.5])  # free, at the upper limit, beyond the lower one
    lo, hi = step_bounds(q, q_lo, q_hi, 0.5, 0.1, margin=0.01)
    assert np.allclose(lo, [-0.05, -0.05, 0.0]) and np.allclose(hi, [0.05, 0.0, 0.05])
    with pytest.raises(ControllerError):
        step_bounds(q, q_hi, q_lo, 0.5, 0.1)
    with pytest.raises(ControllerError):
        step_bounds(q, q_lo, q_hi, 0.5, 0.0)
    with pytest.raises(ControllerError):
        step_bounds(q, q_lo, q_hi, [0.5, 0.5], 0.1)
