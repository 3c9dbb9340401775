"""Typed errors raised by ccb. The CLI turns each into one sentence and a non-zero exit.

A message is bounded at construction (`MAX_MESSAGE` characters, one line), wherever it is
raised: an error that quotes a user's value (an expanded YAML value, a huge path) stays one
short sentence, keeping its head and its tail (where the advice is).
"""

MAX_MESSAGE = 300  # [characters]


def short(text: object, limit: int = MAX_MESSAGE) -> str:
    """`text` as one line of at most `limit` characters: its head and tail around an ellipsis."""
    line = " ".join(str(text).split())
    if len(line) <= limit:
        return line
    tail = limit // 4
    return f"{line[: limit - tail - 3]} … {line[-tail:]}"


class CcbError(Exception):
    """Base class of every error ccb raises on bad input or a failed run."""

    def __init__(self, message: object = "", *args: object) -> None:
        super().__init__(short(message), *args)


class ScenarioError(CcbError):
    """A scenario (YAML or dataclass) is malformed or out of range."""


class ModelError(CcbError):
    """A robot or furniture model is missing, unknown or inconsistent."""


class ControllerError(CcbError):
    """A controller, composition or goal is unknown, repeated or unreachable."""


class BasisError(CcbError):
    """A causal control basis is malformed: unknown names, cycles, missing steps."""


class EstimatesError(CcbError):
    """An estimates file is missing, malformed, out of range or for another basis."""


class PlanningError(CcbError):
    """A task cannot be planned: unsolvable goal, unknown part or rejected PDDL."""


class ExecutionError(CcbError):
    """A simulation or walkout failed in a way the caller must hear about."""
