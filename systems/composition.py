"""The nullspace composition of controllers as a Drake LeafSystem.

`NullspaceComposition` takes k controllers' `task` outputs in priority order (highest first,
as `Composition.priority` lists them) and every `period` [s] composes their steps by
nullspace projection (`ccb.nullspace.compose`), with joint limits handled by saturation in
the null space (SNS). The step bounds come from the URDF's position limits (less a margin)
and velocity limits times the period, applied to the *commanded* configuration, so the
command never leaves the limits. It integrates the step on the commanded configuration
(integral action: a held part's weight cannot leave a steady-state error) and ramps the
desired state linearly over the period, which the plant's PD tracks.

Timing, for a discrete plant of step h (`plant_time_step`): the plant samples the desired
state at t and holds it while it steps to t + h, where its implicit PD pulls the arm, so the
desired state at t is the ramp at t + h (look-ahead). At an update instant t_k the plant and
this system update from the same context; the desired state there is already the new
command's (computed once, in a cache entry the update event commits), so a command acts at
once rather than one period late. Together these let the plant step be as long as the period:
with h = period the arm is pulled to each command's end point, at the command's velocity.

*Met*, *bad progress*, the joint-limit handling and the joint-centring task are those of
`ccb.composer.Composer`, shared with the kinematic walkouts.

State (discrete, one vector): q_from (n), q_to (n), t_k, updates, met, bad, φ_a, best φ_a,
stall count, φ_a at the first update, step id, faults, then φ̃ of each controller.

No NaN or infinity reaches the plant: a non-finite task or step gives the zero step (the
composer counts it in `faults`, and the run ends on bad progress), and a non-finite measured
joint angle at a restart is replaced by the last commanded one (or mid-range), also a fault.

Outputs: `desired_state` [q (n), v (n)] and `status` [φ_a, met, bad_progress, updates, φ̃_1..φ̃_k]
(`STATUS_FIELDS`, then the k potentials in priority order; `composition_status` names its head).

`CompiledComposition` is the same system with the controllers inside: for controllers with a
compiled task (every built-in kind) it takes their goals and the grasp instead of k task
inputs, and computes an update in one compiled call, bit for bit the commands of
ControllerSystems feeding a NullspaceComposition. Walkouts run it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from pydrake.common.containers import namedview
from pydrake.common.value import AbstractValue
from pydrake.math import RigidTransform
from pydrake.systems.framework import (
    BasicVector,
    Context_,
    DiagramBuilder,
    EventStatus,
    InputPort,
    LeafSystem,
    OutputPort,
    ValueProducer,
)

from ccb.checks import is_finite
from ccb.composer import CompiledUpdate, Composer, Progress
from ccb.composition import MAX_CONTROLLERS, Composition
from ccb.controllers import Controller, FrameGoal, TaskStep
from ccb.errors import ControllerError
from ccb.settings import ComposerSettings
from ccb.systems.controllers import ControllerSystem
from ccb.systems.kinematics import ArmKinematics

_CONTEXT = Context_[float]

STATUS_FIELDS = ("phi", "met", "bad_progress", "updates")
"""The head of a composition's `status` output: φ_a, met (1.0 or 0.0), bad progress (1.0 or
0.0) and the updates so far; φ̃ of each controller follows, highest priority first."""

CompositionStatus = namedview("CompositionStatus", STATUS_FIELDS)


def composition_status(status) -> CompositionStatus:
    """A named view (aliasing, not a copy) of the head of a `status` vector; the k
    potentials that follow are `status[len(STATUS_FIELDS):]`."""
    return CompositionStatus(np.asarray(status)[: len(STATUS_FIELDS)])


class NullspaceComposition(LeafSystem):
    """Prioritised composition of 1 to MAX_CONTROLLERS controllers, driving one arm's
    desired state."""

    def __init__(
        self,
        composition: Composition,
        kinematics: ArmKinematics,
        settings: ComposerSettings | None = None,
        plant_time_step: float = 0.0,
        end_after: int = 0,
    ):
        """`plant_time_step` [s]: h of the discrete plant that tracks the desired state (0 for
        a continuous plant), the look-ahead of the module note. `end_after` > 0 ends a
        simulation (`EventStatus.ReachedTermination`) at the update that finishes the run:
        met, bad progress, or `end_after` updates made (a walkout's early stop)."""
        super().__init__()
        if not isinstance(composition, Composition):
            raise ControllerError(f"a composition system needs a Composition, not {composition!r}")
        if not isinstance(kinematics, ArmKinematics):
            raise ControllerError(f"a composition system needs ArmKinematics, not {kinematics!r}")
        if settings is not None and not isinstance(settings, ComposerSettings):
            raise ControllerError(f"settings must be ComposerSettings, not {settings!r}")
        settings = settings or ComposerSettings()
        if not 1 <= len(composition) <= MAX_CONTROLLERS:
            raise ControllerError(f"a composition holds 1 to {MAX_CONTROLLERS} controllers")
        if isinstance(end_after, bool) or not isinstance(end_after, int) or end_after < 0:
            raise ControllerError(f"end_after must be an integer >= 0, not {end_after!r}")
        period = settings.period
        if not (math.isfinite(period) and period > 0):
            raise ControllerError(f"the update period must be positive, not {period!r}")
        self.set_name(f"composition[{composition.label}]")
        self.composition = composition
        self.period = period
        if not (is_finite(plant_time_step) and 0 <= plant_time_step <= period):
            raise ControllerError(
                f"the plant time step must be in [0, {period!r}] s, not {plant_time_step!r}"
            )
        self.lookahead = plant_time_step  # [s]
        self._end_after = int(end_after)
        self._composer = Composer(kinematics.q_lo, kinematics.q_hi, kinematics.v_max, settings)
        n = self._n = kinematics.num_joints
        k = self._k = len(composition)
        self._arm_state = self.DeclareVectorInputPort("arm_state", 2 * n)
        self._declare_task_inputs(composition, kinematics)
        # Indices into the state vector.
        (
            self._T, self._U, self._MET, self._BAD, self._PHI, self._BEST, self._STALL,
            self._PHI0, self._STEP, self._FAULTS,
        ) = (2 * n + i for i in range(10))  # fmt: skip
        self._size = 2 * n + 10 + k
        self._mid = 0.5 * (kinematics.q_lo + kinematics.q_hi)  # [rad] fallback for a NaN q
        # Optional: a supervisor's step id. A new id restarts the composition from the measured
        # state; a negative id holds it idle (no command computed). Unconnected: always on.
        self._step = self.DeclareVectorInputPort("step", 1)
        self.DeclareDiscreteState(self._size)
        self.DeclareInitializationDiscreteUpdateEvent(self._initialize)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)
        # The next state, or None (idle): computed once per update instant, read by both the
        # update event and the desired state the plant samples at that instant.
        self._next = self.DeclareCacheEntry(
            "next state", ValueProducer(lambda: AbstractValue.Make(None), self._calc_next)
        )
        self.DeclareVectorOutputPort("desired_state", 2 * n, self._calc_desired_state)
        self.DeclareVectorOutputPort(
            "status",
            len(STATUS_FIELDS) + k,
            self._calc_status,
            prerequisites_of_calc={self.xd_ticket()},
        )

    def _declare_task_inputs(self, composition: Composition, kinematics: ArmKinematics) -> None:
        n = kinematics.num_joints
        placeholder = AbstractValue.Make(TaskStep(np.zeros((1, n)), np.zeros(1), 0.0, 0.0, False))
        self._tasks = [
            self.DeclareAbstractInputPort(f"task_{name}", placeholder)
            for name in composition.priority
        ]

    def _command(self, context, q_cmd: np.ndarray, progress: Progress):
        """(the joint step [rad] from q_cmd, each controller's φ̃): `Composer.step` of the
        controllers' tasks, from their ports."""
        steps = [port.Eval(context) for port in self._tasks]
        return self._composer.step(steps, q_cmd, progress), [t.normalized for t in steps]

    def _fresh(self, context, step: float = -1.0, previous: np.ndarray | None = None) -> np.ndarray:
        n = self._n
        x = np.zeros(self._size)
        q = self._arm_state.Eval(context)[:n]
        if not np.isfinite(q).all():  # never command from a NaN: last command, or mid-range
            last = self._mid if previous is None else previous[n : 2 * n]
            q = np.where(np.isfinite(q), q, np.where(np.isfinite(last), last, self._mid))
            x[self._FAULTS] = 1 + (0.0 if previous is None else previous[self._FAULTS])
        x[:n] = x[n : 2 * n] = q
        x[self._T] = context.get_time()
        x[self._PHI] = x[self._BEST] = x[self._PHI0] = math.inf
        x[self._STEP] = step
        return x

    def _initialize(self, context, state) -> EventStatus:
        state.get_mutable_vector().SetFromVector(self._fresh(context))
        return EventStatus.Succeeded()

    def _update(self, context, state) -> EventStatus:
        x = self._next.Eval(context)
        if x is None:
            return EventStatus.DidNothing()
        state.get_mutable_vector().SetFromVector(x)
        if self._end_after and (x[self._MET] or x[self._BAD] or x[self._U] >= self._end_after):
            return EventStatus.ReachedTermination(self, "the composition's run is over")
        return EventStatus.Succeeded()

    def _calc_next(self, context, value: AbstractValue) -> None:
        value.set_value(self._next_state(context))

    def _next_state(self, context) -> np.ndarray | None:
        """The state after an update at this instant; None when the step input holds idle."""
        n, k = self._n, self._k
        x = context.get_discrete_state_vector().CopyToVector()
        if self._step.HasValue(context):
            step = float(self._step.Eval(context)[0])
            if step < 0:
                return None
            if step != x[self._STEP]:
                x = self._fresh(context, step, x)
        progress = self._progress_of(x)
        q_to = x[n : 2 * n].copy()
        dq, normalized = self._command(context, q_to, progress)
        x[:n] = q_to
        x[n : 2 * n] = q_to + dq
        x[self._T] = context.get_time()
        x[self._U], x[self._MET], x[self._BAD] = (
            progress.updates,
            progress.met,
            progress.bad_progress,
        )
        x[self._PHI], x[self._BEST], x[self._STALL] = progress.phi, progress.best, progress.stall
        x[self._PHI0] = progress.phi_start
        x[self._FAULTS] = progress.faults
        x[-k:] = normalized
        return x

    def _progress_of(self, x: np.ndarray) -> Progress:
        return Progress(
            updates=int(x[self._U]),
            phi=x[self._PHI],
            phi_start=x[self._PHI0],
            best=x[self._BEST],
            stall=int(x[self._STALL]),
            met=bool(x[self._MET]),
            bad_progress=bool(x[self._BAD]),
            faults=int(x[self._FAULTS]),
        )

    def _calc_desired_state(self, context, output: BasicVector) -> None:
        n, period = self._n, self.period
        x = context.get_discrete_state_vector().value()
        t = context.get_time()
        # An update is due now (a period since the last, or none yet): its command, at once.
        if t - x[self._T] >= period * (1.0 - 1e-9) or x[self._U] == 0:
            x = self._next.Eval(context)
            if x is None:  # idle
                x = context.get_discrete_state_vector().value()
        q_from, q_to = x[:n], x[n : 2 * n]
        s = (t + self.lookahead - x[self._T]) / period  # the ramp where the plant's step ends
        out = output.get_mutable_value()
        if s > 1.0 + 1e-9:  # past the ramp: no update came (idle), hold the command
            out[:n], out[n:] = q_to, 0.0
        else:
            dq = q_to - q_from
            out[:n], out[n:] = q_from + max(0.0, s) * dq, dq / period

    def _calc_status(self, context, output: BasicVector) -> None:
        x = context.get_discrete_state_vector().value()
        out = output.get_mutable_value()
        head = composition_status(out)
        head.phi, head.met, head.bad_progress = x[self._PHI], x[self._MET], x[self._BAD]
        head.updates = x[self._U]
        out[len(STATUS_FIELDS) :] = x[-self._k :]

    def status(self, context) -> dict:
        """The composition's standing in a (sub)context: φ_a, met, bad_progress, updates."""
        if not isinstance(context, _CONTEXT):  # Drake aborts on None
            raise ControllerError(f"status needs a Drake Context, not {context!r}")
        x = self.GetMyContextFromRoot(context).get_discrete_state_vector().value()
        return {
            "phi": float(x[self._PHI]),
            "phi_start": float(x[self._PHI0]),
            "met": bool(x[self._MET]),
            "bad_progress": bool(x[self._BAD]),
            "updates": int(x[self._U]),
            "faults": int(x[self._FAULTS]),
            "potentials": dict(
                zip(self.composition.priority, map(float, x[-self._k :]), strict=True)
            ),
        }


