"""The runner's boundary: a start state given to online walkouts is checked before any walkout
runs, so a NaN never reaches Drake (whose failed assertion would end the process)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw

from ccb.diagrams.runner import estimate, run_walkouts
from ccb.diagrams.walkout import WalkoutConfig
from ccb.errors import CcbError, EstimatesError

Q = [0.1, -0.5, 0.0, 0.8, 0.0, 1.2, 0.0]  # [rad] the arm's 7 joints
POSE = RigidTransform(RollPitchYaw(0.1, 0.2, 0.3), [0.6, -0.2, 0.8])


def bad_pose(change) -> np.ndarray:
    X = POSE.GetAsMatrix4()
    change(X)
    return X


def scale(X):
    X[0, 0] = 2.0


def nudge(X):
    X[0, 1] += 1e-4


def nan_translation(X):
    X[0, 3] = math.nan


def mirror(X):
    X[:3, 0] *= -1.0


def transpose(X):
    X[:] = X.T.copy()


NAN, INF = math.nan, math.inf
CASES = {
    "nan-q-start": (([NAN] * 7, [0.0] * 7, np.eye(4)), "joint positions must be finite"),
    "inf-q-goal": ((Q, [*Q[:6], INF], np.eye(4)), "joint positions must be finite"),
    "6-joints": ((Q[:6], Q[:6], np.eye(4)), "two vectors of 7 joint positions"),
    "8-joints": (([*Q, 0.0], [*Q, 0.0], np.eye(4)), "two vectors of 7 joint positions"),
    "lengths-differ": ((Q, Q[:6], np.eye(4)), "two vectors of 7 joint positions"),
    "3x3-pose": ((Q, Q, np.eye(3)), "a 4x4 pose"),
    "text": ((Q, ["a"] * 7, np.eye(4)), "two vectors of 7 joint positions"),
    "two-parts": ((Q, Q), "two vectors of 7 joint positions"),
    "scaled-rotation": ((Q, Q, bad_pose(scale)), "rigid transform"),
    "rotation-off-by-1e-4": ((Q, Q, bad_pose(nudge)), "orthonormal to 1e-06"),
    "reflection": ((Q, Q, bad_pose(mirror)), "rigid transform"),
    "transposed": ((Q, Q, bad_pose(transpose)), "bottom row 0 0 0 1"),
    "nan-translation": ((Q, Q, bad_pose(nan_translation)), "finite rigid transform"),
    "nan-RigidTransform": (
        (Q, Q, RigidTransform([NAN, 0.0, 0.0])),  # pydrake takes it
        "finite rigid transform",
    ),
}


@pytest.mark.parametrize(("start", "message"), CASES.values(), ids=CASES.keys())
def test_a_bad_start_state_is_refused_before_any_walkout(start, message):
    with pytest.raises(EstimatesError, match=message):
        run_walkouts(WalkoutConfig(), ["pos ◁ rot"], 1, 0, workers=1, start=start, progress=False)


def test_the_issue_case_nan_at_dynamic_fidelity_is_one_error_not_an_exit():
    start = ([NAN] * 7, [0.0] * 7, np.eye(4))
    with pytest.raises(EstimatesError, match="finite") as raised:
        estimate(None, "insert", n=1, method="online", start=start, progress=False)
    assert "\n" not in str(raised.value)


def test_a_good_start_state_still_runs_as_given():
    X = POSE.GetAsMatrix4()
    X[0, 1] += 1e-9  # rounding from a pose read back from a file is accepted as it is
    for pose in (POSE, X):
        (r,) = run_walkouts(
            WalkoutConfig(fidelity="kinematic", steps=20), ["pos ◁ rot"], 1, 0, workers=1,
            start=(Q, Q, pose), progress=False,
        )  # fmt: skip
        assert r.error is None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"time_step": "0.05"}, r"time step \[s\] must be a number"),
        ({"time_step": 1e-9, "n": 1}, "1 to 1000 plant steps"),
        ({"ready_noise": 1e300}, r"ready noise \[rad\] must be a number in \[0, 3.14159\]"),
        ({"n": 10**12}, "at most 1000000"),
        ({"workers": 10**12}, "at most 1024"),
        ({"steps": 10**12}, "at most 100000"),
        ({"seed": 2**64}, "at most"),
        ({"n": 2.5}, "positive integer"),
    ],
)
def test_an_unbounded_or_mistyped_request_is_refused_before_any_walkout(kwargs, message):
    with pytest.raises(CcbError, match=message):
        estimate(None, "insert", progress=False, **kwargs)


def test_numpy_numbers_are_numbers_and_the_table_is_the_same():
    kw = {"fidelity": "kinematic", "workers": 1, "progress": False}
    plain = estimate(None, "insert", n=2, steps=20, seed=3, ready_noise=0.01, **kw)
    numpy = estimate(
        None, "insert", n=np.int64(2), steps=np.int32(20), seed=np.uint64(3),
        ready_noise=np.float32(0.01), **{**kw, "workers": np.int64(1)},
    )  # fmt: skip
    strip = [{**e.to_dict(), "seconds": 0} for e in plain.estimates]
    assert [{**e.to_dict(), "seconds": 0} for e in numpy.estimates] == strip
    assert type(numpy.seed) is int and numpy.seed == 3


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [({"resume": "yes"}, "resume must be True or False"), ({"checkpoint": 5}, "must be a path")],
)
def test_a_mistyped_resume_or_checkpoint_is_refused(kwargs, message):
    with pytest.raises(EstimatesError, match=message):
        estimate(None, "insert", fidelity="kinematic", n=1, steps=5, workers=1, progress=False,
                 **kwargs)  # fmt: skip
