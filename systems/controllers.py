"""Object-centric controllers as Drake LeafSystems.

`ControllerSystem` wraps one controller of Φ (`ccb.controllers`). Inputs: `arm_state`
[q (n) rad, v (n) rad/s]; `goal`, a `FrameGoal` (X_WGoal with its symmetry about z) or, for
joint-space controllers such as screw, a 1-vector target angle [rad]; and `grasp`, X_GF, the
controlled frame F of the held part in the gripper frame G (identity when nothing is held);
and for a controller that reads signed distances (`needs_witnesses`: `clearance`)
`witnesses`, the `Witnesses` at the arm's state (`ccb.systems.clearance.WitnessSystem`).
Outputs: `task` (the TaskStep), `command` (its own Δq = J⁺ dx [rad]), `jacobian`,
`potential` [φ, φ̃] and `converged` (1.0 when met). A NaN or infinite task gives a zero
`command` (the composition turns it into no step as well).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import BasicVector, Context_, LeafSystem

from ccb.controllers import Controller, FrameGoal, TaskStep, Witnesses
from ccb.errors import ControllerError
from ccb.nullspace import damped_pinv
from ccb.systems.kinematics import ArmKinematics

_CONTEXT = Context_[float]


class ControllerSystem(LeafSystem):
    """One controller of the control basis, evaluated on the measured arm state."""

    def __init__(self, name: str, controller: Controller, kinematics: ArmKinematics):
        super().__init__()
        if not isinstance(name, str) or not name:
            raise ControllerError(f"a controller system needs a name, not {name!r}")
        if not isinstance(controller, Controller):
            raise ControllerError(f"a controller system wraps a Controller, not {controller!r}")
        if not isinstance(kinematics, ArmKinematics):
            raise ControllerError(f"a controller system needs ArmKinematics, not {kinematics!r}")
        self.set_name(name)
        self.controller = controller
        self._kin = kinematics
        n = kinematics.num_joints
        self._arm_state = self.DeclareVectorInputPort("arm_state", 2 * n)
        if controller.goal_type == "joint":
            self._goal = self.DeclareVectorInputPort("goal", controller.goal_length(n))
        else:
            self._goal = self.DeclareAbstractInputPort(
                "goal", AbstractValue.Make(FrameGoal(np.eye(4)))
            )
        self._grasp = self.DeclareAbstractInputPort("grasp", AbstractValue.Make(RigidTransform()))
        self._witnesses = None
        if controller.needs_witnesses:  # its signed distances, from a WitnessSystem
            empty = Witnesses(np.zeros(0), np.zeros((0, kinematics.num_joints)))
            self._witnesses = self.DeclareAbstractInputPort("witnesses", AbstractValue.Make(empty))
        self._n = n
        self._scalar_goal = controller.goal_type == "joint" and controller.goal_length(n) == 1
        placeholder = TaskStep(np.zeros((1, n)), np.zeros(1), 0.0, 0.0, False)
        self._task = self.DeclareAbstractOutputPort(
            "task", lambda: AbstractValue.Make(placeholder), self._calc_task
        )
        self.DeclareVectorOutputPort("command", n, self._calc_command)
        self.DeclareAbstractOutputPort(
            "jacobian", lambda: AbstractValue.Make(np.zeros((1, n))), self._calc_jacobian
        )
        self.DeclareVectorOutputPort("potential", 2, self._calc_potential)
        self.DeclareVectorOutputPort("converged", 1, self._calc_converged)

    def _goal_value(self, context):
        goal = self._goal.Eval(context)
        return float(goal[0]) if self._scalar_goal else goal

    def _calc_task(self, context, output: AbstractValue) -> None:
        q = self._arm_state.Eval(context)[: self._n]
        frame = self._kin.frame_state(q, self._grasp.Eval(context))
        if self._witnesses is not None:
            frame = dataclasses.replace(frame, witnesses=self._witnesses.Eval(context))
        output.set_value(self.controller.step(frame, self._goal_value(context)))

    def task(self, context) -> TaskStep:
        """This controller's TaskStep in its (sub)context."""
        if not isinstance(context, _CONTEXT):  # Drake aborts on None
            raise ControllerError(f"a task is evaluated in a Drake Context, not {context!r}")
        return self._task.Eval(context)

    def _calc_command(self, context, output: BasicVector) -> None:
        step = self.task(context)
        if not math.isfinite(np.vdot(step.J, step.J) + np.vdot(step.dx, step.dx)):
            output.SetFromVector(np.zeros(self._n))
            return
        output.SetFromVector(damped_pinv(step.J) @ step.dx)

    def _calc_jacobian(self, context, output: AbstractValue) -> None:
        output.set_value(self.task(context).J)

    def _calc_potential(self, context, output: BasicVector) -> None:
        step = self.task(context)
        output.SetFromVector([step.phi, step.normalized])

    def _calc_converged(self, context, output: BasicVector) -> None:
        output.SetFromVector([1.0 if self.task(context).met else 0.0])