class CompiledComposition(NullspaceComposition):
    """A `NullspaceComposition` that runs its controllers itself, compiled, in one call an
    update (`ccb.composer.CompiledUpdate`): the same commands as k `ControllerSystem`s feeding
    a NullspaceComposition, at a fraction of the cost, for controllers with a compiled task
    (every built-in kind). What a walkout runs; a diagram that needs each controller's own
    ports (command, potential, converged) uses the ControllerSystems.

    Inputs: `arm_state`, `step` as the NullspaceComposition's; `goal_<name>` per controller
    (as `ControllerSystem`'s goal) and `grasp` (X_GF, the controlled frame in the gripper
    frame) in place of the task inputs. Outputs: the NullspaceComposition's.
    """

    def __init__(
        self,
        composition: Composition,
        kinematics: ArmKinematics,
        controllers,
        settings: ComposerSettings | None = None,
        plant_time_step: float = 0.0,
        end_after: int = 0,
    ):
        """`controllers`: name -> Controller, for every name of the composition; the rest
        as NullspaceComposition's."""
        if not isinstance(composition, Composition):
            raise ControllerError(f"a composition system needs a Composition, not {composition!r}")
        missing = [name for name in composition.priority if name not in controllers]
        if missing:
            raise ControllerError(f"no controller named {', '.join(map(repr, missing))}")
        self._controllers = [controllers[name] for name in composition.priority]
        if not all(isinstance(c, Controller) for c in self._controllers):
            raise ControllerError("a composition's controllers are Controllers")
        if not CompiledUpdate.supports(self._controllers):
            raise ControllerError(
                f"composition {composition.label} has a controller without a compiled task; "
                "use ControllerSystems and a NullspaceComposition"
            )
        super().__init__(composition, kinematics, settings, plant_time_step, end_after)
        self._compiled = CompiledUpdate(self._composer, self._controllers, kinematics.chain)

    def _declare_task_inputs(self, composition: Composition, kinematics: ArmKinematics) -> None:
        self._goals = []
        for name, controller in zip(composition.priority, self._controllers, strict=True):
            if controller.goal_type == "joint":
                size = controller.goal_length(kinematics.num_joints)
                port = self.DeclareVectorInputPort(f"goal_{name}", size)
            else:
                port = self.DeclareAbstractInputPort(
                    f"goal_{name}", AbstractValue.Make(FrameGoal(np.eye(4)))
                )
            self._goals.append(port)
        self._grasp = self.DeclareAbstractInputPort("grasp", AbstractValue.Make(RigidTransform()))
        # The goals packed and X_GF as a matrix: recomputed only when an input changes.
        inputs = {self.input_port_ticket(p.get_index()) for p in (*self._goals, self._grasp)}
        self._packed = self.DeclareCacheEntry(
            "packed goals and grasp",
            ValueProducer(lambda: AbstractValue.Make(None), self._calc_packed),
            prerequisites_of_calc=inputs,
        )

    def _calc_packed(self, context, value: AbstractValue) -> None:
        goals = [port.Eval(context) for port in self._goals]
        value.set_value((self._compiled.pack(goals), self._grasp.Eval(context).GetAsMatrix4()))

    def _command(self, context, q_cmd: np.ndarray, progress: Progress):
        tasks, X_GF = self._packed.Eval(context)
        q = self._arm_state.Eval(context)[: self._n]
        return self._compiled.update(q, q_cmd, X_GF, tasks, progress)


