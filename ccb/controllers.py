"""The control basis Φ: object-centric potential-field controllers.

Each controller drives one frame F of the held part (its connection site, say) toward a goal
by gradient descent on its potential φ. One update returns a :class:`TaskStep`: the task
Jacobian J of F (riding rigidly on the gripper), the task-space step dx the controller asks
for, φ, and whether its objective is met. The Drake LeafSystems in ``ccb.systems`` and the
walkouts both call these, so the maths is tested without a diagram.

The built-in controllers' steps are compiled (``ccb.task_kernel``, named by their `kernel`),
so that a walkout can run a whole composition update as one call; the classes here document
the maths and pack their parameters and goals. A user's controller subclasses `Controller`
and implements `step` in Python (its `kernel` stays None).

Conventions: frame states are expressed in the world frame W; a spatial Jacobian has rows
[ω; v] (angular first, as Drake's ``CalcJacobianSpatialVelocity``), one column per arm joint.

Normalised potentials: Eq. 1 of the paper needs a composed potential φ_a that is comparable
across controllers, so each controller also reports φ̃ = (e / tol)², its natural error e
(metres, radians) over its tolerance, squared. φ̃ ≤ 1 exactly when the objective is met, and
φ_a = Σ φ̃ over the composition's controllers is dimensionless.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ccb import task_kernel
from ccb.checks import is_finite, is_real
from ccb.errors import ControllerError


@dataclass(frozen=True, slots=True)
class Witnesses:
    """Signed distances of the arm's moving bodies to obstacles, one entry a geometry pair
    within the query's reach, with their gradients (``ccb.systems.clearance`` computes them).

    d: (k,) signed distances [m] (negative: penetration); rows: (k, n), row i = ∂d_i/∂q
    [m/rad] = n̂ᵢᵀ J_v at the moving witness point, n̂ᵢ the unit normal along which d_i grows.
    k may be 0 (rows of shape (0, n)). NaN or infinity is kept: a controller passes it on as
    a fault, which the composer turns into no step.
    """

    d: np.ndarray
    rows: np.ndarray

    def __post_init__(self):
        d = np.atleast_1d(_array(self.d, "witness distances"))
        rows = _array(self.rows, "witness rows")
        if d.ndim != 1 or rows.ndim != 2 or rows.shape[0] != d.shape[0] or not rows.shape[1]:
            raise ControllerError(
                f"witnesses need distances (k,) and rows (k, n), not {d.shape} and {rows.shape}"
            )
        object.__setattr__(self, "d", d)
        object.__setattr__(self, "rows", rows)


@dataclass(frozen=True, slots=True)
class FrameState:
    """The controlled frame F at one instant: pose X_WF and spatial Jacobian, plus joints,
    and the signed-distance witnesses when a controller needs them (`clearance`)."""

    R_WF: np.ndarray  # (3, 3) rotation
    p_WF: np.ndarray  # (3,) position [m]
    J_WF: np.ndarray  # (6, n) spatial velocity Jacobian [ω; v] w.r.t. the arm joints
    q: np.ndarray  # (n,) arm joint angles [rad]
    witnesses: Witnesses | None = None  # at q; None where no controller reads them


@dataclass(frozen=True, slots=True)
class TaskStep:
    """One controller update: its Jacobian, the step it asks for, and where it stands."""

    J: np.ndarray  # (m, n) task Jacobian
    dx: np.ndarray  # (m,) desired task-space step for this update
    phi: float  # the paper's potential φ
    normalized: float  # φ̃ = (error / tolerance)², dimensionless; ≤ 1 when met
    met: bool


class TaskStepError(ControllerError, TypeError):
    """A controller's `step` returned something other than a TaskStep of the arm's shape:
    a bug in the controller, which ends a walkout run rather than counting as a failed
    walkout (`ccb.diagrams.walkout.is_walkout_fault`), yet still a typed ControllerError."""


def check_task_steps(steps, n: int) -> None:
    """Raise TaskStepError unless every one of `steps` is a TaskStep with J of shape (m, n),
    dx of shape (m,), m >= 1, and a real `normalized` (NaN or infinity is a fault, allowed)."""
    for k, t in enumerate(steps):
        if not isinstance(t, TaskStep):
            raise TaskStepError(
                f"a composer composes one TaskStep or more, in priority order; step {k} is "
                f"{type(t).__name__}"
            )
        J, dx = np.shape(t.J), np.shape(t.dx)
        if len(J) != 2 or J[1] != n:
            got = J[1] if len(J) == 2 else f"shape {J}"
            raise TaskStepError(f"the tasks' Jacobians need the arm's {n} columns, not {got}")
        if not J[0] or dx != (J[0],):
            raise TaskStepError(f"task {k} needs dx of shape ({J[0]},) for its J, not {dx}")
        if not is_real(t.normalized):
            raise TaskStepError(f"task {k}'s normalized φ̃ is a number, not {t.normalized!r}")


def _positive(who: str, name: str, value) -> float:
    """`value` as a positive finite float, or a ControllerError naming `who`'s `name`."""
    if not (is_finite(value) and value > 0):
        raise ControllerError(f"{who} {name} must be a positive number, not {value!r}")
    return float(value)


