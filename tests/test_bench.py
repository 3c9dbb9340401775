"""`ccb bench` at a tiny scale: the report's schema only, never its speed."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from ccb.diagrams.bench import Scale, run_bench, summary
from ccb.models.robot import load_robot

TINY = Scale(
    n=1, repeats=1, configurations=5, plant_steps=5, assemblies=(), compositions=1,
    adaptive_seeds=1, adaptive_walkouts=4,
)  # fmt: skip
STATS = {"median", "min", "max", "repeats"}


def _check(figure) -> None:
    assert set(figure) == STATS
    assert figure["repeats"] == 1
    assert all(figure[k] >= 0 for k in ("median", "min", "max"))


@pytest.mark.parametrize(("robot", "arm"), [(None, None), ("panda", None)])
def test_bench_schema(robot, arm):
    report = run_bench(quick=True, scale=TINY, robot=robot, arm=arm)
    _check_schema(report)
    described = load_robot(robot or "baxter")
    assert report["robot"] == {
        "arm": f"{described.name}/{described.arm_names[0]}",
        "sha256": described.fingerprint,
    }
    for key in ("assembly_wall_s", "real_time_factor"):
        assert report[key] == {"swivel_chair": None, "table": None}  # not run at this scale


def test_the_bench_assembles_on_the_robot_it_names():
    report = run_bench(quick=True, scale=replace(TINY, assemblies=("swivel_chair",)), robot="panda")
    assert report["robot"]["arm"] == "panda/panda"
    _check(report["assembly_wall_s"]["swivel_chair"])
    assert report["real_time_factor"]["swivel_chair"]["median"] > 0
    assert report["assembly_wall_s"]["table"] is None


def _check_schema(report) -> None:
    json.dumps(report)  # JSON-ready
    assert report["quick"] is True
    assert report["machine"]["cpu_count"] >= 1
    assert report["machine"]["python"] and report["machine"]["drake"]
    for fidelity in ("dynamic", "kinematic"):
        for workers in ("workers_1", "workers_all"):
            _check(report["walkouts_per_s"][fidelity][workers])
    for fidelity in ("dynamic", "kinematic"):
        assert set(report["startup_s"][fidelity]) == {"workers_1", "workers_all"}
        assert all(v > 0 for v in report["startup_s"][fidelity].values())
    for key in ("montecarlo_per_s", "ratio_vs_montecarlo"):
        assert set(report[key]) == {"workers_1", "workers_all"}
        for figure in report[key].values():
            _check(figure)
    assert 0 <= report["montecarlo_agreement"] <= 1
    figures = (
        "update_us", "update_bare_us", "floor_us", "update_over_floor", "plant_step_us",
        "update_clearance_us", "clearance_over_update",
    )  # fmt: skip
    for key in (*figures, "selection_us"):
        _check(report[key])
    assert set(report["planning_s"]) == {"swivel_chair", "table", "table_8", "table_16", "table_32"}
    for figure in report["planning_s"].values():
        _check(figure)
    fidelity = report["fidelity"]
    assert fidelity["reference_time_step"] < fidelity["time_step"]
    adaptive = report["adaptive"]
    assert adaptive["seeds"] == 1 and adaptive["fidelity"] == "kinematic"
    for action in ("insert", "screw"):
        for starts in ("uniform", "ready"):
            figure = fidelity[action][starts]
            assert set(figure["path_error_rad"]) == {"median", "p90", "max"}
            assert all(0 <= figure[k] <= 1 for k in ("same_outcome", "met", "met_reference"))
        figure = adaptive[action]
        assert 0 < figure["walkouts_used"]["median"] <= 1
        assert 0 <= figure["same_decision"] <= 1 and sum(figure["stopped"].values()) == 1
    assert len(summary(report)) >= 14
