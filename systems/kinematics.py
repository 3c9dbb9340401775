"""Arm kinematics on a robot's control plant: the pose and Jacobian of a frame on the gripper.

Controllers are object-centric: they drive a frame F of the held part (its connection site),
which rides rigidly on the gripper frame G through the grasp, X_GF. Its Jacobian is the
gripper's, taken about F's origin. Poses and Jacobians come from a robot-only plant (never
the simulated station), as the `manipulation` package does with its controller plant: the
controllers' frame state evaluates the plant's arm chain, read from it once, in compiled code
(`ccb.chain_kernel`; checked against the plant when built), IK and sampling use the plant.
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.math import RigidTransform
from pydrake.multibody.tree import JacobianWrtVariable

from ccb import chain_kernel
from ccb.checks import is_finite
from ccb.controllers import FrameState, _array
from ccb.errors import ControllerError, ModelError
from ccb.models.robot import ArmDescription, RobotDescription, load_robot
from ccb.models.robot_plant import control_plant

IK_LIMIT_MARGIN = 0.15  # [rad] an IK solution keeps from every joint limit
CHAIN_TOLERANCE = 1e-9  # [m, rad] the compiled chain's largest allowed difference from Drake's


def _pose(X, what: str) -> RigidTransform:
    """`X` if it is a finite RigidTransform, else a ControllerError naming `what`."""
    if not isinstance(X, RigidTransform):
        raise ControllerError(f"{what} must be a RigidTransform, not {X!r}")
    if not np.isfinite(X.GetAsMatrix4()).all():
        raise ControllerError(f"{what} contains NaN or infinite values")
    return X


def _as_slice(index: np.ndarray):
    """``index`` as a slice when it is a contiguous ascending run, else as is."""
    if len(index) and np.array_equal(index, np.arange(index[0], index[0] + len(index))):
        return slice(int(index[0]), int(index[0]) + len(index))
    return index


class ArmKinematics:
    """Forward kinematics of one arm of a robot (its joints base to tip), on a private plant
    context: `robot` is a description, a shipped robot's name or a YAML file (`load_robot`),
    `arm` an arm's name (None: the first).

    Not thread-safe: each Drake system or worker process owns its instance. The last
    evaluation is memoised (per q and grasp, by value), so the controllers of one composition
    share one kinematics pass.
    """

    def __init__(self, robot: RobotDescription | str = "baxter", arm: str | None = None):
        self.robot: RobotDescription = load_robot(robot)
        self.arm: ArmDescription = self.robot.arm(arm)
        self.plant = control_plant(self.robot)
        self._context = self.plant.CreateDefaultContext()
        self._gripper = self.plant.GetFrameByName(self.arm.gripper)
        self._world = self.plant.world_frame()
        joints = [self.plant.GetJointByName(n) for n in self.arm.joints]
        self._q_index = np.array([j.position_start() for j in joints])
        self._v_index = np.array([j.velocity_start() for j in joints])
        self._q = self.plant.GetPositions(self._context)
        # Contiguous arm indices (the usual case) slice instead of fancy-indexing.
        self._q_at = _as_slice(self._q_index)
        self._v_at = _as_slice(self._v_index)
        self.q_lo = np.array([j.position_lower_limits()[0] for j in joints])  # [rad]
        self.q_hi = np.array([j.position_upper_limits()[0] for j in joints])  # [rad]
        self.v_max = np.array([j.velocity_upper_limits()[0] for j in joints])  # [rad/s]
        self._memo_q = None
        self._memo_key = b""  # the bytes of the memoised q: a cheap exact comparison
        self._memo: dict = {}
        self._chain = self._read_chain(joints)
        shoulder = joints[1].frame_on_parent()  # the shoulder: the second joint's origin
        self.p_WShoulder = shoulder.CalcPoseInWorld(self._context).translation()  # [m]
        rng = np.random.default_rng(0)  # the reach, sampled once, deterministically
        self.reach = max(
            float(np.linalg.norm(self.gripper_pose(q).translation() - self.p_WShoulder))
            for q in rng.uniform(self.q_lo, self.q_hi, (500, self.num_joints))
        )  # [m] from the shoulder to the gripper frame, at most

    def check_reachable(self, p_WF: np.ndarray, X_GF: RigidTransform) -> None:
        """Raise ControllerError when F cannot reach p_WF [m] for any arm configuration."""
        p_WF = _array(p_WF, "a goal position")
        if p_WF.shape != (3,):
            raise ControllerError(f"a goal position is (x, y, z) [m], not of shape {p_WF.shape}")
        X_GF = _pose(X_GF, "X_GF")
        distance = float(np.linalg.norm(p_WF - self.p_WShoulder))
        limit = self.reach + float(np.linalg.norm(X_GF.translation()))
        if not np.all(np.isfinite(p_WF)) or distance > limit:
            raise ControllerError(
                f"the goal at {np.round(p_WF, 3).tolist()} m is outside the {self.name} arm's "
                f"workspace ({distance:.2f} m from the shoulder; the arm reaches {limit:.2f} m)"
            )

    @property
    def chain(self) -> tuple[np.ndarray, np.ndarray]:
        """The arm as compiled code evaluates it (`ccb.chain_kernel.frame_kinematics`): its
        fixed transforms and joint axes, ending at the gripper frame."""
        return self._chain

    @property
    def name(self) -> str:
        """The arm's name in its robot's description (right, left, panda)."""
        return self.arm.name

    @property
    def num_joints(self) -> int:
        """The arm's joints (6 or 7)."""
        return len(self._q_index)

    def joints(self, q, what: str = "the arm angles", finite: bool = True) -> np.ndarray:
        """`q` as a float vector of this arm's joint angles [rad], or a ControllerError: of
        another size, not numbers, or (when `finite`) NaN or infinite. Drake aborts on such
        positions, so every public entry that hands q to the plant checks it here."""
        q = _array(q, what)
        if q.shape != (self.num_joints,):
            raise ControllerError(
                f"{what} must be the {self.name} arm's {self.num_joints} joint angles [rad], "
                f"not of shape {q.shape}"
            )
        if finite and not np.isfinite(q).all():
            raise ControllerError(f"{what} must be finite, not {q.tolist()}")
        return q

    def _set(self, q: np.ndarray) -> None:
        """Put the plant's arm at q [rad] (for the Drake queries: poses, IK)."""
        self._q[self._q_at] = q
        self.plant.SetPositions(self._context, self._q)

    def gripper_pose(self, q: np.ndarray) -> RigidTransform:
        """X_WG of the gripper frame at arm angles q [rad]."""
        self._set(self.joints(q))
        return self._gripper.CalcPoseInWorld(self._context)

    def frame_state(self, q: np.ndarray, X_GF: RigidTransform) -> FrameState:
        """Pose and spatial Jacobian (rows [ω; v], arm columns) of frame F = G X_GF.

        A NaN or infinite q gives an all-NaN state (Drake refuses such positions), which
        the controllers pass on and the composer turns into no step. A q of another size
        or an X_GF that is no RigidTransform is a ControllerError.
        """
        q = np.asarray(q, dtype=float)
        if q.shape != (self.num_joints,):
            q = self.joints(q, finite=False)
        if not isinstance(X_GF, RigidTransform):
            raise ControllerError(f"X_GF must be a RigidTransform, not {X_GF!r}")
        key = q.tobytes()
        if key != self._memo_key or self._memo_q is None:
            if not math.isfinite(q @ q):
                nan, n = math.nan, self.num_joints
                return FrameState(
                    np.full((3, 3), nan), np.full(3, nan), np.full((6, n), nan), q.copy()
                )
            self._memo_q, self._memo_key = q.copy(), key  # a contiguous copy, for the kernel
            self._memo.clear()
        # By value: a port hands each controller its own copy of the same grasp.
        X = X_GF.GetAsMatrix4()
        grasp = X.tobytes()
        if (hit := self._memo.get(grasp)) is not None:
            return hit
        R_WF, p_WF, J_WF = chain_kernel.frame_kinematics(self._memo_q, *self._chain, X)
        state = FrameState(R_WF, p_WF, J_WF, self._memo_q)
        self._memo[grasp] = state
        return state

    def _read_chain(self, joints) -> tuple[np.ndarray, np.ndarray]:
        """The arm as `chain_kernel.frame_kinematics` takes it, (fixed transforms, axes),
        read from the plant at its default context (the other joints stay there); checked
        against the plant's own pose and Jacobian at random angles, on a context of its own
        (this one stays at the defaults, where the shoulder is taken)."""
        plant, ctx = self.plant, self.plant.CreateDefaultContext()
        fixed, axes, previous = [], [], self._world
        for joint in joints:
            if joint.num_velocities() != 1 or not hasattr(joint, "revolute_axis"):
                raise ModelError(f"arm joint {joint.name()!r} is not a revolute joint")
            X = plant.CalcRelativeTransform(ctx, previous, joint.frame_on_parent())
            fixed.append(X.GetAsMatrix4())
            axes.append(joint.revolute_axis())
            previous = joint.frame_on_child()
        fixed.append(plant.CalcRelativeTransform(ctx, previous, self._gripper).GetAsMatrix4())
        chain = (np.array(fixed), np.array(axes, dtype=float))
        X_GF = RigidTransform([0.05, -0.02, 0.1])  # a point off the gripper, as a held site
        rng, q_all = np.random.default_rng(1), plant.GetPositions(ctx)
        for q in rng.uniform(self.q_lo, self.q_hi, (5, self.num_joints)):
            q_all[self._q_at] = q
            plant.SetPositions(ctx, q_all)
            X_WF = self._gripper.CalcPoseInWorld(ctx).multiply(X_GF)
            J = plant.CalcJacobianSpatialVelocity(
                ctx, JacobianWrtVariable.kV, self._gripper, X_GF.translation(),
                self._world, self._world,
            )[:, self._v_at]  # fmt: skip
            R_WF, p_WF, J_WF = chain_kernel.frame_kinematics(q, *chain, X_GF.GetAsMatrix4())
            error = max(
                np.abs(R_WF - X_WF.rotation().matrix()).max(),
                np.abs(p_WF - X_WF.translation()).max(),
                np.abs(J_WF - J).max(),
            )
            if not error <= CHAIN_TOLERANCE:  # the joints are not one serial chain
                raise ModelError(
                    f"the {self.name} arm's joints do not form a serial chain to the gripper "
                    f"(the chain differs from the plant by {error:.2g})"
                )
        return chain

    def solve_ik(self, X_WG: RigidTransform, q_seed: np.ndarray, tol=(1e-3, 0.01), tries=6):
        """Arm angles [rad] that put the gripper frame at X_WG, near q_seed; None if none.

        Drake's InverseKinematics on the control plant, with the other joints held, a
        position tolerance `tol[0]` [m], an orientation tolerance `tol[1]` [rad] and a cost
        on the distance from q_seed, so the arm keeps its posture. The solver is local: it
        starts from q_seed, then from the neutral pose, then from seeded perturbations.
        """
        X_WG = _pose(X_WG, "the IK goal X_WG")
        q_seed = self.joints(q_seed, "the IK seed")
        if (
            not (isinstance(tol, tuple | list) and len(tol) == 2 and all(is_finite(t) for t in tol))
            or min(tol) <= 0
        ):
            raise ControllerError(f"IK tolerances are ([m], [rad]) > 0, not {tol!r}")
        if isinstance(tries, bool) or not isinstance(tries, int) or tries < 1:
            raise ControllerError(f"IK tries must be a positive integer, not {tries!r}")
        rng = np.random.default_rng(0)
        inside = np.clip(q_seed, self.q_lo + IK_LIMIT_MARGIN, self.q_hi - IK_LIMIT_MARGIN)
        neutral, n = np.array(self.arm.neutral), self.num_joints
        starts = [inside, neutral]
        starts += [neutral + rng.uniform(-0.6, 0.6, n) for _ in range(tries - 2)]
        # First stay on the current branch (cost towards q_seed from each start); only then
        # accept another (cost towards the start), which may swing the arm far.
        for cost_to in (inside, None):
            for start in starts:
                q = self._solve_ik_from(X_WG, start if cost_to is None else cost_to, start, tol)
                if q is not None:
                    return q
        return None

    def _solve_ik_from(self, X_WG, q_seed, start, tol):
        from pydrake.multibody.inverse_kinematics import InverseKinematics
        from pydrake.solvers import Solve

        ik = InverseKinematics(self.plant)
        p = X_WG.translation()
        ik.AddPositionConstraint(self._gripper, [0, 0, 0], self._world, p - tol[0], p + tol[0])
        ik.AddOrientationConstraint(
            self._gripper, RigidTransform().rotation(), self._world, X_WG.rotation(), tol[1]
        )
        q_vars = ik.q()
        q0 = self._q.copy()
        q0[self._q_index] = start
        others = np.setdiff1d(np.arange(len(q0)), self._q_index)
        prog = ik.prog()
        prog.AddBoundingBoxConstraint(q0[others], q0[others], q_vars[others])
        # Leave room at every limit, so the moves that follow (the grasp approach, a
        # composition) do not start pinned against one.
        lo, hi = self.q_lo + IK_LIMIT_MARGIN, self.q_hi - IK_LIMIT_MARGIN
        prog.AddBoundingBoxConstraint(lo, hi, q_vars[self._q_index])
        prog.AddQuadraticErrorCost(np.eye(len(self._q_index)), q_seed, q_vars[self._q_index])
        result = Solve(prog, q0)
        if not result.is_success():
            return None
        return result.GetSolution(q_vars)[self._q_index]
