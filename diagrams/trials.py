"""Repeated assembly trials (the paper's Tables III and IV), resumable from a JSONL file.

Trial k of a run with seed S uses the scenario seed S + k: the parts' placement on the work
table is drawn from it (`ccb.diagrams.scenario.Scenario.seed`), so a trial is reproduced by
its seed alone and a resumed run draws the same scenes as an uninterrupted one.

The results file is a `ccb.io.RunLog`: a header naming the run (furniture and its
fingerprint, seed, trials, method, retry, bump, the basis, the robot's arm and fingerprint,
the scenario's fingerprint and the estimates used), then one line per trial, written, flushed
and fsynced as soon as the trial ends, by the one process that holds it locked. `resume=True`
keeps the trials the file holds and runs only the missing seeds; a file of another run, or a
trial that is not one of this run's, is refused.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

from tqdm import tqdm

from ccb.basis import CausalControlBasis, default_basis
from ccb.errors import ExecutionError, ScenarioError
from ccb.io import RunLog, check_outputs
from ccb.pddl import plan as pddl_plan

METHODS = ("estimates", "online", "conditioned")
RETRIES = ("same", "next")
MAX_TRIALS = 100_000  # far above any real run (the paper ran 10 and 6)
RESULTS_FORMAT = "ccb-assembly-trials/6"  # 2: run ids; 3: the furniture; 4: the robot;
# 5: the training records (conditioned), each attempt's p̂ and escape; 6: a bumped attempt
# starts from the bumped arm (`_bumps`)


def run_trials(
    furniture: str,
    trials: int,
    seed: int,
    *,
    estimates_paths: Iterable[str | os.PathLike] = (),
    method: str = "estimates",
    train: Iterable[str | os.PathLike] = (),
    retry: str | None = None,
    record: str | os.PathLike | None = None,
    results: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    on_trial: Callable[[dict], None] | None = None,
    max_sim_s: float = 400.0,
    bump: float = 0.0,
    furniture_path: Iterable[str | os.PathLike] = (),
    basis: CausalControlBasis | None = None,
    scenario: str | os.PathLike | None = None,
    robot: str | None = None,
    arm: str | None = None,
    meshcat=None,
    realtime_rate: float | None = None,
) -> dict:
    """Run `trials` assemblies of `furniture`, trial k with scenario seed `seed + k`.

    Returns {"furniture", "trials": [run_trial rows, by seed], "summary": summarize(...)}.
    `furniture` names a piece on `furniture_path` (`ccb.models.furniture.furniture_dirs`);
    `basis` plans, selects and executes (None: the shipped one). `scenario`: a scenario
    YAML file every trial is built from (None: the defaults), its furniture and seed set
    per trial; `robot` and `arm` (None: the scenario's) override its robot and arm, and
    `retry` (None: the scenario's supervisor's) its supervisor's.
    `estimates_paths`: estimate tables (else the shipped ones), checked against the basis.
    `method`: "estimates" selects each connect action's composition by a lookup in them;
    "online" by walkouts of every composition from the current state, at each connect
    (`ccb.diagrams.assembly.OnlineSelector`); "conditioned" by the state-conditioned P̂ of
    the compositions and recovery chains at every connect attempt, less the entries that
    failed in the action (`ccb.diagrams.selection`), fitted once for the run on the training
    records `train` (`ccb estimate --records`, dynamic walkouts; default: the shipped ones
    from ready starts), whatever `retry`. `bump` [rad]: as each connect action's first
    composition starts, every arm joint is turned by U[-bump, bump] (seeded by the trial and
    the action): the walkouts' `ready` start distribution with that noise, to measure
    calibration against `ccb estimate --starts ready --ready-noise bump`. `retry`: after a
    failed connect, the "same" composition again or the "next" best. `record`: only the
    first trial (seed `seed`) records to Meshcat. `results`: the JSONL file (see the module
    docstring); `resume` needs it. `on_trial(row)` is called as each trial ends (also for
    the trials a resume finds), in seed order of completion. `meshcat` and `realtime_rate`:
    every trial is shown live in that Meshcat, paced so (see `run_trial`).
    """
    from ccb.diagrams.assembly import run_trial, summarize
    from ccb.diagrams.recording import check_live
    from ccb.models.furniture import furniture_dirs, load_furniture

    _check_int("trials", trials, 1)
    if trials > MAX_TRIALS:
        raise ScenarioError(f"trials must be at most {MAX_TRIALS}, not {trials}")
    _check_int("seed", seed, 0)
    check_live(meshcat, realtime_rate)
    if method not in METHODS:
        raise ExecutionError(f"unknown method {method!r}; choose one of: {', '.join(METHODS)}")
    if retry is not None and retry not in RETRIES:
        raise ExecutionError(f"unknown retry {retry!r}; choose one of: {', '.join(RETRIES)}")
    if resume and results is None:
        raise ExecutionError("resuming needs a results file to resume from")
    if not (isinstance(bump, int | float) and math.isfinite(bump) and bump >= 0):
        raise ExecutionError(f"the bump must be a non-negative angle in rad, not {bump!r}")
    furniture_path = [str(d) for d in furniture_dirs(furniture_path)[1:]]  # checked, typed
    base = _base_scenario(scenario, furniture, furniture_path, robot, arm)
    on = base.robot_description()
    on_arm = base.robot_arm()
    spec = load_furniture(base.furniture, base.furniture_path)
    retry = base.supervisor.retry if retry is None else retry
    if basis is not None and not isinstance(basis, CausalControlBasis):
        raise ExecutionError(f"the basis must be a CausalControlBasis or None, not {basis!r}")
    basis = basis or default_basis()
    plan = pddl_plan(spec, basis=basis)
    actions = sorted({c.action for c in spec.connections})
    estimates = _selection(method, basis, actions, estimates_paths, on_arm, train)
    base.supervisor = replace(base.supervisor, retry=retry)

    header = {
        "results": RESULTS_FORMAT,
        "furniture": spec.name,
        "furniture_sha256": spec.fingerprint,
        "seed": seed,
        "trials": trials,
        "method": method,
        "retry": retry,
        "bump": bump,
        "basis_hash": basis.hash,
        "robot": {"arm": on_arm, "sha256": on.fingerprint},
        "scenario": _scenario_record(base),
        "estimates": (
            {a: _fingerprint(estimates[a]) for a in actions}
            if estimates and method == "estimates"
            else None
        ),
        "train": {a: estimates[a].sha256 for a in actions} if method == "conditioned" else None,
    }
    seeds = [seed + k for k in range(trials)]
    done: dict[int, dict] = {}
    log = None
    if results is not None:
        check_outputs({"the trials file": results, "the recording": record}, ExecutionError)
        log = RunLog(results, header, kind="results", error=ExecutionError, what="trials file")
        done = {t["seed"]: t for t in log.open(resume, _trial_check(results, seeds))}
    if on_trial is not None:
        for s in seeds:
            if s in done:
                on_trial(done[s])

    steps = len(plan.actions)  # the bar counts the plan's actions (pick-up, insert, ...)
    bar = tqdm(
        total=trials * steps, initial=len(done) * steps, disable=not progress, unit="step",
        desc=f"assemble {spec.name}", dynamic_ncols=True,
    )  # fmt: skip
    try:
        for s in seeds:
            if s in done:
                continue
            started = time.perf_counter()
            steps_bar = _StepsBar(bar, s, steps)
            try:
                row = run_trial(
                    replace(base, seed=s).validate(), estimates, basis,
                    record=record if s == seed else None, max_sim_s=max_sim_s,
                    faults=_bumps(basis, plan, bump, s), method=method,
                    meshcat=meshcat, realtime_rate=realtime_rate, on_event=steps_bar.event,
                )  # fmt: skip
            except RuntimeError as e:  # Drake's (a solver failure); the trials so far are kept
                first = (str(e).strip().splitlines() or [type(e).__name__])[0].split(". ")[0]
                kept = f"; the trials before it are in {results}" if results else ""
                raise ExecutionError(
                    f"the simulation of trial seed {s} failed ({first}){kept}"
                ) from e
            row["wall_s"] = time.perf_counter() - started  # build + simulate + record
            row = json.loads(json.dumps(row, ensure_ascii=False))
            if log is not None:
                log.append(row)
            done[s] = row
            steps_bar.trial_done()
            if on_trial is not None:
                on_trial(row)
    finally:
        bar.close()
        if log is not None:
            log.close()
    rows = [done[s] for s in seeds]
    report = {"furniture": spec.name, "trials": rows, "summary": summarize(rows)}
    if method == "conditioned":  # what the selection learnt from
        report["train"] = {
            a: {"files": list(t.files), "sha256": t.sha256, "rows": t.rows,
                "estimator": t.estimator.summary()}
            for a, t in estimates.items()
        }  # fmt: skip
    return report


class _StepsBar:
    """Advances the trials' bar by one as each of a trial's `steps` plan actions ends (when
    the next starts), and shows the step under way; a trial that ends early (a failure)
    moves the bar past its remaining actions."""

    def __init__(self, bar, seed: int, steps: int) -> None:
        self.bar, self.seed, self.steps = bar, seed, steps
        self.started: set[str] = set()  # the plan's actions this trial has begun
        self.ended = 0  # of them, advanced on the bar
        bar.set_postfix_str(f"seed {seed}: building the station")

    def event(self, event) -> None:
        from ccb.systems.events import EventKind

        self.bar.set_postfix_str(f"seed {self.seed}: {event.text}", refresh=False)
        if event.kind is EventKind.STEP and event.action not in self.started:
            if self.started and self.ended < self.steps - 1:
                self.bar.update(1)
                self.ended += 1
            self.started.add(event.action)
        self.bar.refresh()

    def trial_done(self) -> None:
        self.bar.update(self.steps - self.ended)


def _check_int(name: str, value, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        kind = "positive" if low == 1 else "non-negative"
        raise ScenarioError(f"{name} must be a {kind} integer, not {value!r}")


def _bumps(basis, plan, bump: float, seed: int) -> list:
    """One seeded bump per connect action, as its first composition starts.

    The assembly loop sees the compose step's start only after the update that started it,
    so the bump lands after that update, and the attempt then starts from the bumped arm,
    as the walkouts of ``--starts ready --ready-noise bump`` do: a composition selected
    before (estimates, online) starts again from it (`Supervisor.restart_composition`),
    and conditioned selection selects from it (`Supervisor.select_pending`)."""
    from ccb.diagrams.assembly import Fault

    if bump == 0.0:
        return []
    connects = [a for a in plan.actions if a.name in basis.connect_actions]
    return [
        Fault(f"{a} compose", "bump", bump, seed=1000 * seed + k) for k, a in enumerate(connects)
    ]


def _selection(method: str, basis, actions: list[str], paths, robot: str, train=()) -> dict | None:
    """What run_trial selects compositions with, made on `robot` ("<robot>/<arm>"): the
    estimate tables by action; for conditioned selection the estimators fitted on the
    training records `train` (`fit_conditioned`); None for online selection."""
    if isinstance(train, str | os.PathLike):
        raise ExecutionError("train takes a list of training records files, not one path")
    train = list(train)
    if train and method != "conditioned":
        raise ExecutionError("training records (--train) are for --method conditioned only")
    if method == "online":
        if paths:
            raise ExecutionError("online selection runs walkouts; it takes no --estimates")
        return None
    if method == "conditioned":
        if paths:
            raise ExecutionError(
                "conditioned selection learns from --train records; it takes no --estimates"
            )
        from ccb.diagrams.selection import fit_conditioned

        return fit_conditioned(basis, actions, train, robot)
    from ccb.estimates import load_estimates

    return load_estimates(basis, actions, paths, robot=robot)


def _base_scenario(scenario, furniture: str, furniture_path: list[str], robot=None, arm=None):
    """The scenario every trial is built from: `scenario` (a Scenario, a YAML file or None)
    with `furniture`, and `furniture_path`, `robot` and `arm` in place of its own when
    given."""
    from ccb.diagrams.scenario import Scenario, load_scenario

    path = furniture_path or None
    if isinstance(scenario, Scenario):
        base = replace(scenario, furniture=furniture)
        base.furniture_path = path or base.furniture_path
        base.robot = base.robot if robot is None else robot
        base.arm = base.arm if arm is None else arm
        return base.validate()
    if scenario is not None and not isinstance(scenario, str | os.PathLike):
        raise ScenarioError(f"a scenario is a Scenario or a YAML file, not {scenario!r}")
    return load_scenario(scenario, furniture=furniture, furniture_path=path, robot=robot, arm=arm)


def _scenario_record(scenario) -> str:
    """A short hash of everything a trial's scenario holds but its seed, so that a resume
    runs the trials it adds from the same scenario."""
    from pydrake.common.yaml import yaml_dump_typed

    return hashlib.sha256(yaml_dump_typed(replace(scenario, seed=0)).encode()).hexdigest()[:16]


def _fingerprint(table) -> str:
    """A short hash of an estimate table's content, so a resume uses the same estimates."""
    return hashlib.sha256(table.to_json().encode()).hexdigest()[:16]


def _trial_check(path: Path, seeds: list[int]):
    """A resumed trials file's check of each trial: one of this run's seeds, once, with
    every field the summary reads of the right type (`_trial_problem`)."""
    wanted, seen = set(seeds), set()

    def check(trial: dict, line: int) -> None:
        s = trial.get("seed")
        if isinstance(s, bool) or not isinstance(s, int) or s not in wanted or s in seen:
            why = (
                "appears twice" if isinstance(s, int) and s in seen else "is not one of this run's"
            )
            raise ExecutionError(f"the trials file {path}: line {line}: trial seed {s!r} {why}")
        if (problem := _trial_problem(trial)) is not None:
            raise ExecutionError(f"the trials file {path}: line {line}: trial seed {s} {problem}")
        seen.add(s)

    return check


def _trial_problem(trial: dict) -> str | None:
    """What is wrong with a trial row read back, or None: its outcome, times [s] and connects
    (each attempt's success, the p̂ chosen) are what the summary and the CLI read."""

    def time_s(x) -> bool:
        return isinstance(x, int | float) and not isinstance(x, bool) and 0 <= x < math.inf

    if not isinstance(trial.get("success"), bool):
        return "has no boolean 'success'"
    if not isinstance(trial.get("failure"), str | None):
        return "has a 'failure' that is not text"
    for key in ("planning_s", "selection_s", "execution_s", "sim_s"):
        if not time_s(trial.get(key)):
            return f"has no time '{key}' >= 0 s"
    connects = trial.get("connects")
    if not isinstance(connects, list):
        return "has no list of 'connects'"
    for c in connects:
        if not (isinstance(c, dict) and isinstance(c.get("action"), str)):
            return "has a connect without its 'action'"
        p_hat = c.get("p_hat")
        if p_hat is not None and not (time_s(p_hat) and p_hat <= 1):
            return f"has a p̂ outside [0, 1] ({p_hat!r})"
        attempts = c.get("attempts")
        if not isinstance(attempts, list) or not all(
            isinstance(a, dict) and isinstance(a.get("success"), bool) for a in attempts
        ):
            return "has a connect whose attempts lack a boolean 'success'"
    return None
