"""The settings a scenario nests (`ccb.diagrams.scenario.Scenario`): how compositions run,
how the supervisor executes a plan, and how walkouts sample and step. Plain dataclasses,
Drake-free and cheap to import, each checked on construction and by `validate` (a YAML load
sets fields one by one)."""

import numbers
from dataclasses import dataclass, field

from ccb.checks import is_finite
from ccb.errors import ControllerError

CONTROLLER_PERIOD = 0.05  # [s] every composition's update period (20 Hz), and the supervisor's
MAX_PERIOD = 1.0  # [s] a controller that updates more slowly than this is not reactive
# Plant steps per controller update at most: a plant step is at most one period and at least
# 1/MAX_STEPS_PER_UPDATE of it, so that a tiny time step cannot make a run endless.
MAX_STEPS_PER_UPDATE = 1000
MAX_OBSTACLES = 8  # a walkout's clutter, at most (`ccb.diagrams.obstacles`)
FORMULAS = ("projection", "task_priority")
DEFAULT_FORMULA = "task_priority"  # what every composition in ccb runs


@dataclass(unsafe_hash=True)
class ComposerSettings:
    """How a composition turns controller steps into a joint step. A value: hashed by its
    fields (walkout configs are cache keys), so copy it with `dataclasses.replace` rather
    than change it once in use."""

    period: float = CONTROLLER_PERIOD  # [s] between updates
    formula: str = DEFAULT_FORMULA  # or "projection", the paper's plain form
    window: int = 20  # [updates] without progress before bad progress
    progress: float = 0.01  # fraction of φ_a that counts as progress
    min_step: float = 1e-7  # [rad] an applied step shorter than this is no step
    margin: float = 0.01  # [rad] kept from each position limit
    centering: float = 0.05  # gain of the joint-centring task; 0 turns it off

    def __post_init__(self):
        self.validate()

    def validate(self) -> "ComposerSettings":
        """Raise ControllerError on the first setting of the wrong type or out of range;
        returns self."""
        if not (is_finite(self.period) and 0 < self.period <= MAX_PERIOD):
            raise ControllerError(
                f"the update period must be in (0, {MAX_PERIOD:g}] s, not {self.period!r}"
            )
        if not (isinstance(self.formula, str) and self.formula in FORMULAS):
            raise ControllerError(
                f"unknown formula {self.formula!r}; use one of {', '.join(FORMULAS)}"
            )
        window = self.window
        if isinstance(window, bool) or not isinstance(window, numbers.Integral) or window < 1:
            raise ControllerError(f"the window must be a positive integer, not {window!r}")
        if not (is_finite(self.progress) and 0 <= self.progress < 1):
            raise ControllerError(f"progress must be a fraction in [0, 1), not {self.progress!r}")
        for name in ("min_step", "margin", "centering"):
            value = getattr(self, name)
            if not (is_finite(value) and value >= 0):
                raise ControllerError(f"{name} must be a number >= 0, not {value!r}")
        return self


