"""The typed scenario a station is built from, loadable from YAML with Drake's `yaml_load_typed`.

The YAML is first read by `ccb.io.load_yaml` (no aliases, duplicate keys, deep nesting or
files over 1 MiB), then typed by `yaml_load_typed`; `Scenario.validate` checks every field's
type and range, whether the scenario came from YAML or from Python.
"""

import copy
import dataclasses as dc
import math
import os
from pathlib import Path

import numpy as np
from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

from ccb.checks import is_integer, is_real
from ccb.errors import ControllerError, ModelError, ScenarioError
from ccb.io import MAX_YAML_BYTES, load_yaml
from ccb.models.furniture import furniture_names
from ccb.models.robot import (
    DEFAULT_ROBOT,
    ArmDescription,
    Placement,
    RobotDescription,
    Workspace,
    load_robot,
)
from ccb.settings import (
    MAX_STEPS_PER_UPDATE,
    ComposerSettings,
    SupervisorSettings,
    WalkoutSettings,
)

MAX_DISTANCE = 10.0  # [m] of any position or length from the robot's base: the station's size
MAX_YAW = 4 * math.pi  # [rad] of a yaw bound
MAX_TRIES = 10_000  # placement draws per part: the worst case is a few seconds per restart
MAX_SEED = 2**64 - 1
CONTACT_MODELS = ("point", "hydroelastic", "hydroelastic_with_fallback")
CONTACT_SURFACES = ("triangle", "polygon")


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP: the only discrete solver that honours weld and coupler (mimic finger) constraints.
    return MultibodyPlantConfig(time_step=2e-3, discrete_contact_approximation="sap")


