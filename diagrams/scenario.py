"""The typed scenario a station is built from, loadable from YAML with Drake's `yaml_load_typed`."""

import dataclasses as dc
import math
from pathlib import Path

from pydrake.common.yaml import yaml_load_typed
from pydrake.multibody.plant import MultibodyPlantConfig

from ccb.errors import ScenarioError
from ccb.models.furniture import FURNITURE_NAMES


def _default_plant_config() -> MultibodyPlantConfig:
    # SAP: the only discrete solver that honours weld and coupler (mimic finger) constraints.
    return MultibodyPlantConfig(time_step=2e-3, discrete_contact_approximation="sap")


@dc.dataclass
class Placement:
    """Bounds of the constrained random placement of parts on the work table (world frame)."""

    # Bounds of each free part's grasp point [m] and yaw [rad], and the disc [m] in which the
    # right gripper reaches it top-down (measured by IK at 0.9-1.07 m above the floor).
    x: list[float] = dc.field(default_factory=lambda: [0.45, 0.75])
    y: list[float] = dc.field(default_factory=lambda: [-0.75, -0.10])
    reach_center: list[float] = dc.field(default_factory=lambda: [0.0, -0.3])
    reach_radius: float = 0.80
    yaw: list[float] = dc.field(default_factory=lambda: [-math.pi, math.pi])
    # Bounds of a jig part's origin [m] and yaw [rad], so that all its sites stay in reach.
    jig_x: list[float] = dc.field(default_factory=lambda: [0.59, 0.60])
    jig_y: list[float] = dc.field(default_factory=lambda: [-0.22, -0.18])
    jig_yaw: list[float] = dc.field(default_factory=lambda: [-0.05, 0.05])
    clearance: float = 0.03  # [m] kept free between part footprints
    max_tries: int = 2000  # rejection-sampling budget for one station


@dc.dataclass
class Scenario:
    """Everything a station is built from. Fields mirror the YAML keys."""

    seed: int = 0
    furniture: str = "swivel_chair"
    plant_config: MultibodyPlantConfig = dc.field(default_factory=_default_plant_config)
    arm_kp: float = 400.0  # [N m / rad] implicit PD stiffness of every arm joint
    arm_kd: float = 40.0  # [N m s / rad]
    gripper_kp: float = 200.0  # [N / m]
    gripper_kd: float = 10.0  # [N s / m]
    work_table_height: float = 0.76  # [m] of the table's upper surface above the floor
    work_table_x: float = 0.66  # [m] of the table's centre in front of Baxter
    placement: Placement = dc.field(default_factory=Placement)

    def validate(self) -> "Scenario":
        """Raise ScenarioError on the first field that is out of range; returns self."""
        if self.furniture not in FURNITURE_NAMES:
            names = ", ".join(FURNITURE_NAMES)
            raise ScenarioError(f"unknown furniture {self.furniture!r}; choose one of: {names}")
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ScenarioError(f"the seed must be a non-negative integer, not {self.seed!r}")
        dt = self.plant_config.time_step
        if not (math.isfinite(dt) and dt > 0):
            raise ScenarioError(f"the plant time step must be positive, not {dt!r}")
        if self.plant_config.discrete_contact_approximation != "sap":
            raise ScenarioError("the station needs discrete_contact_approximation 'sap' (welds)")
        for name in ("arm_kp", "arm_kd", "gripper_kp", "gripper_kd", "work_table_height"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ScenarioError(f"{name} must be positive, not {value!r}")
        p = self.placement
        for name in ("x", "y", "yaw", "jig_x", "jig_y", "jig_yaw"):
            lo_hi = getattr(p, name)
            if len(lo_hi) != 2 or not lo_hi[0] <= lo_hi[1]:
                raise ScenarioError(f"placement.{name} must be [low, high], not {lo_hi!r}")
        if len(p.reach_center) != 2 or not p.reach_radius > 0:
            raise ScenarioError("placement.reach_center must be [x, y] and reach_radius > 0")
        if p.clearance < 0 or p.max_tries < 1:
            raise ScenarioError("placement.clearance must be >= 0 and max_tries >= 1")
        return self


def load_scenario(path: str | Path | None = None, *, data: str | None = None, **overrides):
    """Load a Scenario from a YAML file or string (missing keys keep their defaults)."""
    try:
        if path is not None:
            if not Path(path).exists():
                raise ScenarioError(f"the scenario file {str(path)!r} does not exist")
            if not Path(path).is_file():
                raise ScenarioError(f"the scenario file {str(path)!r} is not a file")
            scenario = yaml_load_typed(schema=Scenario, filename=str(path), defaults=Scenario())
        elif data is not None:
            scenario = yaml_load_typed(schema=Scenario, data=data, defaults=Scenario())
        else:
            scenario = Scenario()
    except ScenarioError:
        raise
    except Exception as e:  # yaml_load_typed raises RuntimeError/TypeError/yaml errors
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ScenarioError(f"the scenario YAML is malformed: {first}") from None
    for key, value in overrides.items():
        if value is not None:
            setattr(scenario, key, value)
    return scenario.validate()
