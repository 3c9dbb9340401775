"""The control basis Φ: object-centric potential-field controllers (pure numpy).

Each controller drives one frame F of the held part (its connection site, say) toward a goal
by gradient descent on its potential φ. One update returns a :class:`TaskStep`: the task
Jacobian J of F (riding rigidly on the gripper), the task-space step dx the controller asks
for, φ, and whether its objective is met. The Drake LeafSystems in ``ccb.systems`` and the
kinematic walkouts both call these, so the maths is tested without a diagram.

Conventions: frame states are expressed in the world frame W; a spatial Jacobian has rows
[ω; v] (angular first, as Drake's ``CalcJacobianSpatialVelocity``), one column per arm joint.

Normalised potentials: Eq. 1 of the paper needs a composed potential φ_a that is comparable
across controllers, so each controller also reports φ̃ = (e / tol)², its natural error e
(metres, radians) over its tolerance, squared. φ̃ ≤ 1 exactly when the objective is met, and
φ_a = Σ φ̃ over the composition's controllers is dimensionless.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ccb.errors import ControllerError


@dataclass(frozen=True, slots=True)
class FrameState:
    """The controlled frame F at one instant: pose X_WF and spatial Jacobian, plus joints."""

    R_WF: np.ndarray  # (3, 3) rotation
    p_WF: np.ndarray  # (3,) position [m]
    J_WF: np.ndarray  # (6, n) spatial velocity Jacobian [ω; v] w.r.t. the arm joints
    q: np.ndarray  # (n,) arm joint angles [rad]


@dataclass(frozen=True, slots=True)
class TaskStep:
    """One controller update: its Jacobian, the step it asks for, and where it stands."""

    J: np.ndarray  # (m, n) task Jacobian
    dx: np.ndarray  # (m,) desired task-space step for this update
    phi: float  # the paper's potential φ
    normalized: float  # φ̃ = (error / tolerance)², dimensionless; ≤ 1 when met
    met: bool


@dataclass(frozen=True)
class Controller:
    """Base of the object-centric controllers; subclasses set `kind` and `step`.

    gain: fraction of the remaining error asked for per update, in (0, 1];
    max_step: cap on one update's task-space step, in the task's units.
    """

    tolerance: float
    gain: float = 0.25
    max_step: float = 0.02

    kind: ClassVar[str] = ""
    goal_type: ClassVar[str] = "pose"  # "pose" (a FrameGoal or 4x4) or "joint" (angles)
    goal_size: ClassVar[int] = 1  # entries of a joint goal

    def __post_init__(self):
        for name in ("tolerance", "gain", "max_step"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ControllerError(f"{self.kind} {name} must be positive, not {value!r}")
        if self.gain > 1:
            raise ControllerError(f"{self.kind} gain must be at most 1, not {self.gain!r}")

    def step(self, frame: FrameState, goal) -> TaskStep:
        """One update: the task (J, dx), potentials and met, at `frame` towards `goal`."""
        raise NotImplementedError


@dataclass(frozen=True)
class FrameGoal:
    """A goal pose X_WG for a frame controller, with the goal's symmetry about its z axis.

    angles: None, the exact orientation; a tuple of allowed rotations [deg] about z (a
    connection site's), the nearest of them at each update; (), any rotation about z, so only
    the z axes are aligned (a screwed connection: screwing turns the part about that axis).
    """

    X_WG: np.ndarray  # (4, 4)
    angles: tuple[float, ...] | None = None

    @staticmethod
    def of(goal) -> FrameGoal:
        """`goal` as a FrameGoal (a bare 4x4 pose means the exact orientation)."""
        return goal if isinstance(goal, FrameGoal) else FrameGoal(np.asarray(goal))

    @property
    def p(self) -> np.ndarray:
        """The goal position [m] in the world."""
        return self.X_WG[:3, 3]

    def nearest(self, R_WF: np.ndarray) -> np.ndarray:
        """The one goal pose (4x4) this goal allows that is nearest to orientation R_WF."""
        if self.angles is None:
            return self.X_WG
        return self._turned(self._yaw_of(R_WF) if not self.angles else self._nearest_angle(R_WF))

    def _yaw_of(self, R_WF: np.ndarray) -> float:
        """The yaw [rad] of R_WF about the goal's z axis: atan2 of R_GF's first column."""
        c0, c1 = (R_WF[:, 0] @ self.X_WG[:3, :2]).tolist()  # R_GF[0, 0], R_GF[1, 0]
        return math.atan2(c1, c0)

    def _nearest_angle(self, R_WF: np.ndarray) -> int:
        """The index of the first nearest allowed angle (as min() picks it)."""
        yaw = self._yaw_of(R_WF)
        best, error = 0, math.inf
        for i, a in enumerate(self._radians()):
            e = abs(math.remainder(yaw - a, 2 * math.pi))
            if e < error:
                best, error = i, e
        return best

    def _turned(self, which) -> np.ndarray:
        """X_WG turned about its z axis: by allowed angle number `which` (an int, cached,
        read-only; the allowed turns are fixed) or by a yaw [rad] (a float)."""
        if isinstance(which, float):
            return self._about_z(which)
        cache = self.__dict__.setdefault("_turned_poses", {})
        if (X := cache.get(which)) is None:
            X = cache[which] = self._about_z(self._radians()[which])
            X.flags.writeable = False
        return X

    def _nearest_rotation(self, R_WF: np.ndarray) -> np.ndarray:
        """The rotation (3x3, contiguous) of `nearest(R_WF)`, for a goal with allowed angles
        or an exact one."""
        key = -1 if self.angles is None else self._nearest_angle(R_WF)
        cache = self.__dict__.setdefault("_turned_rotations", {})
        if (R := cache.get(key)) is None:
            X = self.X_WG if key < 0 else self._turned(key)
            R = cache[key] = np.ascontiguousarray(X[:3, :3])
            R.flags.writeable = False
        return R

    def _radians(self) -> list[float]:
        if (r := self.__dict__.get("_rad")) is None:
            r = self.__dict__["_rad"] = [math.radians(a) for a in self.angles]
        return r

    def _about_z(self, yaw: float) -> np.ndarray:
        """X_WG turned by `yaw` [rad] about its z axis."""
        c, s = math.cos(yaw), math.sin(yaw)
        X = self.X_WG.copy()
        X[:3, :3] = X[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return X

    def rotation_task(self, R_WF: np.ndarray, J_w: np.ndarray):
        """(error ω [rad], its Jacobian rows) for aligning F with this goal."""
        R_WG = self.X_WG[:3, :3]
        if self.angles == ():
            z_f, z_g = R_WF[:, 2], R_WG[:, 2]
            (a0, a1, a2), (b0, b1, b2) = z_f.tolist(), z_g.tolist()
            axis = np.array([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0])  # z_f × z_g
            s, c = math.sqrt(axis @ axis), float(z_f @ z_g)
            angle = math.atan2(s, c)
            if s < 1e-12:
                w = np.zeros(3) if c > 0 else math.pi * R_WG[:, 0]
            else:
                w = angle / s * axis
            P = R_WG[:, :2].T  # only the two rotations that tilt z matter
            return P @ w, P @ J_w
        return rotation_error(R_WF, self._nearest_rotation(R_WF)), J_w


def _gain_step(e: np.ndarray, size: float, gain: float, cap: float) -> np.ndarray:
    """gain · e, shortened to length `cap` if longer; `size` is ‖e‖ (already known)."""
    return e * (cap / size if gain * size > cap else gain)


def rotation_error(R_WF: np.ndarray, R_WGoal: np.ndarray) -> np.ndarray:
    """Axis times angle [rad] of R_goal R⁻¹ in the world frame: the ω that aligns F."""
    R = R_WGoal @ R_WF.T
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R.tolist()
    cos = max(-1.0, min(1.0, (r00 + r11 + r22 - 1.0) / 2.0))
    angle = math.acos(cos)
    w = np.array([r21 - r12, r02 - r20, r10 - r01])
    if angle < 1e-9:
        return 0.5 * w
    if math.pi - angle < 1e-6:  # near π the skew part vanishes: take the axis from R + I
        k = int(np.argmax(np.diag(R)))
        axis = (R[:, k] + np.eye(3)[:, k]) / math.sqrt(2.0 * (1.0 + R[k, k]))
        return angle * axis
    return angle / (2.0 * math.sin(angle)) * w


@dataclass(frozen=True)
class PositionController(Controller):
    """φ_pos = ½‖p − p_goal‖²; drives F's origin [m] with the translational Jacobian."""

    tolerance: float = 0.005  # [m]
    max_step: float = 0.02  # [m] per update
    kind: ClassVar[str] = "pos"

    def step(self, frame: FrameState, goal) -> TaskStep:
        """Move the frame's origin towards the goal position: dx [m] along e, capped."""
        e = FrameGoal.of(goal).p - frame.p_WF
        dist = math.sqrt(float(e @ e))
        dx = _gain_step(e, dist, self.gain, self.max_step)
        n = (dist / self.tolerance) ** 2
        return TaskStep(frame.J_WF[3:], dx, 0.5 * dist * dist, n, dist <= self.tolerance)


@dataclass(frozen=True)
class RotationController(Controller):
    """φ_rot = 2 arccos(|q·q_goal|), commanded by q⁻¹q_goal as an angular step [rad]."""

    tolerance: float = 0.05  # [rad]
    max_step: float = 0.1  # [rad] per update
    kind: ClassVar[str] = "rot"

    def step(self, frame: FrameState, goal) -> TaskStep:
        """Turn the frame towards the goal orientation: dx [rad] along the angle-axis error."""
        w, J = FrameGoal.of(goal).rotation_task(frame.R_WF, frame.J_WF[:3])
        angle = math.sqrt(float(w @ w))  # = 2 arccos(|q·q_goal|)
        dx = _gain_step(w, angle, self.gain, self.max_step)
        n = (angle / self.tolerance) ** 2
        return TaskStep(J, dx, angle, n, angle <= self.tolerance)


@dataclass(frozen=True)
class PoseController(Controller):
    """φ_6Dpose = ½‖x − x_goal‖² over SE(3), x = (rotation vector [rad], position [m])."""

    tolerance: float = 0.005  # [m] on the position
    angle_tolerance: float = 0.05  # [rad] on the rotation
    max_step: float = 0.02  # [m] per update; the rotation is capped at max_angle_step
    max_angle_step: float = 0.1  # [rad] per update
    kind: ClassVar[str] = "pose"

    def step(self, frame: FrameState, goal) -> TaskStep:
        """Both: the 6D step [ω; v] towards the goal pose, each part capped."""
        goal = FrameGoal.of(goal)
        w, J_w = goal.rotation_task(frame.R_WF, frame.J_WF[:3])
        e = goal.p - frame.p_WF
        angle, dist = math.sqrt(float(w @ w)), math.sqrt(float(e @ e))
        dx = np.concatenate(
            [
                _gain_step(w, angle, self.gain, self.max_angle_step),
                _gain_step(e, dist, self.gain, self.max_step),
            ]
        )
        n = (dist / self.tolerance) ** 2 + (angle / self.angle_tolerance) ** 2
        met = dist <= self.tolerance and angle <= self.angle_tolerance
        J = np.vstack([J_w, frame.J_WF[3:]])
        return TaskStep(J, dx, 0.5 * (dist * dist + angle * angle), n, met)


@dataclass(frozen=True)
class ScrewController(Controller):
    """φ_screw = ½(q_wrist − q_goal)²: turns the wrist roll joint only [rad].

    The goal is the absolute wrist angle q_goal = q_init + θ, fixed when the action starts
    (:meth:`goal_from`); θ turns the other way when q_init + θ would pass a joint limit.
    """

    tolerance: float = 0.05  # [rad]
    max_step: float = 0.15  # [rad] per update
    theta: float = math.pi / 2  # [rad] the screwing angle
    joint: int = 6  # the wrist roll (w2) among the arm's joints s0..w2
    kind: ClassVar[str] = "screw"
    goal_type: ClassVar[str] = "joint"

    def step(self, frame: FrameState, goal) -> TaskStep:
        """Turn the wrist roll towards its goal angle [rad], capped at max_step."""
        e = float(goal) - float(frame.q[self.joint])
        J = np.zeros((1, frame.q.shape[0]))
        J[0, self.joint] = 1.0
        ask = self.gain * e  # a NaN or infinite error stays non-finite: the composer's fault
        dx = np.array([max(-self.max_step, min(self.max_step, ask)) if math.isfinite(ask) else ask])
        n = (e / self.tolerance) ** 2
        return TaskStep(J, dx, 0.5 * e * e, n, abs(e) <= self.tolerance)

    def goal_from(self, q_init: float, q_lo: float, q_hi: float) -> float:
        """q_init + θ [rad], or q_init − θ when that one stays within [q_lo, q_hi]."""
        for goal in (q_init + self.theta, q_init - self.theta):
            if q_lo <= goal <= q_hi:
                return goal
        raise ControllerError(f"a screw by {self.theta:.3f} rad does not fit the wrist's limits")


@dataclass(frozen=True)
class JointController(Controller):
    """φ_q = ½‖q − q_goal‖²: drives every arm joint to a configuration [rad].

    Not one of the paper's Φ: the supervisor's moves use it to reach an IK solution of the
    move's pose, a straight line in joint space that avoids the pose controller's local
    minima on the way to a grasp.
    """

    tolerance: float = 0.002  # [rad] on the largest joint error (~2 mm at the gripper)
    max_step: float = 0.1  # [rad] per update, on the largest joint
    kind: ClassVar[str] = "joint"
    goal_type: ClassVar[str] = "joint"
    goal_size: ClassVar[int] = 7

    def step(self, frame: FrameState, goal) -> TaskStep:
        """Move every joint towards the goal configuration [rad], the largest step capped."""
        e = np.asarray(goal, dtype=float) - frame.q
        worst = float(np.abs(e).max())
        dx = self.gain * e
        if self.gain * worst > self.max_step:
            dx *= self.max_step / (self.gain * worst)
        n = (worst / self.tolerance) ** 2
        return TaskStep(np.eye(len(e)), dx, 0.5 * float(e @ e), n, worst <= self.tolerance)


CONTROLLER_KINDS: dict[str, type[Controller]] = {}


def register_controller(cls: type[Controller]) -> type[Controller]:
    """Make a Controller subclass available by its `kind` (usable as a class decorator)."""
    if not (isinstance(cls, type) and issubclass(cls, Controller) and cls.kind):
        raise ControllerError(f"{cls!r} is not a Controller subclass with a `kind`")
    CONTROLLER_KINDS[cls.kind] = cls
    return cls


for _cls in (
    PoseController,
    PositionController,
    RotationController,
    ScrewController,
    JointController,
):
    register_controller(_cls)


def controllers_from_basis(basis, names) -> dict[str, Controller]:
    """The basis's controllers `names`, built from their kinds, tolerances and parameters."""
    out = {}
    for name in names:
        spec = basis.controller(name)
        out[name] = make_controller(spec.kind, tolerance=spec.tolerance, **dict(spec.params))
    return out


def make_controller(kind: str, **params) -> Controller:
    """A controller of a registered kind, with its parameters (tolerance, gain, ...)."""
    try:
        cls = CONTROLLER_KINDS[kind]
    except KeyError:
        known = ", ".join(sorted(CONTROLLER_KINDS))
        raise ControllerError(f"unknown controller kind {kind!r}; known kinds: {known}") from None
    try:
        return cls(**params)
    except TypeError as e:
        raise ControllerError(f"bad parameters for controller {kind!r}: {e}") from None