@dc.dataclass
class Scenario:
    """Everything a station is built from. Fields mirror the YAML keys.

    The work table and the placement default to the arm's workspace in the robot's
    description (`workspace`); a YAML file's `placement` keys override that arm's."""

    seed: int = 0
    robot: str = DEFAULT_ROBOT  # a shipped robot (`robot_names`) or a description YAML
    arm: str = ""  # the arm that assembles, walks out and composes; "": the robot's first
    furniture: str = "swivel_chair"  # a piece on the furniture path (`furniture_dirs`)
    # Directories searched for pieces after the shipped ones (the CLI's --furniture-path).
    furniture_path: list[str] = dc.field(default_factory=list)
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    work_table_height: float | None = None  # [m] of the table's surface; None: the arm's
    work_table_x: float | None = None  # [m] of the table's centre; None: the arm's
    placement: Placement | None = None  # None: the arm's workspace's
    composer: ComposerSettings = dc.field(default_factory=ComposerSettings)  # every composition
    supervisor: SupervisorSettings = dc.field(default_factory=SupervisorSettings)
    walkout: WalkoutSettings = dc.field(default_factory=WalkoutSettings)  # the estimates'

    def validate(self) -> "Scenario":
        """Raise ScenarioError on the first field of the wrong type or out of range; returns
        self. Every number must be finite; lengths are within MAX_DISTANCE, yaws within
        MAX_YAW, the plant step within one controller period and at least
        1/MAX_STEPS_PER_UPDATE of it; the composer and supervisor settings as they check."""
        path = self.furniture_path
        if not isinstance(path, list | tuple) or not all(
            isinstance(d, str | os.PathLike) for d in path
        ):
            raise ScenarioError(f"furniture_path must be a list of directories, not {_show(path)}")
        try:
            names = furniture_names(path)
        except ModelError as e:
            raise ScenarioError(str(e)) from None
        if not isinstance(self.furniture, str) or self.furniture not in names:
            raise ScenarioError(
                f"unknown furniture {_show(self.furniture)}; choose one of: {', '.join(names)}"
            )
        seed = self.seed
        if not is_integer(seed) or seed < 0:
            raise ScenarioError(f"the seed must be a non-negative integer, not {_show(seed)}")
        if seed > MAX_SEED:
            raise ScenarioError("the seed must be below 2**64")
        for name, cls in (
            ("composer", ComposerSettings),
            ("supervisor", SupervisorSettings),
            ("walkout", WalkoutSettings),
        ):
            settings = getattr(self, name)
            if not isinstance(settings, cls):
                raise ScenarioError(f"{name} must be a {cls.__name__}, not {_show(settings)}")
            try:
                settings.validate()
            except ControllerError as e:
                raise ScenarioError(f"the scenario's {name} settings: {e}") from None
        self.arm_description()  # the robot loads and has the arm
        self._validate_plant_config()
        w = self.workspace()
        _number(w.work_table_height, "work_table_height", 0.0, True, MAX_DISTANCE, " m")
        _number(w.work_table_x, "work_table_x", -MAX_DISTANCE, False, MAX_DISTANCE, " m")
        p = w.placement
        if not isinstance(p, Placement):
            raise ScenarioError(f"placement must be a Placement, not {type(p).__name__}")
        for name in ("x", "y", "jig_x", "jig_y"):
            _interval(getattr(p, name), f"placement.{name}", MAX_DISTANCE, " m")
        for name in ("yaw", "jig_yaw"):
            _interval(getattr(p, name), f"placement.{name}", MAX_YAW, " rad")
        center = p.reach_center
        if not (_is_pair(center) and all(abs(v) <= MAX_DISTANCE for v in center)):
            raise ScenarioError(
                f"placement.reach_center must be [x, y], finite and within ±{MAX_DISTANCE:g} m, "
                f"not {_show(center)}"
            )
        _number(p.reach_radius, "placement.reach_radius", 0.0, True, MAX_DISTANCE, " m")
        _number(p.clearance, "placement.clearance", 0.0, False, MAX_DISTANCE, " m")
        if not is_integer(p.max_tries) or not 1 <= p.max_tries <= MAX_TRIES:
            raise ScenarioError(
                f"placement.max_tries must be an integer in [1, {MAX_TRIES}], "
                f"not {_show(p.max_tries)}"
            )
        return self

    def robot_description(self) -> RobotDescription:
        """The robot's description (`load_robot`), or a ScenarioError saying why not."""
        if not isinstance(self.robot, str):
            raise ScenarioError(f"robot must be a name or a YAML file, not {_show(self.robot)}")
        try:
            return load_robot(self.robot)
        except ModelError as e:
            raise ScenarioError(str(e)) from None

    def arm_description(self) -> ArmDescription:
        """The description of the arm that works (`arm`, or the robot's first)."""
        if not isinstance(self.arm, str):
            raise ScenarioError(f"arm must be an arm's name, not {_show(self.arm)}")
        try:
            return self.robot_description().arm(self.arm)
        except ModelError as e:
            raise ScenarioError(str(e)) from None

    def robot_arm(self) -> str:
        """The arm that works as "<robot>/<arm>", as estimate tables record it."""
        return f"{self.robot_description().name}/{self.arm_description().name}"

    def workspace(self) -> Workspace:
        """The arm's workspace with this scenario's work table and placement, where set."""
        w = self.arm_description().workspace
        return Workspace(
            work_table_x=w.work_table_x if self.work_table_x is None else self.work_table_x,
            work_table_height=(
                w.work_table_height if self.work_table_height is None else self.work_table_height
            ),
            work_table_size=list(w.work_table_size),
            placement=w.placement if self.placement is None else self.placement,
        )

    def _validate_plant_config(self) -> None:
        config = self.plant_config
        if not isinstance(config, MultibodyPlantConfig):
            raise ScenarioError(
                f"plant_config must be a MultibodyPlantConfig, not {type(config).__name__}"
            )
        dt = config.time_step
        if not (math.isfinite(dt) and dt > 0):
            raise ScenarioError(f"the plant time step must be positive, not {dt!r}")
        period = self.composer.period
        if not period / MAX_STEPS_PER_UPDATE <= dt <= period:
            raise ScenarioError(
                f"the plant time step must be in [{period / MAX_STEPS_PER_UPDATE:g}, {period:g}] s "
                f"(one to {MAX_STEPS_PER_UPDATE} plant steps per controller update), not {dt!r}"
            )
        if config.discrete_contact_approximation != "sap":
            raise ScenarioError("the station needs discrete_contact_approximation 'sap' (welds)")
        for name, choices in (
            ("contact_model", CONTACT_MODELS),
            ("contact_surface_representation", CONTACT_SURFACES),
        ):
            if getattr(config, name) not in choices:
                raise ScenarioError(
                    f"plant_config.{name} must be one of {', '.join(choices)}, "
                    f"not {getattr(config, name)!r}"
                )
        # Drake aborts the process (not an exception) on some of these out of range.
        for name in ("penetration_allowance", "stiction_tolerance"):
            _number(getattr(config, name), f"plant_config.{name}", low=0.0, open_low=True)
        _number(config.sap_near_rigid_threshold, "plant_config.sap_near_rigid_threshold", 0.0)


def _finite(value) -> float | None:
    """`value` as a float when it is a finite real number (not a bool), else None."""
    if not is_real(value):
        return None
    try:
        number = float(value)
    except (OverflowError, ValueError):
        return None
    return number if math.isfinite(number) else None


