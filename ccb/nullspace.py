"""Composing controllers by nullspace projection, under joint limits.

A task is a pair ``(J, dx)``: a Jacobian ``J`` (m x n) and the step ``dx`` (m) its
controller wants in task space. A joint-space task (``screw``) uses a selector row as ``J``.
Tasks are given highest priority first, as :class:`ccb.composition.Composition` orders them.

Formulas (``formula=``):

- ``"projection"`` (the paper's form, "j subject to i")::

      Δq = Δq_1 + N_1 Δq_2 + N_12 Δq_3 + ...,      Δq_k = J_k⁺ dx_k

  where ``N_1..k`` projects onto the nullspace of the *augmented* Jacobian [J_1; ..; J_k], so
  a lower task never disturbs any higher one (not only the one just above it). Each
  controller's own command is projected; the nullspace motion is not corrected for what
  the higher tasks already did, which is what the paper composes. A lower task therefore
  progresses only by the share of its command that survives the projection (what the
  point-wise estimate measures) and converges more slowly than under ``task_priority``.
- ``"task_priority"`` (the default; Siciliano-Slotine 1991, Baerlocher-Boulic 2004)::

      Δq_k = Δq_(k-1) + (J_k N_1..k-1)⁺ (dx_k - J_k Δq_(k-1))

  which compensates each task for the motion of the higher ones, so a compatible lower task
  is tracked exactly.

Pseudo-inverses. Commands use a damped least-squares inverse whose damping switches on
near singularities only (Nakamura-Hanafusa 1986, Maciejewski-Klein 1988), applied per
singular value so well-conditioned directions stay exact. Projectors use the *exact*
pseudo-inverse: ``I - J⁺_λ J`` is not idempotent and ``J (I - J⁺_λ J) = λ²(JJᵀ+λ²)⁻¹J ≠ 0``,
so a damped projector would let lower tasks leak into higher ones. The exact projector
``I - QᵣQᵣᵀ`` (Qᵣ an orthonormal basis of J's row space) needs no 1/σ, so it is bounded at
singularities too, and ``J N ≈ 0`` to rounding. Augmented projectors are built recursively,
``N_1..k = N_1..k-1 - (J_k N_1..k-1)⁺ (J_k N_1..k-1)``.

Numerics, chosen for the hot loop (one call per controller update, m <= 6, n ~ 7): this
module checks the input and stacks the tasks; the composition and SNS run as one compiled
call, :func:`ccb.nullspace_kernel.compose` (numba, in place of hundreds of numpy calls).
Its row-space bases come from a Householder QR with column pivoting (geqp3's method,
backward stable and rank revealing); commands come from a Jacobi eigen-decomposition of the
small Gram matrix JJᵀ (σ² = its eigenvalues), whose squared conditioning is harmless for a
damped command, or from a Cholesky solve of JJᵀ when no σ needs damping (the same A⁺ to
rounding, for a fraction of the cost). :func:`damped_pinv` and :func:`nullspace_projector`
use the same routines. Singular values below ``RANK_RCOND ‖J‖_F`` count as zero in
projectors and below ``COMMAND_RCOND ‖J‖_F`` in commands (above the Gram matrix's rounding).
Shortcuts that keep these results (up to rounding): an identity task (J = I, e.g. the
composer's joint-centring task) needs no decomposition, since J W and J N are projectors and
so their own pseudo-inverses; SNS reuses every solve it already made (the solve of the first
L tasks is a prefix of the solve of all of them, for the same saturated joints).

Joint limits: Saturation in the Null Space (SNS; Flacco, De Luca, Khatib, ICRA 2012 and
IEEE T-RO 2015), adapted to the recursive projection. :func:`step_bounds` turns position
limits (less a margin) and velocity limits into per-joint bounds ``lo <= Δq <= hi`` that
always contain 0. :func:`compose` then

1. composes all tasks; if the step is within bounds it is returned as is (the fast path);
2. otherwise saturates the most critical joint at the bound it breaks: the first joint to
   leave its bounds as the lowest task is scaled up from 0 (Flacco's choice; the largest
   overshoot if even s = 0 does not fit). The joint leaves every task Jacobian (its
   column is zeroed, ``N_0 = W`` selects the free joints) and its fixed motion is charged
   to every task (``dx_k - J_k Δq_sat``). It recomposes and repeats until the step fits;
3. at each pass it also records the largest scale s in (0, 1] of the lowest task that fits
   with the higher tasks whole. While the free joints keep the augmented rank, every task
   is met exactly and the first fitting step ends the search. Past that point the lowest
   task can be met in least squares only; saturation goes on while the tasks above keep
   their rank. The largest recorded scale wins (SNS); if no scale above 0 fits, the
   fitting step with the smallest residual of the lowest task does, and its scale is the
   share of the target it achieves. If nothing fits, that task is given up (scale 0) and
   the search starts again with the tasks above it.

Step 3's least-squares fallback departs from SNS, which only scales: a scaled step keeps
the task's direction but is 0 whenever the free joints cannot produce that direction, and
a gradient loop then stalls at the limit, while the least-squares step still descends.

A naive clip of the composed step drops the clipped joint's share of every task and no
other joint takes it over: near a limit the error then shrinks only by the share the
nullspace gives that joint (1 - g·n_i² per update, for gain g and unit nullspace vector
n), so a 300-update walkout stalls. SNS hands the share to the free joints. The result is a
:class:`ComposedStep`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ccb import nullspace_kernel as _kernel
from ccb.errors import ControllerError
from ccb.nullspace_kernel import _TINY, COMMAND_RCOND, RANK_RCOND
from ccb.settings import DEFAULT_FORMULA, FORMULAS

DEFAULT_DAMPING = 0.05
"""λ_max, the damping at an exact singularity. # [task units per rad]"""
DEFAULT_THRESHOLD = 0.1
"""ε, the singular value below which damping starts. # [task units per rad]"""
DEFAULT_MARGIN = 1e-3
"""Distance kept from each position limit. # [rad] (or [m] for prismatic joints)"""