@dataclass
class AddedComposition:
    """What `add_composition` added: the composer, its controllers' systems (none when
    compiled) and the inputs the caller connects or exports: one goal input per controller,
    every grasp input (X_GF, one per controller system, or the compiled composer's), and
    the `witnesses` input of each controller system that reads signed distances (connect a
    `ccb.systems.clearance.WitnessSystem`'s output)."""

    composer: NullspaceComposition
    controllers: dict[str, ControllerSystem]
    goal_inputs: dict[str, InputPort]
    grasp_inputs: list[InputPort]
    witness_inputs: list[InputPort] = field(default_factory=list)

    def export(self, builder: DiagramBuilder) -> None:
        """Export the goal inputs as ``goal_<name>``, every grasp input as one ``grasp``, and
        every witnesses input, if any, as one ``witnesses``."""
        for name, port in self.goal_inputs.items():
            builder.ExportInput(port, f"goal_{name}")
        for ports, name in ((self.grasp_inputs, "grasp"), (self.witness_inputs, "witnesses")):
            if ports:
                first, *rest = ports
                exported = builder.ExportInput(first, name)
                for port in rest:
                    builder.ConnectInput(exported, port)


def refuse_witnesses(added: AddedComposition, where: str) -> None:
    """A ControllerError when a controller of `added` reads signed distances (`clearance`)
    where nothing feeds them: today only walkout diagrams do (`WitnessSystem`)."""
    if added.witness_inputs:
        raise ControllerError(
            f"{where} does not feed signed distances: a clearance controller runs in walkouts"
        )


