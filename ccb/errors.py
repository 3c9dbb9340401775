"""Typed errors raised by ccb. The CLI turns each into one sentence and a non-zero exit."""


class CcbError(Exception):
    """Base class of every error ccb raises on bad input or a failed run."""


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
