"""The connection check of the IKEA furniture assembly environment, in numpy.

Two connection sites connect when their frames nearly coincide: our convention is that
connected sites have the same origin, the same z ("up") axis, the connection axis, and y
("forward") axes equal up to one allowed rotation about z. As in the IKEA environment, a pair
passes when

- the distance ‖p1 − p2‖ < P, cos(z1, z2) > U, cos(y1 rotated by some allowed angle, y2) > F
  (always true for an empty list of angles: any rotation), and both |z1 · e| and |z2 · e| ≥ R,
  e the unit offset between the sites (the sites approach along their axis); or
- the distance < P/2, with the same angle tests and no projection test.

The projection test is ``≥ R`` (IKEA: ``> R``) so that R = 0 switches it off exactly.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from ccb.errors import ExecutionError, ScenarioError

_ORTHONORMAL_TOL = 1e-6


@dataclass(frozen=True)
class ConnectionTolerances:
    """Thresholds of the connection check (the IKEA environment's ``alignment_*`` settings).

    P: [m] the sites' distance must be below P (below P/2 skips the projection test);
    U: cosine the up (z) axes must exceed (0.995 ↔ 5.7°, 0.99 ↔ 8.1°, 0.9 ↔ 25.8°);
    F: cosine the forward (y) axes must exceed after the best allowed rotation about up;
    R: least |cosine| between each up axis and the offset between the sites (0: no test).
    """

    P: float  # [m]
    U: float  # cosine, in [-1, 1]
    F: float  # cosine, in [-1, 1]
    R: float  # |cosine|, in [0, 1]

    def __post_init__(self):
        values = (self.P, self.U, self.F, self.R)
        if not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
            raise ScenarioError(f"connection tolerances must be finite numbers, not {values}")
        if self.P <= 0 or not (-1 <= self.U <= 1 and -1 <= self.F <= 1 and 0 <= self.R <= 1):
            raise ScenarioError(
                f"connection tolerances {values} are out of range: "
                "P > 0 [m], U and F in [-1, 1], R in [0, 1]"
            )

    @property
    def up_angle(self) -> float:
        """[rad] the largest angle between the up axes that passes."""
        return math.acos(self.U)

    @property
    def forward_angle(self) -> float:
        """[rad] the largest angle between the forward axes that passes."""
        return math.acos(self.F)


DEFAULT = ConnectionTolerances(P=0.1, U=0.9, F=0.9, R=0.3)  # the IKEA environment's default
BAXTER = ConnectionTolerances(P=0.15, U=0.8, F=0.8, R=0.2)  # its Baxter setting
STRICT = ConnectionTolerances(P=0.02, U=0.99, F=0.99, R=0.0)  # its strict (Sawyer) setting
# Ours: twice the controllers' convergence tolerances (pos 5 mm, rot 0.05 rad), so a converged
# composition always connects, and 10 mm / 5.7° at most: stricter than STRICT in every number.
CCB = ConnectionTolerances(P=0.01, U=0.995, F=0.995, R=0.0)
PRESETS = {"default": DEFAULT, "baxter": BAXTER, "strict": STRICT, "ccb": CCB}


@dataclass(frozen=True)
class ConnectionCheck:
    """The outcome of :func:`check_connection`; truthy when it passed.

    reason: the first failed test, in words ("" when passed).
    """

    passed: bool
    distance: float  # [m] between the site origins
    up_angle: float  # [rad] between the z axes
    forward_angle: float  # [rad] between the y axes after the best allowed rotation about z
    projection: float  # min |cos| between an up axis and the offset; 0 when the sites coincide
    reason: str

    def __bool__(self) -> bool:
        return self.passed


def check_connection(
    X_W1, X_W2, angles: Iterable[float] = (), tol: ConnectionTolerances = CCB
) -> ConnectionCheck:
    """Whether site 2 (pose X_W2, 4x4) is connected to site 1 (X_W1) within ``tol``.

    angles: [deg] the allowed rotations of site 2 about site 1's z axis, X_W2 ≈ X_W1 Rz(a)
    (as in the site name); empty means any rotation. Raises ExecutionError on poses that are
    not finite rigid transforms (a diverged simulation, say) or on non-finite angles.
    """
    R1, p1 = _pose(X_W1, "X_W1")
    R2, p2 = _pose(X_W2, "X_W2")
    angles = _angles(angles)
    up1, up2, fwd1, fwd2 = R1[:, 2], R2[:, 2], R1[:, 1], R2[:, 1]

    offset = p2 - p1
    distance = float(np.linalg.norm(offset))
    cos_up = float(np.clip(up1 @ up2, -1.0, 1.0))
    if angles:
        side1 = np.cross(up1, fwd1)  # fwd1 rotated by +90° about up1
        cos_fwd = max(
            float((math.cos(a) * fwd1 + math.sin(a) * side1) @ fwd2) for a in np.radians(angles)
        )
    else:  # the best rotation about up1 leaves only fwd2's tilt out of the plane ⟂ up1
        cos_fwd = math.sqrt(max(0.0, 1.0 - float(up1 @ fwd2) ** 2))
    cos_fwd = min(1.0, cos_fwd)
    projection = (
        min(abs(float(up1 @ offset)), abs(float(up2 @ offset))) / distance if distance else 0.0
    )

    up_ok, fwd_ok = cos_up > tol.U, (not angles) or cos_fwd > tol.F
    near = distance < tol.P / 2
    passed = up_ok and fwd_ok and (near or (distance < tol.P and projection >= tol.R))
    if passed:
        reason = ""
    elif distance >= tol.P:
        reason = f"sites {_mm(distance)} apart (limit {_mm(tol.P)})"
    elif not up_ok:
        reason = f"up axes {_deg(math.acos(cos_up))} apart (limit {_deg(tol.up_angle)})"
    elif not fwd_ok:
        allowed = ", ".join(f"{a:g}" for a in angles)
        reason = (
            f"forward axes {_deg(math.acos(cos_fwd))} apart after the best allowed rotation "
            f"({allowed} deg) (limit {_deg(tol.forward_angle)})"
        )
    else:
        reason = (
            f"sites {_mm(distance)} apart (beyond {_mm(tol.P / 2)}) with an offset "
            f"{_deg(math.acos(projection))} off their up axes (|projection| {projection:.2f}, "
            f"limit {tol.R:g})"
        )
    return ConnectionCheck(
        passed, distance, math.acos(cos_up), math.acos(cos_fwd), projection, reason
    )


def _pose(X, name: str) -> tuple[np.ndarray, np.ndarray]:
    if hasattr(X, "GetAsMatrix4"):  # a pydrake RigidTransform
        X = X.GetAsMatrix4()
    try:
        X = np.asarray(X, dtype=float)
    except (TypeError, ValueError):
        raise ExecutionError(f"the site pose {name} is not a 4x4 matrix of numbers") from None
    if X.shape != (4, 4):
        raise ExecutionError(f"the site pose {name} must be a 4x4 matrix, not shape {X.shape}")
    if not np.isfinite(X).all():
        raise ExecutionError(f"the site pose {name} is not finite: {X.tolist()}")
    R = X[:3, :3]
    if (
        not np.allclose(R.T @ R, np.eye(3), atol=_ORTHONORMAL_TOL)
        or np.linalg.det(R) <= 0
        or not np.allclose(X[3], [0, 0, 0, 1])
    ):
        raise ExecutionError(f"the site pose {name} is not a rigid transform")
    return R, X[:3, 3]


def _angles(angles) -> tuple[float, ...]:
    try:
        out = tuple(float(a) for a in angles)
    except (TypeError, ValueError):
        raise ExecutionError(f"allowed angles must be numbers [deg], not {angles!r}") from None
    if not all(math.isfinite(a) for a in out):
        raise ExecutionError(f"allowed angles must be finite [deg], not {out}")
    return out


def _mm(metres: float) -> str:
    return f"{metres * 1e3:.0f} mm"


def _deg(radians: float) -> str:
    return f"{math.degrees(radians):.1f}°"
