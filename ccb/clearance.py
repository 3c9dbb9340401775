"""The `clearance` controller: keep the arm and its held part away from obstacles.

Not one of the paper's Φ (its Section V names it as future work): a potential field on
signed distances, composed by nullspace projection like any other controller. Put on top of
a composition (``"pos ◁ clearance"``), it lets the lower tasks move only in ways that do not
bring an active pair closer than it asks; below, it uses what the others leave.

Input: the witnesses of the current configuration in the frame state (`FrameState.witnesses`,
a `ccb.controllers.Witnesses`): the signed distance d_i [m] of each geometry pair (a moving
body's against an obstacle's) within the influence distance, and its row ∂d_i/∂q [m/rad] =
n̂ᵢᵀ J_v, J_v the translational Jacobian of the witness point on the moving body and n̂ᵢ
the unit normal along which d_i grows (from the obstacle towards the moving body). Sign
convention: a joint step Δq changes d_i by rows_i Δq to first order, so a positive row
entry means that joint moves the body away. ``ccb.systems.clearance`` computes the
witnesses with Drake; the maths here has no Drake.

Maths, with d₀ = `influence` and d_safe = `safe` [m]:

- shortfall e_i = (d₀ − d_i)₊ [m]: how far pair i is inside the influence distance;
- the paper-style potential φ = ½ Σ e_i² [m²], whose gradient in the distances is −e_i,
  so the gradient step asks each active pair (d_i < d₀) for dx_i = min(gain · e_i,
  max_step) [m] more distance, one task row each: J = rows of the active pairs;
- the normalised potential φ̃ = max_i (e_i / tolerance)² with tolerance = d₀ − d_safe [m],
  0 with no pair. The max, not a sum, makes φ̃ ≤ 1 exactly when every d_i ≥ d_safe (the
  objective, `met`), however many pairs are near: a sum would count ten pairs at a harmless
  distance as unmet, and would grow with the geometry's tessellation into pairs.

Tolerance keeps the base class's meaning, the error at which the objective is met: the
error is the shortfall e, met when e ≤ d₀ − d_safe, so tolerance = influence − safe is not a
free parameter. Give `safe` or `tolerance` (a basis's controller spec always gives its
tolerance, which then sets safe = influence − tolerance); giving both is allowed only when
they agree. φ̃ = (e_max / tolerance)² is then the base class's normalised potential.

With no active pair the task is one zero row (J = 0 (1 × n), dx = 0): the composer's shapes
hold, a zero Jacobian has rank 0, and its projector is the identity, so the tasks below run
as if it were absent.

Its goal is unused: `goal(request)` returns the request's site, as a frame controller's
would, so every port and goal table that carries a frame goal carries it unchanged. Its
step is Python (`kernel` None): it needs the witnesses, which a compiled update has no input
for.

Choose `influence` − `safe` larger than the largest motion of a moving point in one update
(the composed step is first order, and a pair outside d₀ is not constrained until it enters):
the defaults, 0.05 and 0.01 m, leave 4 cm against a position step capped at 2 cm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ccb.checks import is_finite
from ccb.controllers import (
    Controller,
    FrameState,
    GoalRequest,
    TaskStep,
    Witnesses,
    register_controller,
)
from ccb.errors import ControllerError

DEFAULT_SAFE = 0.01  # [m] d_safe when neither safe nor tolerance is given
AGREE = 1e-12  # [m] how far a given safe and tolerance may disagree (rounding only)


@register_controller
@dataclass(frozen=True)
class ClearanceController(Controller):
    """φ = ½ Σ (d₀ − d_i)₊² [m²] over signed distances d_i; one row per pair within d₀.

    influence: d₀ [m], > 0, the distance below which a pair pushes back;
    safe: d_safe [m], in [0, influence), the distance the objective keeps (φ̃ ≤ 1, met);
    tolerance: influence − safe [m] (derived; give it instead of safe, or equal to it);
    gain: fraction of each pair's shortfall asked per update, in (0, 1];
    max_step: cap on one pair's asked step [m].
    """

    tolerance: float | None = None  # [m] influence − safe
    gain: float = 0.5
    max_step: float = 0.01  # [m] per update, per pair
    influence: float = 0.05  # [m] d₀
    safe: float | None = None  # [m] d_safe
    kind: ClassVar[str] = "clearance"
    goal_type: ClassVar[str] = "none"  # its goal is unused (`goal`)
    positive: ClassVar[tuple[str, ...]] = ("influence",)
    needs_witnesses: ClassVar[bool] = True

    def __post_init__(self):
        d0, safe, tol = self.influence, self.safe, self.tolerance
        if not (is_finite(d0) and d0 > 0):
            raise ControllerError(f"clearance influence must be a positive number, not {d0!r}")
        for name, value in (("safe", safe), ("tolerance", tol)):
            if value is not None and not is_finite(value):
                raise ControllerError(f"clearance {name} must be a number [m], not {value!r}")
        if tol is not None and not 0 < tol <= d0:
            raise ControllerError(
                f"clearance tolerance must be in (0, influence = {d0!r}] m, not {tol!r}"
            )
        if safe is None:
            safe = d0 - tol if tol is not None else DEFAULT_SAFE
        if tol is not None and abs(d0 - safe - tol) > AGREE:
            raise ControllerError(
                f"clearance tolerance is influence − safe ({d0 - safe:.6g} m), not {tol!r}"
            )
        if not 0 <= safe < d0:
            raise ControllerError(
                f"clearance safe distance must be in [0, influence = {d0!r}) m, not {safe!r}"
            )
        object.__setattr__(self, "safe", float(safe))
        object.__setattr__(self, "tolerance", float(d0) - float(safe))
        super().__post_init__()

    def goal(self, request: GoalRequest):
        """The request's site, unused by `step` (see the module note)."""
        if not isinstance(request, GoalRequest):
            raise ControllerError(f"a goal is made from a GoalRequest, not {request!r}")
        return request.site

    def step(self, frame: FrameState, goal=None) -> TaskStep:
        """One update from the frame state's witnesses (`goal` is ignored): the active pairs'
        rows and asked distance steps [m], φ [m²], φ̃ and met. Non-finite distances give an
        all-NaN step (the composer's fault: no step)."""
        if not isinstance(frame, FrameState):
            raise ControllerError(f"a controller steps from a FrameState, not {frame!r}")
        w = frame.witnesses
        if not isinstance(w, Witnesses):
            raise ControllerError(
                "a clearance controller needs the frame state's witnesses (signed distances)"
            )
        n = np.shape(frame.q)[0] if np.ndim(frame.q) == 1 else -1
        if w.rows.shape[1] != n:
            raise ControllerError(f"witness rows need the arm's {n} columns, not {w.rows.shape[1]}")
        d = w.d
        if not np.isfinite(d).all():
            nan = math.nan
            return TaskStep(np.full((1, n), nan), np.full(1, nan), nan, nan, False)
        short = self.influence - d  # [m] the shortfall below d₀, positive for active pairs
        active = short > 0
        if not active.any():
            return TaskStep(np.zeros((1, n)), np.zeros(1), 0.0, 0.0, True)
        e = short[active]
        dx = np.minimum(self.gain * e, self.max_step)
        normalized = (float(e.max()) / self.tolerance) ** 2
        met = bool(d.min() >= self.safe)
        if not met and normalized <= 1.0:  # d₀ − d rounded onto the tolerance: keep φ̃ > 1
            normalized = math.nextafter(1.0, math.inf)
        return TaskStep(w.rows[active], dx, 0.5 * float(e @ e), normalized, met)
