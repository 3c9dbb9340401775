"""One update of a composition: compose the controllers' steps under joint limits, judge progress.

Shared by the `NullspaceComposition` LeafSystem (dynamic runs) and the kinematic walkouts,
so both apply the same command and the same definitions of *met* and *bad progress*:

- *met*: every controller's objective is met (each φ̃ ≤ 1, i.e. error ≤ tolerance);
- *bad progress*: a local minimum, declared when the composed potential φ_a = Σ φ̃ has not
  fallen below (1 − `progress`) of its best value for `window` consecutive updates while the
  objectives are unmet, or at once when the applied step (after joint-limit handling) is
  shorter than `min_step` [rad]. It is judged on the step actually applied: an arm pinned at
  a limit keeps a large raw command and makes no progress.

Joint limits: the step bounds come from the position limits (less `margin`) and the velocity
limits times the update period, applied to the *commanded* configuration, and SNS
(`ccb.nullspace.compose`) keeps the composed step inside them. Below every controller runs a
joint-centring task (Liégeois 1977), φ_c = Σ ((q − q_mid)/half_range)⁴ / 4, in the null space
of all of them: it keeps the redundant joints off their limits, where gradient descent
otherwise parks them in local minima, and it never disturbs a controller's objective.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ccb.controllers import TaskStep
from ccb.nullspace import (
    DEFAULT_DAMPING,
    DEFAULT_THRESHOLD,
    _eye,
    _levels,
    _NonFinite,
    _sns,
    _solver,
    step_bounds,
)

DEFAULT_PERIOD = 0.05  # [s] controller update period (20 Hz)


@dataclass(frozen=True)
class ComposerSettings:
    """How a composition turns controller steps into a joint step."""

    period: float = DEFAULT_PERIOD  # [s] between updates
    formula: str = "task_priority"  # or "projection", the paper's plain form
    window: int = 20  # [updates] without progress before bad progress
    progress: float = 0.01  # fraction of φ_a that counts as progress
    min_step: float = 1e-7  # [rad] an applied step shorter than this is no step
    margin: float = 0.01  # [rad] kept from each position limit
    centering: float = 0.05  # gain of the joint-centring task; 0 turns it off


@dataclass
class Progress:
    """The running judgement of one composition run (mutable, one per run)."""

    updates: int = 0
    phi: float = math.inf  # φ_a at the last update
    phi_start: float = math.inf  # φ_a at the first update, φ_a(s) of Eq. 1
    best: float = math.inf
    stall: int = 0
    met: bool = False
    bad_progress: bool = False
    faults: int = 0  # updates whose inputs or step were NaN or infinite (no step applied)

    @property
    def done(self) -> bool:
        """Whether the run is over: its objectives met, or bad progress."""
        return self.met or self.bad_progress


class Composer:
    """Composes prioritised TaskSteps into bounded joint steps for one arm."""

    def __init__(self, q_lo, q_hi, v_max, settings: ComposerSettings | None = None):
        self.settings = s = settings or ComposerSettings()
        self.q_lo, self.q_hi = np.asarray(q_lo, float), np.asarray(q_hi, float)
        self.v_max = np.asarray(v_max, float)
        self._mid = 0.5 * (self.q_lo + self.q_hi)
        self._half = 0.5 * (self.q_hi - self.q_lo)
        n = len(self.q_lo)
        self._eye = _eye(n)  # cached, so compose recognises the centring task as J = I
        # The constant parts of step_bounds, checked once (same floating-point operations).
        step_bounds(self._mid, self.q_lo, self.q_hi, self.v_max, s.period, s.margin)
        self._reach = self.v_max * s.period  # [rad] per update
        self._neg_reach = -self._reach
        self._lo_in = self.q_lo + s.margin  # [rad]
        self._hi_in = self.q_hi - s.margin  # [rad]
        self._centre_gain = -s.centering * self._half  # [rad]
        self._solve = _solver(s.formula, DEFAULT_DAMPING, DEFAULT_THRESHOLD)
        self._zero = np.zeros(n)
        self._zero.flags.writeable = False

    def _compose(self, steps: list[TaskStep], q: np.ndarray):
        """The SNS-composed step [rad] (``compose`` with ``step_bounds``), or None when a
        task or q is NaN or infinite."""
        if not math.isfinite(q @ q):
            return None
        lo = np.maximum(self._neg_reach, np.minimum(0.0, self._lo_in - q))
        hi = np.minimum(self._reach, np.maximum(0.0, self._hi_in - q))
        tasks = [(t.J, t.dx) for t in steps]
        if self.settings.centering > 0:
            u = (q - self._mid) / self._half
            tasks.append((self._eye, self._centre_gain * u**3))
        try:
            levels = _levels(tasks)
        except _NonFinite:
            return None
        return _sns(levels, lo, hi, self._solve).dq

    def step(self, steps: list[TaskStep], q_cmd: np.ndarray, progress: Progress) -> np.ndarray:
        """The joint step [rad] from the commanded q_cmd; updates `progress` in place.

        NaN or infinity never leaves: a non-finite q_cmd, task or composed step gives the
        zero step, counted in ``progress.faults``, so the run ends on bad progress.
        """
        s = self.settings
        phi = float(sum(t.normalized for t in steps))
        met = all(t.met for t in steps)
        dq = self._zero
        if not met and not progress.bad_progress:
            dq = self._compose(steps, q_cmd)
            if dq is None or not math.isfinite(dq @ dq):
                dq = self._zero
                progress.faults += 1
        progress.updates += 1
        if progress.updates == 1:
            progress.phi_start = phi
        if phi < (1.0 - s.progress) * progress.best:
            progress.best, progress.stall = phi, 0
        else:
            progress.stall += 1
        stuck = progress.stall >= s.window or math.sqrt(dq @ dq) < s.min_step
        progress.phi, progress.met = phi, met
        progress.bad_progress = progress.bad_progress or (not met and stuck)
        return dq.copy() if dq is self._zero else dq
