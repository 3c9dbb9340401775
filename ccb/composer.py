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
from ccb.nullspace import compose, step_bounds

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

    @property
    def done(self) -> bool:
        return self.met or self.bad_progress


class Composer:
    """Composes prioritised TaskSteps into bounded joint steps for one arm."""

    def __init__(self, q_lo, q_hi, v_max, settings: ComposerSettings | None = None):
        self.settings = settings or ComposerSettings()
        self.q_lo, self.q_hi = np.asarray(q_lo, float), np.asarray(q_hi, float)
        self.v_max = np.asarray(v_max, float)
        self._mid = 0.5 * (self.q_lo + self.q_hi)
        self._half = 0.5 * (self.q_hi - self.q_lo)
        self._eye = np.eye(len(self.q_lo))

    def step(self, steps: list[TaskStep], q_cmd: np.ndarray, progress: Progress) -> np.ndarray:
        """The joint step [rad] from the commanded q_cmd; updates `progress` in place."""
        s = self.settings
        phi = float(sum(t.normalized for t in steps))
        met = all(t.met for t in steps)
        dq = np.zeros_like(q_cmd)
        if not met and not progress.bad_progress:
            bounds = step_bounds(q_cmd, self.q_lo, self.q_hi, self.v_max, s.period, s.margin)
            tasks = [(t.J, t.dx) for t in steps]
            if s.centering > 0:
                u = (q_cmd - self._mid) / self._half
                tasks.append((self._eye, -s.centering * self._half * u**3))
            dq = compose(tasks, bounds, formula=s.formula).dq
        progress.updates += 1
        if progress.updates == 1:
            progress.phi_start = phi
        if phi < (1.0 - s.progress) * progress.best:
            progress.best, progress.stall = phi, 0
        else:
            progress.stall += 1
        stuck = progress.stall >= s.window or float(np.linalg.norm(dq)) < s.min_step
        progress.phi, progress.met = phi, met
        progress.bad_progress = progress.bad_progress or (not met and stuck)
        return dq
