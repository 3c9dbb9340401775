"""A newcomer's first run: a cold kernel cache says so, the bars move, the package is whole."""

from __future__ import annotations

import io
import os
import subprocess
import sys
import tomllib
from pathlib import Path

from tqdm import tqdm

from ccb.basis import Step
from ccb.pddl import plan
from ccb.systems.events import Event, EventKind
from ccb.warmup import NOTICE

ROOT = Path(__file__).resolve().parents[1]
COMPILE_TWO_KERNELS = (
    "import numpy as np; from ccb import task_kernel as k; "
    "k.rows(k.POSITION, np.zeros(13), 7); k.rotation_error(np.eye(3), np.eye(3), np.zeros(3))"
)


def _python(code: str, cache: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}  # a cache of this test's own
    return subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300
    )


def test_a_cold_kernel_cache_prints_one_notice_and_a_warm_one_none(tmp_path):
    cold = _python(COMPILE_TWO_KERNELS, tmp_path)
    assert cold.returncode == 0, cold.stderr
    assert cold.stderr.strip().splitlines() == [NOTICE]  # once, for two kernels compiled
    warm = _python(COMPILE_TWO_KERNELS, tmp_path)
    assert warm.returncode == 0 and warm.stderr == "", warm.stderr


def test_the_notice_is_for_ccb_kernels_only(tmp_path):
    other = "from numba import njit; import ccb.task_kernel; njit(lambda x: x + 1)(1)"
    out = _python(other, tmp_path)
    assert out.returncode == 0 and NOTICE not in out.stderr, out.stderr


def _bar() -> tqdm:
    return tqdm(total=8, file=io.StringIO(), mininterval=0)


def _step(action: str, target: str = "grasp") -> Event:
    return Event(0.0, EventKind.STEP, action, step=Step("move", target))


def test_the_assembly_bar_advances_per_plan_action():
    from ccb.diagrams.trials import _StepsBar
    from ccb.models.furniture import load_furniture

    actions = [str(a) for a in plan(load_furniture("swivel_chair")).actions]
    bar = _bar()
    steps = _StepsBar(bar, 0, len(actions))
    seen = []
    for action in actions:
        for target in ("pre_grasp", "grasp"):  # two steps of one action: one advance
            steps.event(_step(action, target))
        steps.event(Event(0.0, EventKind.RETREAT))
        seen.append(bar.n)
    steps.trial_done()
    assert seen == [0, 1, 2, 3] and bar.n == len(actions)
    assert "seed 0: retreat" in bar.fp.getvalue()


def test_a_trial_that_fails_early_moves_the_bar_past_its_remaining_actions():
    from ccb.diagrams.trials import _StepsBar

    bar = _bar()
    first, second = _StepsBar(bar, 3, 4), _StepsBar(bar, 4, 4)
    first.event(_step("(pick-up column)"))
    first.event(Event(1.0, EventKind.TRIAL_FAILED, reason="no grasp"))
    first.trial_done()
    assert bar.n == 4
    for action in ("(pick-up column)", "(insert column base)"):
        second.event(_step(action))
    assert bar.n == 5
    second.trial_done()
    assert bar.n == 8


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text("utf-8"))


def test_the_licence_is_an_spdx_string_and_its_file_matches():
    project = _pyproject()["project"]
    assert project["license"] == "BSD-3-Clause" and project["license-files"] == ["LICENSE"]
    text = (ROOT / "LICENSE").read_text("utf-8")
    assert text.startswith("BSD 3-Clause License")
    assert "Neither the name of the copyright holder" in text  # the third clause


def test_every_directory_with_shipped_files_is_a_declared_package():
    tool = _pyproject()["tool"]["setuptools"]
    roots = tool["package-dir"]
    found = set()
    for package, folder in roots.items():
        for d in [ROOT / folder, *(ROOT / folder).rglob("*")]:
            if d.is_dir() and d.name != "__pycache__" and any(f.is_file() for f in d.iterdir()):
                rel = d.relative_to(ROOT / folder).parts
                found.add(".".join((package, *rel)))
    assert found <= set(tool["packages"]), found - set(tool["packages"])
    for package, patterns in tool["package-data"].items():
        assert package in tool["packages"] and patterns


def _stub_figures(monkeypatch) -> None:
    """The bench's measurements as instant stand-ins: these tests are of its bar only."""
    from ccb.diagrams import bench

    one = bench.stats([1.0])
    for name, value in {
        "_startup_s": 1.0,
        "_walkout_rate": (1.0, []),
        "_montecarlo_rate": (1.0, []),
        "_agreement": 1.0,
        "_update_and_floor": ([1.0], [1.0], [1.0], [1.0]),
        "_plant_step_us": one,
        "_fidelity": {},
        "_planning": {},
        "_selection_us": one,
        "_assembly": ({}, {}),
    }.items():
        monkeypatch.setattr(bench, name, lambda *args, value=value: value)


def test_the_bench_bar_names_each_phase(monkeypatch, capsys):
    from ccb.diagrams.bench import PHASES, QUICK, run_bench

    _stub_figures(monkeypatch)
    run_bench(scale=QUICK)
    err = capsys.readouterr().err
    assert f"{PHASES}/{PHASES}" in err
    for phase in ("dynamic walkouts, 1 worker", "kinematic walkouts", "planning", "assembly"):
        assert phase in err


def test_the_bench_without_progress_is_silent(monkeypatch, capsys):
    from ccb.diagrams.bench import QUICK, run_bench

    _stub_figures(monkeypatch)
    run_bench(scale=QUICK, progress=False)
    assert capsys.readouterr().err == ""