def _array(value, what: str) -> np.ndarray:
    """`value` as a contiguous float array, or a ControllerError naming `what`."""
    try:
        return np.ascontiguousarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ControllerError(f"{what} must be numbers, not {value!r}") from None


@dataclass(frozen=True)
class Controller:
    """Base of the object-centric controllers; subclasses set `kind` and `step`.

    tolerance: the error at which the objective is met, in the task's units, > 0;
    gain: fraction of the remaining error asked for per update, in (0, 1];
    max_step: cap on one update's task-space step, in the task's units, > 0.

    Construction checks these and the kind's own `positive` parameters (finite numbers
    above 0, stored as floats), so a bad parameter fails where the controller is made
    (for a basis: when it loads), never as a division by zero inside a walkout.
    """

    tolerance: float
    gain: float = 0.25
    max_step: float = 0.02

    kind: ClassVar[str] = ""
    goal_type: ClassVar[str] = "pose"  # "pose" (a FrameGoal or 4x4) or "joint" (angles)
    goal_size: ClassVar[int] = 1  # entries of a joint goal
    kernel: ClassVar[int | None] = None  # its compiled task's kind in ccb.task_kernel
    positive: ClassVar[tuple[str, ...]] = ()  # the kind's own parameters that must be > 0
    # Whether `step` reads `FrameState.witnesses` (signed distances): a diagram then feeds
    # its ControllerSystem a `witnesses` input (`ccb.systems.clearance.WitnessSystem`).
    needs_witnesses: ClassVar[bool] = False

    def __post_init__(self):
        who = self.kind or type(self).__name__
        for name in ("tolerance", "gain", "max_step", *self.positive):
            object.__setattr__(self, name, _positive(who, name, getattr(self, name)))
        if self.gain > 1:
            raise ControllerError(f"{who} gain must be at most 1, not {self.gain!r}")

    @property
    def compiled(self) -> bool:
        """Whether its step is its compiled task: a built-in kind whose `step` no subclass
        overrides (only then can a composition update run it inside the kernel)."""
        return self.kernel is not None and type(self).step is Controller.step

    def step(self, frame: FrameState, goal) -> TaskStep:
        """One update: the task (J, dx), potentials and met, at `frame` towards `goal`."""
        if self.kernel is None:
            raise NotImplementedError(f"controller {self.kind!r} implements no step")
        if not isinstance(frame, FrameState):
            raise ControllerError(f"a controller steps from a FrameState, not {frame!r}")
        q = _array(frame.q, "a frame state's q")
        R, p, J_WF = (_array(a, "a frame state") for a in (frame.R_WF, frame.p_WF, frame.J_WF))
        n = len(q) if q.ndim == 1 else -1
        if q.shape != (n,) or R.shape != (3, 3) or p.shape != (3,) or J_WF.shape != (6, n):
            raise ControllerError(
                f"a frame state needs R (3, 3), p (3,), J (6, n) and q (n,), got {R.shape}, "
                f"{p.shape}, {J_WF.shape} and {q.shape}"
            )
        goal = self.packed_goal(goal, n)
        m = task_kernel.rows(self.kernel, goal, n)
        J, dx = np.empty((m, n)), np.empty(m)
        phi, normalized, met = task_kernel.task(
            self.kernel, R, p, J_WF, q, goal, self.kernel_params(), J, dx
        )
        return TaskStep(J, dx, phi, normalized, met)

    def goal(self, request: GoalRequest):
        """This controller's goal for one action instance: for a frame controller the target
        site's pose (`request.site`, with its allowed angles); for a joint controller the
        angles [rad] of its joint(s) in `request.q_goal` (the arm at the goal, when known),
        else their angles in `request.q_start` (hold). The one way goals are made: the
        supervisor, the walkouts and `ccb compose` all ask each controller."""
        if self.goal_type != "joint":
            return request.site
        self._check_joints(len(request.q_start))
        q = request.q_start if request.q_goal is None else request.q_goal
        joints = getattr(self, "joint", None)
        return float(q[joints]) if joints is not None else np.array(q, dtype=float)

    def start_for(self, goal: float, q_lo: float, q_hi: float) -> float:
        """A joint controller's start angle [rad] from which the goal `goal(...)` sets at
        the start is `goal` (within [q_lo, q_hi]): `goal` itself, but for a controller whose
        goal is relative to its start (screw)."""
        return goal

    def kernel_params(self) -> np.ndarray:
        """This controller's parameters as its compiled task reads them (read-only)."""
        if (params := self.__dict__.get("_params")) is None:
            params = np.array([self.tolerance, self.gain, self.max_step, *self._extra_params()])
            params.flags.writeable = False
            object.__setattr__(self, "_params", params)
        return params

    def _extra_params(self) -> tuple[float, ...]:
        return ()

    def goal_length(self, n: int) -> int:
        """The entries of a joint goal for an arm of n joints: `goal_size`, or n for a
        controller of every joint (J = I)."""
        return n if self.kernel == task_kernel.JOINT else self.goal_size

    def packed_goal(self, goal, n: int) -> np.ndarray:
        """`goal` as the compiled task reads it, for n arm joints: a frame goal packed
        (`FrameGoal.packed`), a joint goal as a vector of its `goal_size` angles [rad].
        A NaN or infinite goal is packed as it is (the composer's fault, no step); a goal
        of the wrong shape or type is a ControllerError."""
        self._check_joints(n)
        if self.goal_type != "joint":
            return FrameGoal.of(goal).packed
        size = self.goal_length(n)
        packed = np.atleast_1d(_array(goal, f"a {self.kind} goal")).ravel()
        if packed.shape != (size,):
            raise ControllerError(
                f"a {self.kind} goal holds {size} joint angle(s), not {packed.shape[0]}"
            )
        return packed

    def _check_joints(self, n: int) -> None:
        """Raise ControllerError unless this controller can drive an arm of n joints."""


