"""The compiled tasks of the built-in controllers, and one composition update as one call.

Why it exists: in a walkout update of Python controllers and LeafSystem ports, the
controllers' numpy, the frame state and the composition's glue cost many times the
kinematics in Drake (``ccb bench`` measures the update). Here each built-in controller's
`step` (``ccb.controllers``) is one compiled function, and `update` runs a whole composition
(frame state, every controller's task, the composition) in one call, so a walkout update is
one crossing from Python. The controllers' classes document the maths; this module only
computes, with the same operations whether called per controller or per update.

Encodings (float64 arrays, units as the controllers'):

- a frame goal (`FrameGoal.packed`): X_WG row-major (16), its symmetry (`EXACT`, `ANY_YAW`
  or `YAWS`), then the allowed yaws [rad]; a joint goal: its angle(s) [rad];
- parameters (`Controller.kernel_params`): tolerance, gain, max_step, then the kind's own
  (pose: angle tolerance [rad], max angle step [rad]; screw: the joint's index);
- a composition (`update`'s ``spec``, int64): k, the k kinds, then the k + 1 offsets of each
  controller's rows, goal and parameters in their stacked arrays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ccb.chain_kernel import frame_kinematics
from ccb.nullspace_kernel import composer_step

POSITION, ROTATION, POSE, SCREW, JOINT = 0, 1, 2, 3, 4  # the kinds with a compiled task
EXACT, ANY_YAW, YAWS = 0.0, 1.0, 2.0  # a frame goal's symmetry about its z axis
_TAU = 2.0 * math.pi


@njit(cache=True)
def rows(kind, goal, n):
    """The rows of a task of `kind` towards `goal`, for n joints."""
    if kind == POSITION:
        return 3
    if kind == ROTATION:
        return 2 if goal[16] == ANY_YAW else 3
    if kind == POSE:
        return 5 if goal[16] == ANY_YAW else 6
    if kind == SCREW:
        return 1
    return n


@njit(cache=True)
def _gain_step(e, size, gain, cap, out):
    """out = gain · e, shortened to length `cap` if longer; `size` is ‖e‖."""
    f = cap / size if gain * size > cap else gain
    for i in range(e.shape[0]):
        out[i] = e[i] * f


@njit(cache=True)
def rotation_error(R_WF, R_goal, w):
    """w = axis times angle [rad] of R_goal R_WFᵀ, in the world: the ω that aligns F."""
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = (
                R_goal[i, 0] * R_WF[j, 0] + R_goal[i, 1] * R_WF[j, 1] + R_goal[i, 2] * R_WF[j, 2]
            )
    cos = max(-1.0, min(1.0, (R[0, 0] + R[1, 1] + R[2, 2] - 1.0) / 2.0))
    angle = math.acos(cos)
    w[0], w[1], w[2] = R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]
    if angle < 1e-9:
        for i in range(3):
            w[i] *= 0.5
    elif math.pi - angle < 1e-6:  # near π the skew part vanishes: the axis from R + I
        k = 0
        for i in range(1, 3):
            if R[i, i] > R[k, k]:
                k = i
        s = math.sqrt(2.0 * (1.0 + R[k, k]))
        for i in range(3):
            w[i] = angle * (R[i, k] + (1.0 if i == k else 0.0)) / s
    else:
        f = angle / (2.0 * math.sin(angle))
        for i in range(3):
            w[i] *= f


@njit(cache=True)
def _goal_rotation(goal, R_WF):
    """The goal orientation nearest R_WF that the goal allows (exact, or the nearest yaw)."""
    R = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            R[i, j] = goal[4 * i + j]
    if goal[16] != YAWS:
        return R
    c0 = R_WF[0, 0] * R[0, 0] + R_WF[1, 0] * R[1, 0] + R_WF[2, 0] * R[2, 0]
    c1 = R_WF[0, 0] * R[0, 1] + R_WF[1, 0] * R[1, 1] + R_WF[2, 0] * R[2, 1]
    yaw = math.atan2(c1, c0)  # of F about the goal's z axis
    best, error = 17, math.inf
    for i in range(17, goal.shape[0]):  # the first nearest allowed yaw
        d = yaw - goal[i]
        e = abs(d - _TAU * np.rint(d / _TAU))
        if e < error:
            best, error = i, e
    c, s = math.cos(goal[best]), math.sin(goal[best])
    turned = np.empty((3, 3))
    for i in range(3):
        turned[i, 0] = R[i, 0] * c + R[i, 1] * s
        turned[i, 1] = -R[i, 0] * s + R[i, 1] * c
        turned[i, 2] = R[i, 2]
    return turned


@njit(cache=True)
def _rotation_task(goal, R_WF, J_WF, J, dx_w):
    """The rotation error into dx_w and its Jacobian rows into J (2 or 3 rows, as `rows`);
    returns the angle [rad]."""
    n = J_WF.shape[1]
    if goal[16] == ANY_YAW:  # align z only: the two rotations that tilt z matter
        zf0, zf1, zf2 = R_WF[0, 2], R_WF[1, 2], R_WF[2, 2]
        zg0, zg1, zg2 = goal[2], goal[6], goal[10]
        a0, a1, a2 = zf1 * zg2 - zf2 * zg1, zf2 * zg0 - zf0 * zg2, zf0 * zg1 - zf1 * zg0
        s = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        c = zf0 * zg0 + zf1 * zg1 + zf2 * zg2
        angle = math.atan2(s, c)
        if s < 1e-12:
            f = 0.0 if c > 0 else math.pi
            w0, w1, w2 = f * goal[0], f * goal[4], f * goal[8]
        else:
            f = angle / s
            w0, w1, w2 = f * a0, f * a1, f * a2
        for r in range(2):  # P = R_WG[:, :2]ᵀ
            p0, p1, p2 = goal[r], goal[4 + r], goal[8 + r]
            dx_w[r] = p0 * w0 + p1 * w1 + p2 * w2
            for j in range(n):
                J[r, j] = p0 * J_WF[0, j] + p1 * J_WF[1, j] + p2 * J_WF[2, j]
        return math.sqrt(dx_w[0] * dx_w[0] + dx_w[1] * dx_w[1])
    rotation_error(R_WF, _goal_rotation(goal, R_WF), dx_w)
    J[:3] = J_WF[:3]
    return math.sqrt(dx_w[0] * dx_w[0] + dx_w[1] * dx_w[1] + dx_w[2] * dx_w[2])


@njit(cache=True)
def task(kind, R_WF, p_WF, J_WF, q, goal, params, J, dx):
    """One controller update into J (m x n) and dx (m): returns (φ, φ̃, met)."""
    tol, gain, cap = params[0], params[1], params[2]
    n = q.shape[0]
    if kind == POSITION or kind == POSE:
        e = np.empty(3)
        for i in range(3):
            e[i] = goal[4 * i + 3] - p_WF[i]
        dist = math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        if kind == POSITION:
            _gain_step(e, dist, gain, cap, dx)
            J[:] = J_WF[3:]
            return 0.5 * dist * dist, (dist / tol) ** 2, dist <= tol
        m = J.shape[0]  # pose: [rotation rows; position rows]
        w = np.empty(m - 3)
        angle = _rotation_task(goal, R_WF, J_WF, J, w)
        _gain_step(w, angle, gain, params[4], dx[: m - 3])
        _gain_step(e, dist, gain, cap, dx[m - 3 :])
        J[m - 3 :] = J_WF[3:]
        normalized = (dist / tol) ** 2 + (angle / params[3]) ** 2
        met = dist <= tol and angle <= params[3]
        return 0.5 * (dist * dist + angle * angle), normalized, met
    if kind == ROTATION:
        w = np.empty(J.shape[0])
        angle = _rotation_task(goal, R_WF, J_WF, J, w)
        _gain_step(w, angle, gain, cap, dx)
        return angle, (angle / tol) ** 2, angle <= tol
    if kind == SCREW:
        joint = int(params[3])
        e = goal[0] - q[joint]
        J[0, :] = 0.0
        J[0, joint] = 1.0
        ask = gain * e  # a NaN or infinite error stays non-finite: the composer's fault
        dx[0] = max(-cap, min(cap, ask)) if math.isfinite(ask) else ask
        return 0.5 * e * e, (e / tol) ** 2, abs(e) <= tol
    worst, e2 = 0.0, 0.0  # JOINT: every joint towards its goal, the largest step capped
    for i in range(n):
        e = goal[i] - q[i]
        if math.isnan(e) or math.isnan(worst):
            worst = math.nan
        elif abs(e) > worst:
            worst = abs(e)
        e2 += e * e
    f = cap / (gain * worst) if gain * worst > cap else 1.0
    J[:] = 0.0
    for i in range(n):
        J[i, i] = 1.0
        dx[i] = gain * (goal[i] - q[i]) * f
    return 0.5 * e2, (worst / tol) ** 2, worst <= tol


@njit(cache=True)
def update(
    q, q_cmd, fixed, axes, X_EF, spec, goals, params, limits, centre, projection, lam2, eps2,
    normalized,
):  # fmt: skip
    """One composition update: returns (dq [rad], φ_a, met) and each φ̃ into `normalized`.

    The frame state at the measured q (``chain_kernel.frame_kinematics`` of the chain
    ``fixed``, ``axes`` and the frame X_EF), every controller's task, then
    ``nullspace_kernel.composer_step`` from the commanded ``q_cmd``. A non-finite q gives a
    NaN frame (the tasks pass it on); a non-finite task or q_cmd gives a NaN dq.
    """
    n, k = q.shape[0], spec[0]
    finite = True
    for i in range(n):
        finite = finite and math.isfinite(q[i])
    if finite:
        R_WF, p_WF, J_WF = frame_kinematics(q, fixed, axes, X_EF)
    else:
        R_WF, p_WF, J_WF = np.full((3, 3), np.nan), np.full(3, np.nan), np.full((6, n), np.nan)
    at_rows, at_goal, at_param = 1 + k, 2 + 2 * k, 3 + 3 * k
    R = spec[at_rows + k]
    J, dx = np.empty((R, n)), np.empty(R)
    phi, met = 0.0, True
    for c in range(k):
        r0, r1 = spec[at_rows + c], spec[at_rows + c + 1]
        goal = goals[spec[at_goal + c] : spec[at_goal + c + 1]]
        par = params[spec[at_param + c] : spec[at_param + c + 1]]
        _, phi_c, met_c = task(spec[1 + c], R_WF, p_WF, J_WF, q, goal, par, J[r0:r1], dx[r0:r1])
        normalized[c] = phi_c
        phi += phi_c
        met = met and met_c
    total = 0.0
    for i in range(R):
        total += dx[i] * dx[i]
        for j in range(n):
            total += J[i, j] * J[i, j]
    for i in range(n):
        total += q_cmd[i] * q_cmd[i]
    if not math.isfinite(total):
        return np.full(n, np.nan), phi, met
    rows_ = spec[at_rows : at_rows + k + 1].copy()
    return composer_step(q_cmd, limits, centre, J, dx, rows_, projection, lam2, eps2), phi, met
