"""What happened in a trial: the supervisor's typed events, and its connect records.

The supervisor appends one `Event` at every step start and at every outcome worth
reporting. Code matches events by their fields (`EventMatch`, as the assembly's faults do);
`Event.text` is the log line derived from them, for people and for the trial's row.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from enum import Enum

from ccb.basis import STEP_KINDS, Step
from ccb.errors import ExecutionError


class EventKind(Enum):
    """What an event reports. The values are the words `EventMatch.parse` reads."""

    STEP = "step"  # a step of the action starts: `step`
    RETREAT = "retreat"  # the gripper backs off after a connect action
    NO_IK = "no IK solution"  # a move goes by the pose controller instead
    ESCAPE = "escape"  # a recovery chain's escape starts, or is skipped for `reason`
    NOT_CONVERGED = "did not converge"  # a move ended on bad progress or its time-out: `step`
    LEFT_HAND = "left the hand"  # the held `part` is no longer at the fingers
    CLOSED_ON_NOTHING = "closed on nothing"  # the grasp of `part` closed with no part there
    CONNECTED = "connected"  # `part` passed the connection check onto `target`
    CONNECT_FAILED = "connect failed"  # `part` failed it onto `target`, for `reason`
    TRIAL_FAILED = "trial failed"  # the supervisor stopped, for `reason`
    PLAN_COMPLETE = "plan complete"  # every action of the plan is done


@dataclass(frozen=True)
class Event:
    """One event of a trial: its kind, when, and what it concerns ("" or None: nothing)."""

    t: float  # [s] simulated time, rounded to the millisecond
    kind: EventKind
    action: str = ""  # the plan's action, e.g. "(insert column base)"
    step: Step | None = None  # STEP, NOT_CONVERGED
    part: str = ""
    target: str = ""
    reason: str = ""  # CONNECT_FAILED, TRIAL_FAILED, ESCAPE (skipped)

    @property
    def text(self) -> str:
        """The log line, e.g. "(pick-up seat) move grasp" or "connected seat to column"."""
        k = EventKind
        match self.kind:
            case k.STEP:
                return f"{self.action} {self.step.text}"
            case k.NO_IK:
                return "no IK solution: moving by the pose controller"
            case k.ESCAPE:
                why = f" skipped: {self.reason}" if self.reason else " to the ready pose"
                return f"escape{why}"
            case k.NOT_CONVERGED:
                return f"{self.step.text} did not converge"
            case k.LEFT_HAND:
                return f"{self.part} left the hand"
            case k.CLOSED_ON_NOTHING:
                return f"the grasp closed on nothing ({self.part} not at the fingers)"
            case k.CONNECTED:
                return f"connected {self.part} to {self.target}"
            case k.CONNECT_FAILED | k.TRIAL_FAILED:
                return f"{self.kind.value}: {self.reason}"
            case _:  # RETREAT, PLAN_COMPLETE
                return self.kind.value


@dataclass
class ConnectRecord:
    """One connect action of a trial, with its attempts: `composition` and `p_hat` are the
    first attempt's entry (a composition's label, or a recovery chain's, "escape → c") and
    its p̂; each attempt records its own (`Connect`)."""

    action: str
    part: str
    target: str
    composition: str
    p_hat: float | None
    attempts: list = field(default_factory=list)
    selection_s: float | None = None  # [s] choosing the composition (online: its walkouts;
    # conditioned: every attempt's selection)


_WHEN = re.compile(r"\s*(?:(\([^()]*\)))?\s*(.*?)\s*\Z", re.DOTALL)


@dataclass(frozen=True)
class EventMatch:
    """Which events something waits for: those whose given fields are equal (None: any)."""

    kind: EventKind | None = None
    action: str | None = None
    step: Step | None = None

    @classmethod
    def parse(cls, when: str) -> EventMatch:
        """The match `when` spells: ``[(<action>)] [<what>]``, where <what> is a step, as
        the log writes it (``move ready``, ``connect``), for that step's start; or an
        `EventKind` value (``connected``, ``left the hand``); or nothing, for any event.
        ``"(insert column base) compose"`` is the start of that action's compose step.
        An ExecutionError for anything else."""
        m = _WHEN.match(when) if isinstance(when, str) else None
        if m is None:
            raise ExecutionError(f"an event to wait for is text, not {when!r}")
        action, what = m.group(1), m.group(2)
        if not what:
            return cls(action=action)
        kinds = {k.value: k for k in EventKind if k is not EventKind.STEP}
        if what in kinds:
            return cls(kinds[what], action)
        kind, _, target = what.partition(" ")
        if kind in STEP_KINDS:
            return cls(EventKind.STEP, action, Step(kind, target.strip() or None))
        raise ExecutionError(
            f"no event is {when!r}: write [(<action>)] and a step (e.g. 'move ready', "
            f"'compose') or one of: {', '.join(kinds)}"
        )

    def __call__(self, event: Event) -> bool:
        """Whether `event` is one of those this matches."""
        return (
            (self.kind is None or event.kind is self.kind)
            and (self.action is None or event.action == self.action)
            and (self.step is None or event.step == self.step)
        )