@dataclass(frozen=True)
class GoalRequest:
    """What one action instance asks of every controller of its composition
    (`Controller.goal`): the target site's pose with the connection's allowed angles, the
    arm's start and limits [rad], and the arm at the goal when it is known (a walkout's
    sampled s'; None in execution, where only the site is known)."""

    site: FrameGoal
    q_start: np.ndarray  # [rad]
    q_lo: np.ndarray  # [rad]
    q_hi: np.ndarray  # [rad]
    q_goal: np.ndarray | None = None  # [rad]
    # The arm's inverse kinematics, (X_WF 4x4 of the held site, q_seed [rad]) -> q [rad] or
    # None, from whoever knows the arm (a walkout, the supervisor): for goals that are arm
    # configurations of a site pose (`ReadyController`). None: no such goal can be made.
    ik: Callable[[np.ndarray, np.ndarray], np.ndarray | None] | None = None

    def __post_init__(self):
        """Each array as float, or a ControllerError: the site a FrameGoal, the arm's
        angles and limits finite vectors of one length."""
        if not isinstance(self.site, FrameGoal):
            raise ControllerError(f"a goal request's site is a FrameGoal, not {self.site!r}")
        n = None
        if self.ik is not None and not callable(self.ik):
            raise ControllerError(f"a goal request's ik is a function, not {self.ik!r}")
        for name in ("q_start", "q_lo", "q_hi", "q_goal"):
            value = getattr(self, name)
            if value is None and name == "q_goal":
                continue
            q = _array(value, f"a goal request's {name}")
            if q.ndim != 1 or q.size == 0 or (n is not None and q.size != n):
                raise ControllerError(
                    f"a goal request's {name} must be one angle per arm joint [rad], "
                    f"not of shape {q.shape}"
                )
            if not np.all(np.isfinite(q)):
                raise ControllerError(f"a goal request's {name} must be finite, not {q}")
            n = q.size
            object.__setattr__(self, name, q)