@dataclass(frozen=True, slots=True, eq=False)
class ComposedStep:
    """One composed joint step and how the joint limits shaped it."""

    dq: np.ndarray
    """The joint step, within the step bounds. # [rad]"""
    saturated: tuple[int, ...] = ()
    """Joints SNS pinned at a bound, in the order it pinned them."""
    task_scales: tuple[float, ...] = ()
    """Per task, highest first: 1 met in full, s in (0, 1) scaled down (or, if the limits
    left only a least-squares step, the share of its target met), 0 given up."""


class StepBounds(NamedTuple):
    """Per-joint bounds on one step, ``lo <= Δq <= hi`` with ``lo <= 0 <= hi``. # [rad]"""

    lo: np.ndarray
    hi: np.ndarray


def step_bounds(
    q: np.ndarray,
    q_lo: np.ndarray,
    q_hi: np.ndarray,
    v_max: np.ndarray | float,
    dt: float,
    margin: float = DEFAULT_MARGIN,
) -> StepBounds:
    """Bounds on Δq that keep q inside [q_lo + margin, q_hi - margin] and |Δq| <= v_max dt.

    A joint already inside the margin (or outside its limits) may stay or move back, never
    further out, so 0 is always allowed and the result never leaves [q_lo, q_hi].
    """
    q, q_lo, q_hi = (_vector(a, name) for a, name in ((q, "q"), (q_lo, "q_lo"), (q_hi, "q_hi")))
    v = _finite(np.asarray(v_max, dtype=float), "v_max")
    if not q.shape == q_lo.shape == q_hi.shape or v.ndim > 1 or v.size not in (1, q.size):
        raise ControllerError("q, q_lo, q_hi (and v_max, unless a scalar) need one entry a joint.")
    if np.any(q_lo > q_hi) or np.any(v < 0) or not 0 < dt < math.inf or not margin >= 0:
        raise ControllerError("Limits need q_lo <= q_hi, v_max >= 0, dt > 0 and margin >= 0.")
    reach = v * dt
    lo = np.maximum(-reach, np.minimum(0.0, q_lo + margin - q))
    hi = np.minimum(reach, np.maximum(0.0, q_hi - margin - q))
    return StepBounds(lo, hi)