def _show(value) -> str:
    """A short repr of a user's value (a huge integer has no repr within Python's limit)."""
    if is_integer(value) and abs(value) > MAX_SEED:
        return "a huge integer"
    return repr(value)[:80]


def _number(value, name: str, low: float, open_low: bool = False, high=math.inf, unit="") -> None:
    """Raise ScenarioError unless `value` is a finite number in [low, high] (or (low, high])."""
    number = _finite(value)
    if number is None or number < low or (open_low and number == low) or number > high:
        if low == 0:
            low_text = "positive" if open_low else "non-negative"
        else:
            low_text = f"at least {low:g}{unit}"
        high_text = f" and at most {high:g}{unit}" if math.isfinite(high) else ""
        raise ScenarioError(
            f"{name} must be {low_text}{high_text} (a finite number), not {_show(value)}"
        )


def _is_pair(value) -> bool:
    return (
        isinstance(value, list | tuple | np.ndarray)
        and len(value) == 2
        and all(_finite(v) is not None for v in value)
    )


def _interval(value, name: str, bound: float, unit: str) -> None:
    if not (_is_pair(value) and value[0] <= value[1] and all(abs(v) <= bound for v in value)):
        raise ScenarioError(
            f"{name} must be [low, high], finite and within ±{bound:.4g}{unit}, not {_show(value)}"
        )


class _YamlError(ScenarioError):
    """load_yaml's refusal, re-worded as the other malformed-scenario messages are."""


def _scenario_text(path: Path) -> str:
    """The text of a scenario file: a regular file, UTF-8, at most MAX_YAML_BYTES."""
    if not path.exists():
        raise ScenarioError(f"the scenario file {str(path)!r} does not exist")
    if not path.is_file():
        raise ScenarioError(f"the scenario file {str(path)!r} is not a file")
    try:
        with path.open("rb") as f:
            data = f.read(MAX_YAML_BYTES + 1)
    except OSError as e:
        raise ScenarioError(f"cannot read the scenario file {str(path)!r}: {e.strerror}") from None
    if len(data) > MAX_YAML_BYTES:
        raise ScenarioError(f"the scenario file {str(path)!r} is larger than 1 MiB")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError:
        raise ScenarioError("the scenario YAML is malformed: it is not UTF-8 text") from None


def _defaults(raw) -> Scenario:
    """The defaults a scenario's YAML is read over: its robot's and arm's workspace, so that
    `placement` keys override that arm's placement, not another's."""
    defaults = Scenario()
    if isinstance(raw, dict) and isinstance(raw.get("robot", ""), str):
        defaults.robot = raw.get("robot") or DEFAULT_ROBOT
        defaults.arm = raw.get("arm") if isinstance(raw.get("arm"), str) else ""
        try:
            placement = defaults.arm_description().workspace.placement
        except ScenarioError:
            return Scenario()  # validate() names the bad robot or arm
        defaults.placement = copy.deepcopy(placement)
    return defaults


def load_scenario(path: str | Path | None = None, *, data: str | None = None, **overrides):
    """Load a Scenario from a YAML file or string (missing keys keep their defaults).

    `overrides` set fields by name (None leaves a field as loaded); the result is validated.
    """
    unknown = sorted(set(overrides) - {f.name for f in dc.fields(Scenario)})
    if unknown:
        raise ScenarioError(f"unknown scenario field(s): {', '.join(unknown)}")
    if path is not None:
        data = _scenario_text(Path(path))
    if data is None:
        scenario = Scenario()
    else:
        if not isinstance(data, str):
            raise ScenarioError(f"the scenario YAML must be text, not {type(data).__name__}")
        try:
            raw = load_yaml(data, _YamlError, "it")  # aliases, duplicate keys, depth, size
        except _YamlError as e:
            raise ScenarioError(f"the scenario YAML is malformed: {e}") from None
        if isinstance(raw, dict):  # the robot and arm decide the placement's defaults
            raw.update({k: overrides[k] for k in ("robot", "arm") if overrides.get(k) is not None})
        if isinstance(raw, dict) and not isinstance(raw.get("furniture_path", []), list):
            raise ScenarioError(  # yaml_load_typed would read a string as its characters
                "the scenario's furniture_path must be a list of directories, "
                f"not {_show(raw['furniture_path'])}"
            )
        try:
            scenario = yaml_load_typed(schema=Scenario, data=data, defaults=_defaults(raw))
        except Exception as e:  # yaml_load_typed raises RuntimeError/TypeError/yaml errors
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise ScenarioError(f"the scenario YAML is malformed: {first}") from None
    for key, value in overrides.items():
        if value is not None:
            setattr(scenario, key, value)
    return scenario.validate()