def goals_for(controllers: Mapping[str, Controller], request: GoalRequest) -> dict:
    """Each controller's goal for `request` (name -> a FrameGoal, or joint angles [rad])."""
    if not isinstance(controllers, Mapping):
        raise ControllerError(
            f"goals_for takes a mapping of names to controllers, not a {type(controllers).__name__}"
        )
    return {name: c.goal(request) for name, c in controllers.items()}


@dataclass(frozen=True)
class FrameGoal:
    """A goal pose X_WG for a frame controller, with the goal's symmetry about its z axis.

    angles: None, the exact orientation; a tuple of allowed rotations [deg] about z (a
    connection site's), the nearest of them at each update; (), any rotation about z, so only
    the z axes are aligned (a screwed connection: screwing turns the part about that axis).
    """

    X_WG: np.ndarray  # (4, 4)
    angles: tuple[float, ...] | None = None

    def __post_init__(self):
        """X_WG as a (4, 4) float array (NaN or infinity stays: the composer's fault) and
        the angles as a tuple of finite numbers [deg], or a ControllerError."""
        X = self.X_WG
        X = _array(X.GetAsMatrix4() if hasattr(X, "GetAsMatrix4") else X, "a goal pose")
        if X.shape != (4, 4):
            raise ControllerError(f"a goal pose is a 4x4 matrix, not of shape {X.shape}")
        object.__setattr__(self, "X_WG", X)
        if self.angles is not None:
            angles = self.angles
            if isinstance(angles, str) or not all(map(is_finite, _iterable(angles))):
                raise ControllerError(
                    f"a goal's angles are None or a list of finite degrees, not {angles!r}"
                )
            object.__setattr__(self, "angles", tuple(float(a) for a in angles))

    @property
    def packed(self) -> np.ndarray:
        """This goal as a compiled task reads it (read-only; ``ccb.task_kernel``): X_WG
        row-major, its symmetry, then the allowed yaws [rad]."""
        if (packed := self.__dict__.get("_packed")) is None:
            X = self.X_WG
            if self.angles is None:
                symmetry, yaws = task_kernel.EXACT, []
            elif not self.angles:
                symmetry, yaws = task_kernel.ANY_YAW, []
            else:
                symmetry, yaws = task_kernel.YAWS, self._radians()
            packed = np.concatenate([X.ravel(), [symmetry], yaws])
            packed.flags.writeable = False
            self.__dict__["_packed"] = packed
        return packed

    @staticmethod
    def of(goal) -> FrameGoal:
        """`goal` as a FrameGoal (a bare 4x4 pose means the exact orientation)."""
        return goal if isinstance(goal, FrameGoal) else FrameGoal(goal)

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


def _iterable(value) -> tuple:
    try:
        return tuple(value)
    except TypeError:
        return (None,)  # not a list: rejected by the caller


def rotation_error(R_WF: np.ndarray, R_WGoal: np.ndarray) -> np.ndarray:
    """Axis times angle [rad] of R_goal R⁻¹ in the world frame: the ω that aligns F (near π,
    the axis from R + I, where the skew part vanishes)."""
    R, R_goal = _array(R_WF, "a rotation"), _array(R_WGoal, "a rotation")
    if R.shape != (3, 3) or R_goal.shape != (3, 3):
        raise ControllerError(f"rotations are 3x3, not of shapes {R.shape} and {R_goal.shape}")
    w = np.empty(3)
    task_kernel.rotation_error(R, R_goal, w)
    return w


@dataclass(frozen=True)
class PositionController(Controller):
    """φ_pos = ½‖p − p_goal‖²; drives F's origin [m] with the translational Jacobian.

    Step: dx = gain · e along e = p_goal − p [m], shortened to max_step; met when ‖e‖ ≤
    tolerance.
    """

    tolerance: float = 0.005  # [m]
    max_step: float = 0.02  # [m] per update
    kind: ClassVar[str] = "pos"
    kernel: ClassVar[int] = task_kernel.POSITION