def damped_pinv(
    J: np.ndarray, damping: float = DEFAULT_DAMPING, threshold: float = DEFAULT_THRESHOLD
) -> np.ndarray:
    """Damped least-squares inverse ``Jᵀ(JJᵀ + λ²I)⁻¹`` (n x m), damped near singularities.

    Each singular value σ gets its own λ² = (1 - (σ/ε)²) λ_max² when σ < ε, else 0, with
    λ_max = ``damping`` and ε = ``threshold``: the Nakamura/Maciejewski schedule applied to
    every small σ rather than only the smallest, so directions away from the singularity
    are not damped. The gain σ/(σ² + λ²) is continuous, tends to 0 at σ = 0, and
    ‖J⁺‖ <= 1/(2 λ_max √(1 - λ_max²/ε²)) when ε >= √2 λ_max (1/ε otherwise); with the
    defaults that is 1.15/(2 λ_max). ``damping = 0`` gives the exact pseudo-inverse.
    """
    J = _matrix(J, "J")
    _check_damping(damping, threshold)
    m = J.shape[0]
    U, d = np.empty((m, m)), np.empty(m)
    tol2 = (COMMAND_RCOND * _norm(J)) ** 2
    _kernel.dls_factors(J, tol2, damping * damping, threshold * threshold, np.empty((m, m)), U, d)
    return J.T @ (U / d) @ U.T


def nullspace_projector(J: np.ndarray, rcond: float = RANK_RCOND) -> np.ndarray:
    """``N = I - J⁺J`` (n x n) with the exact pseudo-inverse, so ``J N ≈ 0`` to rounding.

    The exact inverse is used even where commands are damped: a damped projector is not a
    projector and lets lower tasks disturb higher ones. Singular values below
    ``rcond * ‖J‖_F`` count as zero.
    """
    J = _matrix(J, "J")
    return _shrink(np.eye(J.shape[1]), J, rcond * _norm(J))


def project_onto_nullspace_of(
    jacobians: Sequence[np.ndarray], dq: np.ndarray, rcond: float = RANK_RCOND
) -> np.ndarray:
    """``N(J_aug) dq``: the part of ``dq`` that moves none of the (higher) tasks."""
    dq = _vector(dq, "dq")
    if not len(jacobians):
        return dq.copy()
    J = np.vstack([_matrix(j, "J") for j in jacobians])
    if J.shape[1] != dq.shape[0]:
        raise ControllerError(f"Jacobians have {J.shape[1]} columns but dq has {dq.shape[0]}.")
    return nullspace_projector(J, rcond) @ dq


def compose(
    tasks: Sequence[tuple[np.ndarray, np.ndarray]],
    bounds: tuple[np.ndarray, np.ndarray] | None = None,
    *,
    formula: str = DEFAULT_FORMULA,
    damping: float = DEFAULT_DAMPING,
    threshold: float = DEFAULT_THRESHOLD,
) -> ComposedStep:
    """Compose tasks ``(J_k, dx_k)``, highest priority first, into one joint step.

    ``J_k`` is m_k x n (a vector is one row, e.g. a joint selector) and ``dx_k`` the m_k
    task-space step its controller wants. ``formula`` is ``"task_priority"`` (the default)
    or ``"projection"`` (the paper's); see the module docstring. With ``bounds = (lo, hi)``
    (from :func:`step_bounds`) the step is shaped by SNS and always lies within them;
    without, it is the plain composition. ``damping`` and ``threshold`` are λ_max and ε of
    :func:`damped_pinv`. Raises :class:`ControllerError` on malformed or non-finite input.
    """
    J, dx, rows = _levels(tasks)
    projection, lam2, eps2 = _settings(formula, damping, threshold)
    n, K = J.shape[1], rows.shape[0] - 1
    lo, hi = _bounds(bounds, n) if bounds is not None else (np.zeros(n), np.zeros(n))
    dq, saturated, scales = np.empty(n), np.empty(n, dtype=np.int64), np.empty(K)
    n_sat = _kernel.compose(
        J, dx, rows, lo, hi, bounds is not None, projection, lam2, eps2, dq, saturated, scales
    )
    return ComposedStep(dq, tuple(saturated[:n_sat].tolist()), tuple(scales.tolist()))