@dataclass
class SupervisorSettings:
    """The time-outs [s], offsets [m], angles [rad] and retry bounds of the supervisor (the
    arm it drives is the scenario's `arm`)."""

    pick_up: str = "pick-up"  # the action that grasps a part: recoveries start it again
    move_timeout: float = 8.0  # [s] a move that has not converged by then is over
    compose_updates: int = 300  # T of the compose step
    gripper_time: float = 0.4  # [s] for the fingers to open or close; also the retreat's
    pre_grasp: float = 0.10  # [m] back-off along the gripper's approach axis
    lift: float = 0.15  # [m] post-grasp lift, world up, at least
    ready: float = 0.06  # [m] the held part's site above its target site
    transit: float = 0.10  # [m] moves arrive from this much higher, at least
    clearance: float = 0.05  # [m] a carried part's bottom above the tallest standing part
    approach_steps: int = 4  # IK waypoints from the pre-grasp down to the grasp
    # [rad] the largest joint change from one approach waypoint to the next that is still one
    # IK branch: a swing between branches swept a table leg over.
    branch_jump: float = 0.5
    retreat: float = 0.10  # [m] after releasing a connected part
    grasp_tolerance: float = 0.01  # [m] gripper frame to grasp frame, to close on the part
    # [m] gripper frame to a held part's grasp frame beyond which the part has left the hand:
    # well above a weld's sag (millimetres), well below a drop.
    in_hand: float = 0.03
    # [m] a carried part first rises straight up only from more than this below `carry_z`,
    # so that a gripper already at carrying height does not rise again for nothing.
    carry_slack: float = 0.01
    max_connect_attempts: int = 3
    max_pickups: int = 3  # per part: the first pick-up and the recoveries
    retry: str = "same"  # after a failed connect: "same" composition or "next" best

    def __post_init__(self):
        self.validate()

    def validate(self) -> "SupervisorSettings":
        """Returns self, or raises ControllerError on the first setting of the wrong type or
        out of range: the pick-up a name, times [s], the
        grasp and in-hand tolerances [m] and the branch jump [rad] positive, distances [m]
        >= 0, counts positive integers, retry "same" or "next"."""
        if not (isinstance(self.pick_up, str) and self.pick_up):
            raise ControllerError(f"the supervisor's pick_up names an action, not {self.pick_up!r}")
        for name in (
            "move_timeout", "gripper_time", "grasp_tolerance", "in_hand", "branch_jump",
        ):  # fmt: skip
            if not (is_finite(value := getattr(self, name)) and value > 0):
                raise ControllerError(f"the supervisor's {name} must be positive, not {value!r}")
        for name in (
            "pre_grasp", "lift", "ready", "transit", "clearance", "retreat", "carry_slack",
        ):  # fmt: skip
            if not (is_finite(value := getattr(self, name)) and value >= 0):
                raise ControllerError(f"the supervisor's {name} must be >= 0 m, not {value!r}")
        for name in ("compose_updates", "approach_steps", "max_connect_attempts", "max_pickups"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ControllerError(
                    f"the supervisor's {name} must be a positive integer, not {value!r}"
                )
        if self.retry not in ("same", "next"):
            raise ControllerError(f"unknown retry {self.retry!r}; choose same or next")
        return self


@dataclass
class WalkoutSettings:
    """How walkouts sample their states and step their plant (`WalkoutConfig.from_scenario`;
    the estimate's own time step, when given, overrides `time_step`)."""

    # [s] the dynamic walkout plant's step: one per controller update, its command's end
    # point reached within the step (the walkout module's fidelity note).
    time_step: float = CONTROLLER_PERIOD
    sample_tries: int = 1000  # rejection-sampling budget for one collision-free configuration
    # [m] ready starts: the held part's site this far above its goal, along z, uniformly.
    ready_distance: list[float] = field(default_factory=lambda: [0.05, 0.07])

    def __post_init__(self):
        self.validate()

    def validate(self) -> "WalkoutSettings":
        """Returns self, or raises ControllerError on the first setting of the wrong type or
        out of range."""
        if not (is_finite(self.time_step) and 0 < self.time_step <= MAX_PERIOD):
            raise ControllerError(
                f"the walkout time step must be in (0, {MAX_PERIOD:g}] s, not {self.time_step!r}"
            )
        tries = self.sample_tries
        if isinstance(tries, bool) or not isinstance(tries, numbers.Integral) or tries < 1:
            raise ControllerError(f"sample_tries must be a positive integer, not {tries!r}")
        d = self.ready_distance
        if not (
            isinstance(d, list | tuple)
            and len(d) == 2
            and all(map(is_finite, d))
            and 0 <= d[0] <= d[1] <= 1.0
        ):
            raise ControllerError(f"the ready distance must be [low, high] in [0, 1] m, not {d!r}")
        return self


CONTACT_APPROXIMATIONS = ("sap", "similar", "lagged")  # Drake's; TAMSI ignores PD gains
CONTACT_MODELS = ("point", "hydroelastic_with_fallback")


@dataclass(frozen=True)
class WalkoutPlant:
    """The dynamic walkout plant's contact: Drake's options, for fidelity studies
    (`ccb.diagrams.fidelity`). The default is the plant every estimate is made with; a
    walkout run (`run_walkouts`) refuses any other, since its tables would not say so.

    approximation: the discrete contact approximation (SAP's convex one, or its `similar`
    and `lagged` variants, which model dissipation by Hunt-Crossley);
    contact_model: point contact, or hydroelastic where both geometries are compliant;
    near_rigid_threshold: SAP's β in (0, 1] (Castro et al.): contact stiffer than what
    the step resolves is regularised to the near-rigid regime; smaller is stiffer;
    stiffness [N/m], friction (μ, static and dynamic), relaxation_time [s] (SAP's
    dissipation), hunt_crossley [s/m] and margin [m] (hydroelastic), when set, replace
    those proximity properties of every geometry; None keeps the models' own."""

    approximation: str = "sap"
    contact_model: str = "point"
    near_rigid_threshold: float = 1.0
    stiffness: float | None = None  # [N/m] point contact
    friction: float | None = None  # μ, dimensionless
    relaxation_time: float | None = None  # [s]
    hunt_crossley: float | None = None  # [s/m]
    margin: float | None = None  # [m]

    def __post_init__(self):
        self.validate()

    @property
    def default(self) -> bool:
        """Whether this is the plant estimates are made with."""
        return self == WalkoutPlant()

    def validate(self) -> "WalkoutPlant":
        """Returns self, or raises ControllerError naming the first bad option."""
        if self.approximation not in CONTACT_APPROXIMATIONS:
            raise ControllerError(
                f"unknown contact approximation {self.approximation!r}; choose "
                f"{', '.join(CONTACT_APPROXIMATIONS)}"
            )
        if self.contact_model not in CONTACT_MODELS:
            choices = " or ".join(CONTACT_MODELS)
            raise ControllerError(f"unknown contact model {self.contact_model!r}; choose {choices}")
        beta = self.near_rigid_threshold
        if not (is_finite(beta) and 0 < beta <= 1):
            raise ControllerError(f"the near-rigid threshold must be in (0, 1], not {beta!r}")
        for name in ("stiffness", "friction", "relaxation_time", "hunt_crossley", "margin"):
            value = getattr(self, name)
            if value is not None and not (is_finite(value) and value >= 0):
                raise ControllerError(f"the plant's {name} must be a number >= 0, not {value!r}")
        return self

    def properties(self) -> dict[tuple[str, str], float]:
        """The proximity properties (group, name) -> value that replace the models' own."""
        names = {
            "stiffness": ("material", "point_contact_stiffness"),
            "relaxation_time": ("material", "relaxation_time"),
            "hunt_crossley": ("material", "hunt_crossley_dissipation"),
            "margin": ("hydroelastic", "margin"),
        }
        return {key: float(v) for f, key in names.items() if (v := getattr(self, f)) is not None}