@dataclass(frozen=True)
class RotationController(Controller):
    """φ_rot = 2 arccos(|q·q_goal|), commanded by q⁻¹q_goal as an angular step [rad].

    Step: dx = gain · ω along the angle-axis error ω (`rotation_error`) to the goal's nearest
    allowed orientation, shortened to max_step, with the angular Jacobian rows. A goal that
    allows any yaw (`FrameGoal` angles ()) aligns the z axes only: ω projected on the goal's
    x and y axes, two rows. Met when the angle ‖ω‖ ≤ tolerance.
    """

    tolerance: float = 0.05  # [rad]
    max_step: float = 0.1  # [rad] per update
    kind: ClassVar[str] = "rot"
    kernel: ClassVar[int] = task_kernel.ROTATION


@dataclass(frozen=True)
class PoseController(Controller):
    """φ_6Dpose = ½‖x − x_goal‖² over SE(3), x = (rotation vector [rad], position [m]).

    Step: [ω; v], the rotation controller's rows over the position controller's, each part
    capped at its own max step; met when both are within their tolerances.
    """

    tolerance: float = 0.005  # [m] on the position
    angle_tolerance: float = 0.05  # [rad] on the rotation
    max_step: float = 0.02  # [m] per update; the rotation is capped at max_angle_step
    max_angle_step: float = 0.1  # [rad] per update
    kind: ClassVar[str] = "pose"
    kernel: ClassVar[int] = task_kernel.POSE
    positive: ClassVar[tuple[str, ...]] = ("angle_tolerance", "max_angle_step")

    def _extra_params(self) -> tuple[float, ...]:
        return (self.angle_tolerance, self.max_angle_step)


