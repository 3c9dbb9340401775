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
from ccb.controllers import TaskStep, _array, check_task_steps
from ccb.errors import ControllerError
from ccb.nullspace import (
    DEFAULT_DAMPING,
    DEFAULT_THRESHOLD,
    _levels,
    _NonFinite,
    _settings,
    _vector,
    step_bounds,
)
from ccb.settings import ComposerSettings

_F64 = np.dtype(np.float64)  # compared by identity on the hot path (a dtype == costs ~1 µs)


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
        """Joint limits q_lo, q_hi [rad] (one each a joint) and velocity limits v_max [rad/s]
        (one a joint, or one for all), finite; a ControllerError otherwise."""
        if settings is not None and not isinstance(settings, ComposerSettings):
            raise ControllerError(f"composer settings are ComposerSettings, not {settings!r}")
        self.settings = s = settings or ComposerSettings()
        self.q_lo = _vector(_array(q_lo, "q_lo"), "q_lo")
        self.q_hi = _vector(_array(q_hi, "q_hi"), "q_hi")
        v_max = _array(v_max, "v_max")
        n = len(self.q_lo)
        if v_max.size == 1 and v_max.ndim <= 1:  # one for all joints
            v_max = np.full(n, v_max.item())
        self.v_max = v_max
        if not 1 <= n == len(self.q_hi) or self.v_max.shape != (n,):
            raise ControllerError(
                f"q_lo, q_hi and v_max need one entry a joint, got {self.q_lo.shape}, "
                f"{self.q_hi.shape} and {self.v_max.shape}"
            )
        if np.any(self.q_lo > self.q_hi):
            raise ControllerError(f"q_lo must not exceed q_hi, got {self.q_lo} and {self.q_hi}")
        if not (np.isfinite(self.v_max).all() and np.all(self.v_max >= 0)):
            raise ControllerError(f"v_max must be finite and >= 0 rad/s, not {self.v_max}")
        self._n, self._shape = n, (n,)
        self._mid = 0.5 * (self.q_lo + self.q_hi)
        self._half = 0.5 * (self.q_hi - self.q_lo)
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

    def joints(self, q, what: str = "q") -> np.ndarray:
        """`q` as a float vector of one entry a joint [rad] (NaN or infinity stays: a fault,
        no step), or a ControllerError for any other shape or type."""
        if type(q) is not np.ndarray or q.dtype is not _F64 or q.shape != self._shape:
            q = _array(q, what)
            if q.shape != self._shape:
                raise ControllerError(
                    f"{what} needs the arm's {self._n} joint angles [rad], not shape {q.shape}"
                )
        return q

    @staticmethod
    def _check_progress(progress) -> None:
        if not isinstance(progress, Progress):
            raise ControllerError(f"a composition's progress is a Progress, not {progress!r}")

    def _compose(self, steps: list[TaskStep], q: np.ndarray):
        """The SNS-composed step [rad] (``compose`` with ``step_bounds``), or None when a
        task or q is NaN or infinite."""
        if not math.isfinite(q @ q):
            return None
        try:
            J, dx, rows = _levels([(t.J, t.dx) for t in steps])
        except _NonFinite:
            return None
        if J.shape[1] != self._n:
            raise ControllerError(
                f"the tasks' Jacobians need the arm's {self._n} columns, not {J.shape[1]}"
            )
        centre = self.settings.centering > 0  # the centring task J = I, appended by the kernel
        return nullspace_kernel.composer_step(q, self._limits, centre, J, dx, rows, *self._settings)

    def step(self, steps: list[TaskStep], q_cmd: np.ndarray, progress: Progress) -> np.ndarray:
        """The joint step [rad] from the commanded q_cmd; updates `progress` in place.

        NaN or infinity never leaves: a non-finite q_cmd, task or composed step gives the
        zero step, counted in ``progress.faults``, so the run ends on bad progress. Steps
        that are not TaskSteps, or a q_cmd or Jacobian not of the arm's joints, are a
        ControllerError.
        """
        q_cmd = self.joints(q_cmd, "q_cmd")
        self._check_progress(progress)
        steps = list(steps)
        if not steps:
            raise ControllerError("a composer composes one TaskStep or more, in priority order")
        check_task_steps(steps, self._n)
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
        if type(progress) is not Progress:
            self._check_progress(progress)
        if composed is not None and (
            type(composed) is not np.ndarray or composed.shape != self._shape
        ):
            raise ControllerError(f"a composed step is a vector of {self._n} angles or None")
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
        if not isinstance(composer, Composer):
            raise ControllerError(f"a compiled update needs a Composer, not {composer!r}")
        self._composer = composer
        self.controllers = tuple(controllers)
        if not self.controllers or not self.supports(self.controllers):
            raise ControllerError("a compiled update needs controllers with a compiled task")
        try:
            fixed, axes = (np.ascontiguousarray(a, dtype=float) for a in chain)
        except (TypeError, ValueError):
            raise ControllerError("a chain is a pair (fixed transforms, axes)") from None
        n = composer._n
        if fixed.shape != (n + 1, 4, 4) or axes.shape != (n, 3):
            raise ControllerError(
                f"a chain of the composer's {n} joints has {n + 1} fixed transforms (4x4) and "
                f"{n} axes, not shapes {fixed.shape} and {axes.shape}"
            )
        self._fixed, self._axes = fixed, axes
        self._n = n
        params = [c.kernel_params() for c in self.controllers]
        self._params = np.concatenate(params)
        self._param_at = np.cumsum([0] + [len(p) for p in params])
        self._param_offsets = self._param_at.tolist()
        self._checked = None  # the last tasks `_check_tasks` passed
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
        n, goals = self._n, list(goals)
        if len(goals) != len(self.controllers):
            raise ControllerError(
                f"a compiled update of {len(self.controllers)} controller(s) needs as many "
                f"goals, not {len(goals)}"
            )
        packed = [c.packed_goal(g, n) for c, g in zip(self.controllers, goals, strict=True)]
        rows = [task_kernel.rows(kind, g, n) for kind, g in zip(self._kinds, packed, strict=True)]
        layout = [[len(packed)], self._kinds, np.cumsum([0] + rows)]
        layout += [np.cumsum([0] + [len(g) for g in packed]), self._param_at]
        return np.concatenate(packed), np.concatenate(layout).astype(np.int64)

    def update(self, q, q_cmd, X_EF: np.ndarray, tasks, progress: Progress):
        """(the joint step [rad], as `Composer.step`; each controller's φ̃); updates
        `progress` in place. q and q_cmd of another size, an X_EF that is not 4 x 4 or
        `tasks` not from `pack` are a ControllerError (NaN in q is a fault, as in
        `Composer.step`)."""
        composer = self._composer
        shape = composer._shape
        # The checks cost ~1 µs of a ~35 µs update when the arguments are as a walkout's.
        if not (type(q) is np.ndarray and q.dtype is _F64 and q.shape == shape):
            q = composer.joints(q, "q")
        if not (type(q_cmd) is np.ndarray and q_cmd.dtype is _F64 and q_cmd.shape == shape):
            q_cmd = composer.joints(q_cmd, "q_cmd")
        if not (type(X_EF) is np.ndarray and X_EF.dtype is _F64 and X_EF.shape == (4, 4)):
            X_EF = _array(X_EF, "X_EF")
            if X_EF.shape != (4, 4):
                raise ControllerError(f"X_EF is a 4x4 pose, not of shape {X_EF.shape}")
        if tasks is not self._checked:
            self._check_tasks(tasks)
        goals, spec = tasks
        normalized = np.empty(len(self._kinds))
        dq, phi, met = task_kernel.update(
            q, q_cmd, self._fixed, self._axes, X_EF, spec, goals, self._params,
            *self._constants, normalized,
        )  # fmt: skip
        return composer.judge(phi, met, dq, progress), normalized

    def _check_tasks(self, tasks) -> None:
        """Raise ControllerError unless `tasks` is a (goals, layout) of `pack` for these
        controllers (the kernel indexes the goals by the layout unchecked). The last tasks
        checked pass at once (the caller skips them): an update's tasks change only when a
        goal does."""
        k = len(self._kinds)
        try:
            goals, spec = tasks
            ok = (
                type(goals) is np.ndarray
                and type(spec) is np.ndarray
                and goals.dtype == np.float64
                and spec.dtype == np.int64
                and goals.ndim == 1
                and spec.shape == (4 * k + 4,)
                and spec[0] == k
                and goals.shape[0] == spec[2 + 3 * k]
                and spec[1 : 1 + k].tolist() == self._kinds
                and spec[3 + 3 * k :].tolist() == self._param_offsets
            )
        except (TypeError, ValueError):
            ok = False
        if not ok:
            raise ControllerError("a compiled update's tasks are what its pack(goals) returns")
        self._checked = tasks