def _settings(formula: str, damping: float, threshold: float) -> tuple[bool, float, float]:
    """The checked kernel settings of :func:`compose`, (projection, λ_max², ε²); the
    Composer keeps one."""
    if formula not in FORMULAS:
        raise ControllerError(f"Unknown formula {formula!r}; use one of {', '.join(FORMULAS)}.")
    _check_damping(damping, threshold)
    return formula == "projection", damping * damping, threshold * threshold


def pointwise_prediction(
    tasks_or_jacobians: Sequence,
    commands: Sequence[np.ndarray] | None = None,
    *,
    damping: float = DEFAULT_DAMPING,
    threshold: float = DEFAULT_THRESHOLD,
) -> float:
    """The paper's point-wise estimate ‖N(J_i) Δq_j‖ / ‖Δq_j‖, generalised to a chain.

    Items are highest priority first: Jacobians with their controllers' own ``commands``
    Δq_k, or tasks ``(J_k, dx_k)``, whose commands default to Δq_k = J_k⁺ dx_k. Each lower
    task k keeps the share r_k = ‖N(J_1..k-1) Δq_k‖ / ‖Δq_k‖ of its command that the
    augmented nullspace of the tasks above lets through (1 if Δq_k ≈ 0); the chain's
    estimate is the product of the r_k for k >= 2, in [0, 1]: 1 when the tasks are
    decoupled, lower the more they conflict.
    """
    items = list(tasks_or_jacobians)
    if commands is None:
        J, dx, rows = _levels(items)
        parts = [
            slice(r0, r1) for r0, r1 in zip(rows[:-1].tolist(), rows[1:].tolist(), strict=True)
        ]
        jacobians = [J[part] for part in parts]
        commands = [damped_pinv(J[part], damping, threshold) @ dx[part] for part in parts]
    else:
        jacobians = [_matrix(_jacobian_of(item), "J") for item in items]
        commands = [_vector(c, "command") for c in commands]
        if len(commands) != len(jacobians):
            raise ControllerError("Give one command per Jacobian.")
        if any(c.shape[0] != J.shape[1] for c, J in zip(commands, jacobians, strict=True)):
            raise ControllerError("Every command needs one entry per Jacobian column.")
    if not jacobians:
        raise ControllerError("A point-wise prediction needs at least one task.")
    if len({J.shape[1] for J in jacobians}) > 1:
        raise ControllerError("All Jacobians need the same number of joint columns.")
    P = np.eye(jacobians[0].shape[1])
    share = 1.0
    for k, (J, dq) in enumerate(zip(jacobians, commands, strict=True)):
        size = math.sqrt(dq @ dq)
        if k and size > _TINY:
            share *= float(np.linalg.norm(P @ dq)) / size
        P = _shrink(P, J @ P, RANK_RCOND * _norm(J))
    return min(1.0, max(0.0, share))


# --- small linear algebra ----------------------------------------------------------------


def _shrink(P: np.ndarray, M: np.ndarray, tol: float) -> np.ndarray:
    """``P - M⁺M`` for ``M = J P``: the nullspace of one more task (the kernel's routine)."""
    m, n = M.shape
    P = np.array(P, dtype=float)  # a C-contiguous copy the kernel updates in place
    X, tau, Q = np.empty((n, m)), np.empty(min(n, m)), np.empty((n, n))
    _kernel.shrink(P, np.ascontiguousarray(M), tol, X, tau, Q)
    return P


