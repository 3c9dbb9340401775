"""The nullspace composition of controllers as a Drake LeafSystem.

`NullspaceComposition` takes k controllers' `task` outputs in priority order (highest first,
as `Composition.priority` lists them) and every `period` [s] composes their steps by
nullspace projection (`ccb.nullspace.compose`), with joint limits handled by saturation in
the null space (SNS). The step bounds come from the URDF's position limits (less a margin)
and velocity limits times the period, applied to the *commanded* configuration, so the
command never leaves the limits. It integrates the step on the commanded configuration
(integral action: a held part's weight cannot leave a steady-state error) and ramps the
desired state linearly over the period, which the station's PD tracks.

Convergence and bad progress (DESIGN §2, issue 3):
- *met*: every controller's objective is met (each φ̃ ≤ 1, i.e. error ≤ tolerance);
- *bad progress*: a local minimum, declared when the composed potential φ_a = Σ φ̃ has not
  fallen below (1 − `progress`) of its best value for `window` consecutive updates while the
  objectives are unmet, or at once when the applied step (after joint-limit handling) is
  shorter than `min_step` [rad]. Judged on the step actually applied: an arm pinned at a
  limit keeps a large raw command and makes no progress.

State (discrete, one vector): q_from (n), q_to (n), t_k, updates, met, bad, φ_a, best φ_a,
stall count, φ_a at the first update, then φ̃ of each controller. Outputs: `desired_state`
[q (n), v (n)] and `status` [φ_a, met, bad_progress, updates, φ̃_1..φ̃_k].
"""

from __future__ import annotations

import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.systems.framework import BasicVector, EventStatus, LeafSystem

from ccb.composition import Composition
from ccb.controllers import TaskStep
from ccb.errors import ControllerError
from ccb.nullspace import compose, step_bounds
from ccb.systems.kinematics import ArmKinematics

DEFAULT_PERIOD = 0.05  # [s] controller update period (20 Hz)


class NullspaceComposition(LeafSystem):
    """Prioritised composition of 1 to 4 controllers, driving one arm's desired state."""

    def __init__(
        self,
        composition: Composition,
        kinematics: ArmKinematics,
        period: float = DEFAULT_PERIOD,
        formula: str = "task_priority",
        window: int = 20,
        progress: float = 0.01,
        min_step: float = 1e-7,
        margin: float = 0.01,
    ):
        super().__init__()
        if not 1 <= len(composition) <= 4:
            raise ControllerError("a composition holds 1 to 4 controllers")
        if not (math.isfinite(period) and period > 0):
            raise ControllerError(f"the update period must be positive, not {period!r}")
        self.set_name(f"composition[{composition.label}]")
        self.composition = composition
        self.period = period
        self._formula = formula
        self._window, self._progress, self._min_step = window, progress, min_step
        self._margin = margin
        self._q_lo, self._q_hi, self._v_max = kinematics.q_lo, kinematics.q_hi, kinematics.v_max
        n = self._n = kinematics.num_joints
        k = self._k = len(composition)
        self._arm_state = self.DeclareVectorInputPort("arm_state", 2 * n)
        placeholder = AbstractValue.Make(TaskStep(np.zeros((1, n)), np.zeros(1), 0.0, 0.0, False))
        self._tasks = [
            self.DeclareAbstractInputPort(f"task_{name}", placeholder)
            for name in composition.priority
        ]
        # Indices into the state vector.
        (self._T, self._U, self._MET, self._BAD, self._PHI, self._BEST, self._STALL, self._PHI0) = (
            2 * n + i for i in range(8)
        )
        self._size = 2 * n + 8 + k
        self.DeclareDiscreteState(self._size)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        self.DeclareVectorOutputPort(
            "desired_state",
            2 * n,
            self._calc_desired_state,
            prerequisites_of_calc={self.time_ticket(), self.xd_ticket()},
        )
        self.DeclareVectorOutputPort(
            "status", 4 + k, self._calc_status, prerequisites_of_calc={self.xd_ticket()}
        )

    def _initialize(self, context, state) -> EventStatus:
        x = np.zeros(self._size)
        q = self._arm_state.Eval(context)[: self._n]
        x[: self._n] = x[self._n : 2 * self._n] = q
        x[self._T] = context.get_time()
        x[self._PHI] = x[self._BEST] = math.inf
        state.get_mutable_vector().SetFromVector(x)
        return EventStatus.Succeeded()

    def _update(self, context, state) -> EventStatus:
        n, k = self._n, self._k
        x = context.get_discrete_state_vector().CopyToVector()
        steps = [port.Eval(context) for port in self._tasks]
        phis = np.array([s.normalized for s in steps])
        phi = float(phis.sum())
        met = all(s.met for s in steps)
        q_to = x[n : 2 * n]
        dq = np.zeros(n)
        if not met and not x[self._BAD]:
            bounds = step_bounds(
                q_to, self._q_lo, self._q_hi, self._v_max, self.period, self._margin
            )
            tasks = [(s.J, s.dx) for s in steps]
            dq = compose(tasks, bounds, formula=self._formula).dq
        stall = x[self._STALL]
        if phi < (1.0 - self._progress) * x[self._BEST]:
            x[self._BEST], stall = phi, 0
        else:
            stall += 1
        bad = not met and (stall >= self._window or float(np.linalg.norm(dq)) < self._min_step)
        x[:n] = q_to
        x[n : 2 * n] = q_to + dq
        x[self._T] = context.get_time()
        x[self._U] += 1
        x[self._MET], x[self._BAD] = float(met), float(bad or x[self._BAD])
        x[self._PHI], x[self._STALL] = phi, stall
        if x[self._U] == 1:
            x[self._PHI0] = phi
        x[-k:] = phis
        state.get_mutable_vector().SetFromVector(x)
        return EventStatus.Succeeded()

    def _calc_desired_state(self, context, output: BasicVector) -> None:
        n = self._n
        x = context.get_discrete_state_vector().value()
        q_from, q_to = x[:n], x[n : 2 * n]
        s = (context.get_time() - x[self._T]) / self.period
        if s >= 1.0:
            output.SetFromVector(np.concatenate([q_to, np.zeros(n)]))
        else:
            s = max(0.0, s)
            dq = q_to - q_from
            output.SetFromVector(np.concatenate([q_from + s * dq, dq / self.period]))

    def _calc_status(self, context, output: BasicVector) -> None:
        x = context.get_discrete_state_vector().value()
        output.SetFromVector(
            np.concatenate([[x[self._PHI], x[self._MET], x[self._BAD], x[self._U]], x[-self._k :]])
        )

    def status(self, context) -> dict:
        """The composition's standing in a (sub)context: φ_a, met, bad_progress, updates."""
        x = self.GetMyContextFromRoot(context).get_discrete_state_vector().value()
        return {
            "phi": float(x[self._PHI]),
            "phi_start": float(x[self._PHI0]),
            "met": bool(x[self._MET]),
            "bad_progress": bool(x[self._BAD]),
            "updates": int(x[self._U]),
            "potentials": dict(
                zip(self.composition.priority, map(float, x[-self._k :]), strict=True)
            ),
        }
