"""The compiled arm chain (`ccb.chain_kernel`) against Drake's own pose and Jacobian."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.tree import JacobianWrtVariable

from ccb.systems.kinematics import ArmKinematics


def _drake_frame(kin: ArmKinematics, q, X_GF: RigidTransform):
    """(R_WF, p_WF, J_WF) from the control plant's CalcPoseInWorld and Jacobian."""
    plant, ctx = kin.plant, kin.plant.CreateDefaultContext()
    q_all = plant.GetPositions(ctx)
    names = kin.arm.joints
    for name, value in zip(names, q, strict=True):
        q_all[plant.GetJointByName(name).position_start()] = value
    plant.SetPositions(ctx, q_all)
    gripper = plant.GetFrameByName(kin.arm.gripper)
    X_WF = gripper.CalcPoseInWorld(ctx).multiply(X_GF)
    J = plant.CalcJacobianSpatialVelocity(
        ctx, JacobianWrtVariable.kV, gripper, X_GF.translation(),
        plant.world_frame(), plant.world_frame(),
    )  # fmt: skip
    columns = [plant.GetJointByName(name).velocity_start() for name in names]
    return X_WF.rotation().matrix(), X_WF.translation(), J[:, columns]


@pytest.mark.parametrize("side", ["right", "left"])
def test_the_chain_matches_drake_at_random_configurations_and_grasps(side):
    kin = ArmKinematics("baxter", side)
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(kin.q_lo, kin.q_hi)
        rpy = RollPitchYaw(rng.uniform(-math.pi, math.pi, 3))
        X_GF = RigidTransform(rpy, rng.normal(0, 0.1, 3))
        frame = kin.frame_state(q, X_GF)
        R, p, J = _drake_frame(kin, q, X_GF)
        worst = max(worst, *(np.abs(a - b).max() for a, b in ((frame.R_WF, R), (frame.p_WF, p))))
        worst = max(worst, np.abs(frame.J_WF - J).max())
    assert worst < 1e-12


def test_the_jacobian_is_the_derivative_of_the_pose():
    """Column i of J is (ω; v) of F when joint i turns: finite differences of the pose."""
    kin = ArmKinematics("baxter", "right")
    q = np.array([0.3, -0.4, 0.5, 1.1, -0.7, 0.6, 0.2])
    X_GF = RigidTransform([0.02, -0.03, 0.12])
    frame, h = kin.frame_state(q, X_GF), 1e-6
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = h
        ahead = kin.frame_state(q + dq, X_GF)
        v = (ahead.p_WF - frame.p_WF) / h
        dR = (ahead.R_WF - frame.R_WF) / h @ frame.R_WF.T  # = [ω]x
        w = np.array([dR[2, 1], dR[0, 2], dR[1, 0]])
        assert np.allclose(frame.J_WF[3:, i], v, atol=1e-5)
        assert np.allclose(frame.J_WF[:3, i], w, atol=1e-5)


def test_a_non_finite_q_gives_an_all_nan_frame():
    kin = ArmKinematics("baxter", "right")
    frame = kin.frame_state(np.array([0.0, math.nan, 0, 0, 0, 0, 0]), RigidTransform())
    assert np.isnan(frame.R_WF).all() and np.isnan(frame.p_WF).all()
    assert np.isnan(frame.J_WF).all()


def test_the_shoulder_is_taken_at_the_default_configuration():
    """Reading the chain leaves the plant's context at its defaults, where the reach check's
    shoulder point is taken."""
    kin = ArmKinematics("baxter", "right")
    shoulder = kin.plant.GetJointByName("right_s1").frame_on_parent()
    at_default = shoulder.CalcPoseInWorld(kin.plant.CreateDefaultContext()).translation()
    assert np.array_equal(kin.p_WShoulder, at_default)