def add_composition(
    builder: DiagramBuilder,
    composition: Composition,
    controllers,
    kinematics: ArmKinematics,
    arm_state: OutputPort,
    *,
    settings: ComposerSettings | None = None,
    plant_time_step: float = 0.0,
    end_after: int = 0,
    compiled: bool = False,
    suffix: str = "",
) -> AddedComposition:
    """Add one composition of `controllers` (name -> Controller) to `builder`, the arm's
    measured state `arm_state` feeding it and its controllers: a `CompiledComposition` when
    `compiled` and every controller has a compiled task, else a `NullspaceComposition` fed
    by one `ControllerSystem` per controller (named ``<name><suffix>``). The other arguments
    are NullspaceComposition's. The caller connects `desired_state` (and `status`, `step`)."""
    composition = Composition.parse(composition)
    missing = [n for n in composition.priority if n not in controllers]
    if missing:
        raise ControllerError(f"no controller named {', '.join(map(repr, missing))}")
    chosen = {name: controllers[name] for name in composition.priority}
    if compiled and CompiledUpdate.supports(chosen.values()):
        composer = builder.AddSystem(
            CompiledComposition(
                composition, kinematics, chosen, settings, plant_time_step, end_after
            )
        )
        composer.set_name(f"{composer.get_name()}{suffix}")
        builder.Connect(arm_state, composer.GetInputPort("arm_state"))
        goals = {name: composer.GetInputPort(f"goal_{name}") for name in chosen}
        return AddedComposition(composer, {}, goals, [composer.GetInputPort("grasp")])
    composer = builder.AddSystem(
        NullspaceComposition(composition, kinematics, settings, plant_time_step, end_after)
    )
    composer.set_name(f"{composer.get_name()}{suffix}")
    builder.Connect(arm_state, composer.GetInputPort("arm_state"))
    systems = {}
    for name, controller in chosen.items():
        system = builder.AddSystem(ControllerSystem(f"{name}{suffix}", controller, kinematics))
        builder.Connect(arm_state, system.GetInputPort("arm_state"))
        builder.Connect(system.GetOutputPort("task"), composer.GetInputPort(f"task_{name}"))
        systems[name] = system
    goals = {name: system.GetInputPort("goal") for name, system in systems.items()}
    grasps = [system.GetInputPort("grasp") for system in systems.values()]
    witnesses = [
        s.GetInputPort("witnesses") for s in systems.values() if s.controller.needs_witnesses
    ]
    return AddedComposition(composer, systems, goals, grasps, witnesses)
