"""The compiled forward kinematics of a serial chain of revolute joints: pose and Jacobian.

Why it exists: a controller update needs the pose and spatial Jacobian of one frame on the
gripper. Drake computes them fast, but inside a walkout, where each plant step evicts the
control plant's caches, the Python around SetPositions, CalcPoseInWorld and
CalcJacobianSpatialVelocity costs several times the arithmetic. An arm is seven revolute
joints with fixed transforms between them; `ccb.systems.kinematics.ArmKinematics` reads those
from its Drake plant once, and this kernel evaluates the chain in one compiled call.

The chain: X_WE(q) = A_0 Rz_0(q_0) A_1 Rz_1(q_1) ... Rz_{n-1}(q_{n-1}) A_n, where A_0 is
X_WF_0 (the first joint's parent frame in the world), A_i = X_M_{i-1}F_i (the previous
joint's child frame to this joint's parent frame, through any welded links), A_n = X_M_{n-1}E
(to the end frame E), and Rz_i(θ) is the rotation by θ [rad] about joint i's unit axis,
expressed in F_i and M_i alike (Drake's RevoluteJoint). The spatial Jacobian of a point fixed
on E has, for joint i, the column [a_i; a_i × (p − o_i)] in the world frame W: a_i the joint
axis and o_i its origin, both in W.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from ccb.warmup import announce_compiles

announce_compiles()  # a cold cache compiles for a minute: say so (ccb.warmup)


@njit(cache=True)
def _rotate(R, p, k, theta, out_R, out_p):
    """(out_R, out_p) = (R, p) composed with the rotation by theta about unit axis k."""
    c, s = math.cos(theta), math.sin(theta)
    v = 1.0 - c
    kx, ky, kz = k[0], k[1], k[2]
    Rk = np.empty((3, 3))  # Rodrigues: c I + s [k]x + (1 - c) k kᵀ
    Rk[0, 0], Rk[0, 1], Rk[0, 2] = c + v * kx * kx, v * kx * ky - s * kz, v * kx * kz + s * ky
    Rk[1, 0], Rk[1, 1], Rk[1, 2] = v * ky * kx + s * kz, c + v * ky * ky, v * ky * kz - s * kx
    Rk[2, 0], Rk[2, 1], Rk[2, 2] = v * kz * kx - s * ky, v * kz * ky + s * kx, c + v * kz * kz
    for i in range(3):
        for j in range(3):
            out_R[i, j] = R[i, 0] * Rk[0, j] + R[i, 1] * Rk[1, j] + R[i, 2] * Rk[2, j]
        out_p[i] = p[i]


@njit(cache=True)
def _compose(R, p, X, out_R, out_p):
    """(out_R, out_p) = (R, p) composed with the fixed transform X (4 x 4)."""
    for i in range(3):
        for j in range(3):
            out_R[i, j] = R[i, 0] * X[0, j] + R[i, 1] * X[1, j] + R[i, 2] * X[2, j]
        out_p[i] = p[i] + R[i, 0] * X[0, 3] + R[i, 1] * X[1, 3] + R[i, 2] * X[2, 3]


@njit(cache=True)
def frame_kinematics(q, fixed, axes, X_EF):
    """(R_WF, p_WF [m], J_WF) of frame F, fixed on the chain's end frame E at X_EF (4 x 4),
    at joint angles q [rad]: its rotation, position and spatial Jacobian (6 x n, rows [ω; v],
    the world frame, Drake's CalcJacobianSpatialVelocity). `fixed` is (n + 1) x 4 x 4, the
    A_i of the module note, and `axes` n x 3 unit axes."""
    n = q.shape[0]
    R, p = np.eye(3), np.zeros(3)
    R2, p2 = np.empty((3, 3)), np.empty(3)
    axis_W, origin_W = np.empty((n, 3)), np.empty((n, 3))
    for i in range(n):
        _compose(R, p, fixed[i], R2, p2)  # at F_i
        for r in range(3):
            axis_W[i, r] = R2[r, 0] * axes[i, 0] + R2[r, 1] * axes[i, 1] + R2[r, 2] * axes[i, 2]
            origin_W[i, r] = p2[r]
        _rotate(R2, p2, axes[i], q[i], R, p)  # at M_i
    _compose(R, p, fixed[n], R2, p2)  # at E
    R_WF, p_WF = np.empty((3, 3)), np.empty(3)
    _compose(R2, p2, X_EF, R_WF, p_WF)
    J = np.empty((6, n))
    for i in range(n):
        a = axis_W[i]
        d0, d1, d2 = p_WF[0] - origin_W[i, 0], p_WF[1] - origin_W[i, 1], p_WF[2] - origin_W[i, 2]
        J[0, i], J[1, i], J[2, i] = a[0], a[1], a[2]
        J[3, i] = a[1] * d2 - a[2] * d1
        J[4, i] = a[2] * d0 - a[0] * d2
        J[5, i] = a[0] * d1 - a[1] * d0
    return R_WF, p_WF, J
