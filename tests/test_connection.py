"""The IKEA connection check: presets, each test in turn, and typed errors on bad input."""

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from ccb.connection import (
    BAXTER,
    CCB,
    DEFAULT,
    PRESETS,
    STRICT,
    ConnectionTolerances,
    check_connection,
)
from ccb.errors import ExecutionError, ScenarioError

SITE = RigidTransform(RollPitchYaw(0.1, -0.2, 0.7), [0.5, -0.1, 0.8]).GetAsMatrix4()
SQUARE = (0, 90, 180, 270)


def moved(X, rpy=(0, 0, 0), xyz=(0, 0, 0)):
    """X followed by a motion expressed in its own frame."""
    return X @ RigidTransform(RollPitchYaw(rpy), xyz).GetAsMatrix4()


@pytest.mark.parametrize("tol", PRESETS.values())
def test_coincident_sites_pass_every_preset(tol):
    check = check_connection(SITE, SITE.copy(), SQUARE, tol)
    assert check and check.passed and check.reason == ""
    assert check.distance == 0 and check.up_angle < 1e-6 and check.forward_angle < 1e-6


def test_distance_limits():
    assert check_connection(SITE, moved(SITE, xyz=(0.004, 0, 0)), SQUARE)  # sideways
    assert check_connection(SITE, moved(SITE, xyz=(0.005, 0, 0)), SQUARE)  # R = 0: no projection
    far = check_connection(SITE, moved(SITE, xyz=(0, 0.015, 0)), SQUARE)
    assert not far and far.reason == "sites 15 mm apart (limit 10 mm)"
    assert math.isclose(far.distance, 0.015)
    assert check_connection(SITE, moved(SITE, xyz=(0, 0.015, 0)), SQUARE, BAXTER)


def test_projection_matters_only_beyond_half_the_distance_limit():
    along = check_connection(SITE, moved(SITE, xyz=(0, 0, 0.07)), SQUARE, DEFAULT)
    assert along and math.isclose(along.projection, 1.0)
    sideways = check_connection(SITE, moved(SITE, xyz=(0.07, 0, 0)), SQUARE, DEFAULT)
    assert not sideways and "|projection| 0.00, limit 0.3" in sideways.reason
    assert check_connection(SITE, moved(SITE, xyz=(0.04, 0, 0)), SQUARE, DEFAULT)  # < P/2


def test_tilted_up_axis_fails():
    check = check_connection(SITE, moved(SITE, rpy=(0.2, 0, 0)), SQUARE)
    assert not check and check.reason.startswith("up axes 11.5° apart (limit 5.7°)")
    assert math.isclose(check.up_angle, 0.2)
    assert check_connection(SITE, moved(SITE, rpy=(0.2, 0, 0)), SQUARE, DEFAULT)


def test_forward_axis_within_the_allowed_angles():
    quarter = moved(SITE, rpy=(0, 0, math.pi / 2))
    square = check_connection(SITE, quarter, SQUARE)
    assert square and square.forward_angle < 1e-6
    assert check_connection(SITE, quarter, ())  # any rotation
    only_zero = check_connection(SITE, quarter, (0,))
    assert not only_zero and only_zero.reason.startswith("forward axes 90.0° apart")
    assert math.isclose(only_zero.forward_angle, math.pi / 2)
    assert check_connection(SITE, quarter, (90,))  # X_W2 = X_W1 Rz(+90°)
    assert not check_connection(SITE, quarter, (-45, 45))


def test_opposite_up_axes_fail():
    flipped = moved(SITE, rpy=(math.pi, 0, 0))
    for angles in (SQUARE, ()):
        check = check_connection(SITE, flipped, angles, BAXTER)
        assert not check and math.isclose(check.up_angle, math.pi) and "up axes" in check.reason


def test_presets():
    assert (DEFAULT.P, DEFAULT.U, DEFAULT.F, DEFAULT.R) == (0.1, 0.9, 0.9, 0.3)
    assert (BAXTER.P, BAXTER.U, BAXTER.F, BAXTER.R) == (0.15, 0.8, 0.8, 0.2)
    assert (STRICT.P, STRICT.U, STRICT.F, STRICT.R) == (0.02, 0.99, 0.99, 0.0)
    assert (CCB.P, CCB.U, CCB.F, CCB.R) == (0.01, 0.995, 0.995, 0.0)
    assert math.isclose(CCB.up_angle, 0.1, rel_tol=1e-3)  # [rad], 5.7°
    with pytest.raises(AttributeError):
        CCB.P = 1.0  # frozen


def test_ccb_is_at_least_as_strict_as_strict():
    assert CCB.P <= STRICT.P
    assert CCB.U >= STRICT.U
    assert CCB.F >= STRICT.F
    assert CCB.R >= STRICT.R


def test_drake_transforms_are_accepted():
    X = RigidTransform(SITE)
    assert check_connection(X, X, SQUARE)


@pytest.mark.parametrize(
    "bad",
    [
        np.full((4, 4), np.nan),
        np.eye(3),
        np.diag([2.0, 1, 1, 1]),  # scaled
        np.diag([-1.0, 1, 1, 1]),  # reflected
        [["a"] * 4] * 4,
    ],
)
def test_bad_poses_are_execution_errors(bad):
    with pytest.raises(ExecutionError, match="X_W2"):
        check_connection(SITE, bad)


@pytest.mark.parametrize("angles", [(math.nan,), ("ninety",), 90])
def test_bad_angles_are_execution_errors(angles):
    with pytest.raises(ExecutionError, match="angles"):
        check_connection(SITE, SITE, angles)


@pytest.mark.parametrize(
    "values", [(0.0, 0.9, 0.9, 0.3), (0.1, 1.5, 0.9, 0.3), (0.1, 0.9, 0.9, -0.1), (math.inf,) * 4]
)
def test_bad_tolerances_are_scenario_errors(values):
    with pytest.raises(ScenarioError):
        ConnectionTolerances(*values)
