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

`CompiledUpdate` is `Composer.step` for controllers with compiled tasks, with the frame state
and the controllers' steps in the same compiled call (``ccb.task_kernel.update``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ccb import nullspace_kernel, task_kernel
from ccb.controllers import TaskStep
from ccb.errors import ControllerError
from ccb.nullspace import (
    DEFAULT_DAMPING,
    DEFAULT_THRESHOLD,
    _levels,
    _NonFinite,
    _settings,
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
        # The constant parts of step_bounds, checked once, and the centring gain, for the
        # kernel (same floating-point operations as step_bounds).
        step_bounds(self._mid, self.q_lo, self.q_hi, self.v_max, s.period, s.margin)
        reach = self.v_max * s.period  # [rad] per update
        self._limits = np.array(  # the layout of nullspace_kernel.composer_step
            [
                -np.broadcast_to(reach, (n,)),
                np.broadcast_to(reach, (n,)),
                self.q_lo + s.margin,  # [rad]
                self.q_hi - s.margin,  # [rad]
                self._mid,
                self._half,
                -s.centering * self._half,  # [rad]
            ]
        )
        self._settings = _settings(s.formula, DEFAULT_DAMPING, DEFAULT_THRESHOLD)
        self._zero = np.zeros(n)
        self._zero.flags.writeable = False
        # Load the compiled kernel now (~0.3 s from numba's disk cache, once per process), so
        # that the first update is not an outlier; the arguments' types are an update's.
        rows = np.array([0, 1], dtype=np.int64)
        nullspace_kernel.composer_step(
            self._mid,
            self._limits,
            s.centering > 0,
            np.zeros((1, n)),
            np.zeros(1),
            rows,
            *self._settings,
        )

    def _compose(self, steps: list[TaskStep], q: np.ndarray):
        """The SNS-composed step [rad] (``compose`` with ``step_bounds``), or None when a
        task or q is NaN or infinite."""
        q = np.asarray(q, dtype=float)
        if not math.isfinite(q @ q):
            return None
        try:
            J, dx, rows = _levels([(t.J, t.dx) for t in steps])
        except _NonFinite:
            return None
        centre = self.settings.centering > 0  # the centring task J = I, appended by the kernel
        return nullspace_kernel.composer_step(q, self._limits, centre, J, dx, rows, *self._settings)

    def step(self, steps: list[TaskStep], q_cmd: np.ndarray, progress: Progress) -> np.ndarray:
        """The joint step [rad] from the commanded q_cmd; updates `progress` in place.

        NaN or infinity never leaves: a non-finite q_cmd, task or composed step gives the
        zero step, counted in ``progress.faults``, so the run ends on bad progress.
        """
        phi = float(sum(t.normalized for t in steps))
        met = all(t.met for t in steps)
        composed = None
        if not met and not progress.bad_progress:
            composed = self._compose(steps, q_cmd)
        return self.judge(phi, met, composed, progress)

    def judge(self, phi: float, met: bool, composed, progress: Progress) -> np.ndarray:
        """The step to apply, given φ_a, whether every objective is met and the `composed`
        step [rad] (None or non-finite when its inputs were); updates `progress` in place.
        A met or already stuck run applies no step, whatever was composed."""
        s = self.settings
        dq, dq2 = self._zero, 0.0  # dq2 = ‖dq‖² [rad²]
        if not met and not progress.bad_progress:
            dq2 = math.inf if composed is None else float(composed @ composed)
            if math.isfinite(dq2):
                dq = composed
            else:
                dq2 = 0.0
                progress.faults += 1
        progress.updates += 1
        if progress.updates == 1:
            progress.phi_start = phi
        if phi < (1.0 - s.progress) * progress.best:
            progress.best, progress.stall = phi, 0
        else:
            progress.stall += 1
        stuck = progress.stall >= s.window or math.sqrt(dq2) < s.min_step
        progress.phi, progress.met = phi, met
        progress.bad_progress = progress.bad_progress or (not met and stuck)
        return dq.copy() if dq is self._zero else dq


class CompiledUpdate:
    """A composition of compiled controllers (each with a `kernel`), updated in one call.

    ``update(q, q_cmd, X_EF, tasks, progress)`` is ``Composer.step`` of the controllers'
    steps at the measured q [rad], from the commanded q_cmd, for the frame X_EF (4 x 4) on
    the arm's end frame, as one ``ccb.task_kernel.update``: the same arithmetic as the
    controllers' own `step` and the Composer. ``tasks = pack(goals)`` holds the goals as the
    kernel reads them; it changes only when a goal does.
    """

    def __init__(self, composer: Composer, controllers, chain: tuple[np.ndarray, np.ndarray]):
        """`chain`: the arm's (fixed transforms, axes), as `ArmKinematics.chain`."""
        self._composer = composer
        self.controllers = tuple(controllers)
        if not self.supports(self.controllers):
            raise ControllerError("a compiled update needs controllers with a compiled task")
        self._fixed, self._axes = chain
        self._n = self._axes.shape[0]
        params = [c.kernel_params() for c in self.controllers]
        self._params = np.concatenate(params)
        self._param_at = np.cumsum([0] + [len(p) for p in params])
        self._kinds = [c.kernel for c in self.controllers]
        s = composer.settings
        self._constants = (composer._limits, s.centering > 0, *composer._settings)

    @staticmethod
    def supports(controllers) -> bool:
        """Whether every controller's step is its compiled task (`Controller.compiled`)."""
        return all(getattr(c, "compiled", False) for c in controllers)

    def pack(self, goals) -> tuple[np.ndarray, np.ndarray]:
        """Each controller's goal, in order (as its `step` takes it), packed for `update`:
        (the goals, the composition's layout; ``ccb.task_kernel``)."""
        n = self._n
        packed = [c.packed_goal(g, n) for c, g in zip(self.controllers, goals, strict=True)]
        rows = [task_kernel.rows(kind, g, n) for kind, g in zip(self._kinds, packed, strict=True)]
        layout = [[len(packed)], self._kinds, np.cumsum([0] + rows)]
        layout += [np.cumsum([0] + [len(g) for g in packed]), self._param_at]
        return np.concatenate(packed), np.concatenate(layout).astype(np.int64)

    def update(self, q, q_cmd, X_EF: np.ndarray, tasks, progress: Progress):
        """(the joint step [rad], as `Composer.step`; each controller's φ̃); updates
        `progress` in place."""
        goals, spec = tasks
        normalized = np.empty(len(self._kinds))
        dq, phi, met = task_kernel.update(
            q, q_cmd, self._fixed, self._axes, X_EF, spec, goals, self._params,
            *self._constants, normalized,
        )  # fmt: skip
        return self._composer.judge(phi, met, dq, progress), normalized