@dataclass(frozen=True)
class ScrewController(Controller):
    """φ_screw = ½(q_wrist − q_goal)²: turns the wrist roll joint only [rad].

    Step: gain · e on that joint, e = q_goal − q_wrist, clamped to ±max_step (a non-finite
    error stays non-finite: the composer's fault); met when |e| ≤ tolerance.

    The goal is the absolute wrist angle q_goal = q_init + θ, fixed when the action starts
    (:meth:`goal`, by :meth:`goal_from`); θ turns the other way when q_init + θ would pass a
    joint limit. A walkout that knows the arm at the goal uses its wrist angle instead.
    """

    tolerance: float = 0.05  # [rad]
    max_step: float = 0.15  # [rad] per update
    theta: float = math.pi / 2  # [rad] the screwing angle
    joint: int = 6  # the wrist roll (w2) among the arm's joints s0..w2
    kind: ClassVar[str] = "screw"
    goal_type: ClassVar[str] = "joint"
    kernel: ClassVar[int] = task_kernel.SCREW
    positive: ClassVar[tuple[str, ...]] = ("theta",)

    def __post_init__(self):
        super().__post_init__()
        if self.theta >= 2 * math.pi:
            raise ControllerError(f"screw theta must be less than a full turn, not {self.theta!r}")
        joint = self.joint
        if not (isinstance(joint, numbers.Integral) and not isinstance(joint, bool | np.bool_)):
            raise ControllerError(f"screw joint must be an arm joint 0..6, not {joint!r}")
        if not 0 <= joint < 7:
            raise ControllerError(f"screw joint must be an arm joint 0..6, not {joint!r}")
        object.__setattr__(self, "joint", int(joint))

    def _extra_params(self) -> tuple[float, ...]:
        return (float(self.joint),)

    def _check_joints(self, n: int) -> None:
        if self.joint >= n:
            raise ControllerError(f"screw joint {self.joint} is not one of the arm's {n} joints")

    def goal(self, request: GoalRequest) -> float:
        """The wrist angle of `request.q_goal` when known, else `goal_from` the start."""
        self._check_joints(len(request.q_start))
        if request.q_goal is not None:
            return float(request.q_goal[self.joint])
        j = self.joint
        return self.goal_from(
            float(request.q_start[j]), float(request.q_lo[j]), float(request.q_hi[j])
        )

    def start_for(self, goal: float, q_lo: float, q_hi: float) -> float:
        """θ before `goal` [rad], or θ after when that one passes q_lo: the start from which
        a screw by θ ends at `goal`."""
        return goal - self.theta if goal - self.theta >= q_lo else goal + self.theta

    def goal_from(self, q_init: float, q_lo: float, q_hi: float) -> float:
        """q_init + θ [rad], or q_init − θ when that one stays within [q_lo, q_hi]."""
        angles = (q_init, q_lo, q_hi)
        if not all(map(is_finite, angles)):
            raise ControllerError(f"a screw goal needs finite angles [rad], not {angles!r}")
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

    Step: gain · e on every joint, e = q_goal − q, scaled down so that the largest is at most
    max_step; J = I; met when the largest |e| ≤ tolerance.
    """

    tolerance: float = 0.002  # [rad] on the largest joint error (~2 mm at the gripper)
    max_step: float = 0.1  # [rad] per update, on the largest joint
    kind: ClassVar[str] = "joint"
    goal_type: ClassVar[str] = "joint"
    goal_size: ClassVar[int] = 0  # every arm joint: `goal_length(n)`
    kernel: ClassVar[int] = task_kernel.JOINT


@dataclass(frozen=True)
class ReadyController(JointController):
    """φ_ready = ½‖q − q_ready‖²: backs the arm off to its action's ready configuration [rad].

    The escape of a connect that stalls (bad progress) in a local minimum or at a joint
    limit: q_ready puts the held site `distance` [m] above its goal along the goal's z axis
    (where the temporal graph's `move ready` puts it before composing), by the arm's IK
    seeded at the arm's angles when the escape starts (`GoalRequest.ik`), so the move is
    short and stays on the arm's IK branch. From there the connect is retried. Its step is
    the joint controller's: a straight line in joint space, the largest joint step capped.
    """

    tolerance: float = 0.01  # [rad] on the largest joint error
    distance: float = 0.05  # [m] the held site above its goal
    kind: ClassVar[str] = "ready"
    positive: ClassVar[tuple[str, ...]] = ("distance",)

    def goal(self, request: GoalRequest) -> np.ndarray:
        """q_ready [rad]: IK of the site's goal pose raised by `distance` along its z axis,
        seeded at `request.q_start`. ControllerError without an IK or when it finds none."""
        if request.ik is None:
            raise ControllerError("a ready goal needs the arm's IK in its goal request")
        X = np.array(request.site.X_WG, dtype=float)
        X[:3, 3] += self.distance * X[:3, 2]  # along the goal's own z axis
        q = request.ik(X, request.q_start)
        if q is None:
            raise ControllerError("no IK solution reaches the ready pose above the goal")
        return np.clip(np.asarray(q, dtype=float), request.q_lo, request.q_hi)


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
    ReadyController,
):
    register_controller(_cls)


def controllers_from_basis(basis, names) -> dict[str, Controller]:
    """The basis's controllers `names`, built from their kinds, tolerances and parameters."""
    out = {}
    for name in names:
        out[name] = controller_from_spec(basis.controller(name))
    return out


def controller_from_spec(spec) -> Controller:
    """The controller of a basis's ControllerSpec: its kind, tolerance and params."""
    if "tolerance" in spec.params:
        raise ControllerError(
            f"the params of controller {spec.name!r} repeat its tolerance; give it once"
        )
    return make_controller(spec.kind, tolerance=spec.tolerance, **dict(spec.params))


def make_controller(kind: str, /, **params) -> Controller:
    """A controller of a registered kind, with its parameters (tolerance, gain, ...)."""
    try:
        cls = CONTROLLER_KINDS[kind]
    except (KeyError, TypeError):
        known = ", ".join(sorted(CONTROLLER_KINDS))
        raise ControllerError(
            f"unknown controller kind {kind!r}; known kinds: {known} (a kind must be registered "
            "at the top level of a module that worker processes import, or run with workers=1)"
        ) from None
    try:
        return cls(**params)
    except TypeError as e:
        takes = [f.name for f in dataclasses.fields(cls) if f.init]
        if unknown := [name for name in params if name not in takes]:
            raise ControllerError(
                f"controller kind {kind!r} has no parameter {unknown[0]!r}; it takes "
                f"{', '.join(takes)}"
            ) from None
        raise ControllerError(f"bad parameters for controller {kind!r}: {e}") from None


# The kinds defined in modules of their own register themselves there; imported last, as
# they build on this module.
from ccb import clearance  # noqa: E402, F401