def _norm(J: np.ndarray) -> float:
    return math.sqrt(np.vdot(J, J))


# --- input checks ------------------------------------------------------------------------


def _levels(tasks) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Check tasks and stack them for the kernel: ``(J, dx, rows)``, task k owning rows
    ``rows[k]:rows[k + 1]`` of J (R x n) and dx (R), all C-contiguous new arrays."""
    Js, dxs, rows = [], [], [0]
    n = None
    for k, task in enumerate(tasks):
        try:
            J, dx = task
        except (TypeError, ValueError):
            raise ControllerError(f"Task {k} must be a pair (J, dx).") from None
        J = np.asarray(J, dtype=float)
        dx = np.asarray(dx, dtype=float)
        if J.ndim == 1:
            J = J.reshape(1, -1)
        if dx.ndim == 0:
            dx = dx.reshape(1)
        if n is None and J.ndim == 2:
            n = J.shape[1]
        m = dx.shape[0] if dx.ndim == 1 else -1
        if J.ndim != 2 or J.shape != (m, n) or not m or not n:
            raise ControllerError(
                f"Task {k} needs J of shape (m, n) and dx of shape (m,) with m >= 1 and the "
                f"same n as task 0, got {J.shape} and {dx.shape}."
            )
        Js.append(J)
        dxs.append(dx)
        rows.append(rows[-1] + m)
    if not Js:
        raise ControllerError("Composing needs at least one task.")
    J, dx = np.concatenate(Js), np.concatenate(dxs)
    if not math.isfinite(np.vdot(J, J) + dx @ dx):  # then find the task, as ‖J_k‖² + ‖dx_k‖²
        for k, (Jk, dxk) in enumerate(zip(Js, dxs, strict=True)):
            if not math.isfinite(np.vdot(Jk, Jk) + np.vdot(dxk, dxk)):
                raise _NonFinite(f"Task {k} has a NaN or infinite Jacobian or step.")
    return J, dx, np.array(rows, dtype=np.int64)


class _NonFinite(ControllerError):
    """A task with a NaN or infinite Jacobian or step (the Composer turns it into no step)."""


def _bounds(bounds, n: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = bounds
    except (TypeError, ValueError):
        raise ControllerError("Step bounds must be a pair (lo, hi).") from None
    lo = np.ascontiguousarray(lo, dtype=float)
    hi = np.ascontiguousarray(hi, dtype=float)
    if lo.shape != (n,) or hi.shape != (n,):
        raise ControllerError(f"Step bounds need {n} entries each, one per Jacobian column.")
    if not math.isfinite(lo @ lo + hi @ hi):
        raise ControllerError("Step bounds contain NaN or infinite values.")
    if lo.max() > 0.0 or hi.min() < 0.0:
        raise ControllerError("Step bounds must allow the zero step (lo <= 0 <= hi).")
    return lo, hi


def _check_damping(damping: float, threshold: float) -> None:
    if not (0.0 <= damping < math.inf and 0.0 <= threshold < math.inf):
        raise ControllerError("damping and threshold must be finite and >= 0.")


def _jacobian_of(item):
    if isinstance(item, tuple) and len(item) == 2 and np.ndim(item[0]) == 2:
        return item[0]
    return item


def _finite(a: np.ndarray, name: str) -> np.ndarray:
    if not np.all(np.isfinite(a)):
        raise ControllerError(f"{name} contains NaN or infinite values.")
    return a


def _vector(a, name: str) -> np.ndarray:
    a = np.asarray(a, dtype=float)
    if a.ndim != 1:
        raise ControllerError(f"{name} must be a vector, got shape {a.shape}.")
    return _finite(a, name)


def _matrix(a, name: str) -> np.ndarray:
    a = np.ascontiguousarray(a, dtype=float)
    if a.ndim == 1:
        a = a[None, :]
    if a.ndim != 2 or 0 in a.shape:
        raise ControllerError(f"{name} must be a non-empty matrix, got shape {a.shape}.")
    return _finite(a, name)
