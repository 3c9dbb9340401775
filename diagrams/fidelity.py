"""``ccb fidelity``: which walkout plant reaches the station's outcomes, and at what cost.

Execution runs the station at a plant step of 0.002 s, and an estimate must predict it, yet
a dynamic walkout steps its plant once per 50 ms update, 25 times fewer steps. This study
runs walkouts of each plant variant (a plant step and Drake's contact options, `Variant`)
and of the reference (the default plant at the station's step) from the same paired starts:
pair i walks out composition i mod K of the action's K, from the start and goal sampled
from ``walkout_seed(seed, label, i)``. Per action, start distribution and variant it reports

- ``same_outcome``: the fraction of pairs whose outcome (met, partial, bad progress) is
  the reference's, and ``differ``: the pairs that differ, counted by (reference → variant);
- ``path_error_rad``: per pair the largest joint difference [rad] over the update instants
  both walkouts reach; its median, 90th percentile and maximum;
- ``met`` and ``met_reference``: the met fractions;
- ``walkouts_per_s`` in this process, one walkout after another, and ``rate_vs_default``:
  that over the default plant's rate in the same run (the same pairs, side by side).

A variant ``meets`` the target when ``same_outcome`` is at least `TARGETS` for every action
and start distribution at a rate at least `MIN_RATE` of the default's; the ``winner`` is the
fastest that does, or null. Each finished cell is a record of the run log beside the report
(``--resume`` goes on from it; the reference's paths are kept there, so it never runs
twice), and the report is the same whether or not the run was resumed, but for timings.
"""

from __future__ import annotations

import statistics
import time
from collections import Counter
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ccb.errors import EstimatesError
from ccb.estimates import STARTS, walkout_seed
from ccb.estimators import non_negative_int, positive_int
from ccb.io import RunLog
from ccb.settings import WalkoutPlant
from ccb.stats import Outcome

from .walkout import WalkoutConfig, WalkoutWorker

ACTIONS = {"insert": "swivel_chair", "screw": "table"}  # action -> furniture
REFERENCE_TIME_STEP = 0.002  # [s] the station's plant step
DEFAULT_PAIRS = 200
TARGETS = {"uniform": 0.97, "ready": 0.99}  # same outcome as the reference, at least
MIN_RATE = 0.8  # of the default plant's walkouts/s, at least
FORMAT = 1  # of the run log
_NOT_SUMMARY = ("variant", "action", "starts", "outcomes", "run")


@dataclass(frozen=True)
class Variant:
    """One walkout plant of the study: its step [s] and its contact options."""

    name: str
    time_step: float = 0.05
    plant: WalkoutPlant = field(default_factory=WalkoutPlant)

    def record(self) -> dict:
        """The variant as a report and its run log record it: name, step [s], plant."""
        return {"name": self.name, "time_step": self.time_step, "plant": asdict(self.plant)}


_HYDRO = "hydroelastic_with_fallback"
VARIANTS = (
    Variant("default"),
    Variant("similar", plant=WalkoutPlant(approximation="similar")),
    Variant("lagged", plant=WalkoutPlant(approximation="lagged")),
    Variant("near-rigid 0.1", plant=WalkoutPlant(near_rigid_threshold=0.1)),
    Variant("near-rigid 0.01", plant=WalkoutPlant(near_rigid_threshold=0.01)),
    Variant("stiffness 1e5 N/m", plant=WalkoutPlant(stiffness=1e5)),
    Variant("stiffness 1e7 N/m", plant=WalkoutPlant(stiffness=1e7)),
    Variant("relaxation 0.01 s", plant=WalkoutPlant(relaxation_time=0.01)),
    Variant("friction 0.4", plant=WalkoutPlant(friction=0.4)),
    Variant("friction 1.2", plant=WalkoutPlant(friction=1.2)),
    Variant("hydroelastic", plant=WalkoutPlant(contact_model=_HYDRO)),
    Variant("hydroelastic, margin 1 mm", plant=WalkoutPlant(contact_model=_HYDRO, margin=1e-3)),
    Variant("dt 0.025 s", time_step=0.025),
    Variant("dt 0.0125 s", time_step=0.0125),
    Variant("dt 0.005 s", time_step=0.005),
    Variant("dt 0.001 s", time_step=0.001),  # finer than the reference: is it converged?
)
REFERENCE = Variant("reference", time_step=REFERENCE_TIME_STEP)


def variants_named(names) -> tuple[Variant, ...]:
    """The study's variants of these names, in the study's order, or an EstimatesError."""
    known = {v.name: v for v in VARIANTS}
    if unknown := [n for n in names if n not in known]:
        raise EstimatesError(
            f"unknown plant variant {unknown[0]!r}; choose from: {', '.join(known)}."
        )
    return tuple(v for v in VARIANTS if v.name in names)


def paired_starts(worker: WalkoutWorker, pairs: int, seed: int) -> list[tuple[str, tuple]]:
    """Pair i: (the label of composition i mod K, its (q_start, q_goal, X_WT) drawn from
    ``walkout_seed(seed, label, i)``)."""
    labels = [c.label for c in worker.basis.action_space(worker.config.action)]
    out = []
    for i in range(pairs):
        label = labels[i % len(labels)]
        out.append((label, worker.sample(np.random.default_rng(walkout_seed(seed, label, i)))))
    return out


def walk(worker: WalkoutWorker, starts) -> tuple[list[str], list[np.ndarray], float]:
    """The outcome and path (the arm's angles [rad] at each update instant) of a walkout
    from each of `starts`, and the walkouts' rate [1/s] in this process. Each composition's
    first start is walked once before the clock starts: that builds its simulator, which
    would otherwise be timed."""
    for label, start in dict(reversed(starts)).items():  # each label's first start
        worker.run(label, start=start)
    outcomes, paths = [], []
    started = time.perf_counter()
    for label, start in starts:
        path: list = []
        outcomes.append(worker.run(label, start=start, path=path).outcome.value)
        paths.append(np.array(path).reshape(len(path), -1))
    return outcomes, paths, len(starts) / (time.perf_counter() - started)


def compare(reference: tuple, variant: tuple) -> dict:
    """The variant's walkouts against the reference's, from the same starts (module note)."""
    (ref_out, ref_paths), (out, paths) = reference, variant
    errors = []
    for a, b in zip(ref_paths, paths, strict=True):
        m = min(len(a), len(b))
        errors.append(float(np.abs(a[:m] - b[:m]).max()) if m else 0.0)
    differ = Counter(f"{a} → {b}" for a, b in zip(ref_out, out, strict=True) if a != b)
    met = Outcome.MET.value
    return {
        "same_outcome": sum(a == b for a, b in zip(ref_out, out, strict=True)) / len(out),
        "differ": dict(sorted(differ.items())),
        "path_error_rad": {
            "median": statistics.median(errors),
            "p90": float(np.percentile(errors, 90)),
            "max": max(errors),
        },
        "met": out.count(met) / len(out),
        "met_reference": ref_out.count(met) / len(ref_out),
    }


@dataclass(frozen=True)
class FidelityRequest:
    """What a study runs: `pairs` paired starts from `seed` per action and start
    distribution, for each of `variants`, against the default plant at the station's step."""

    variants: tuple[Variant, ...] = VARIANTS
    pairs: int = DEFAULT_PAIRS
    seed: int = 0
    actions: tuple[str, ...] = tuple(ACTIONS)
    starts: tuple[str, ...] = STARTS
    robot: str = "baxter"
    arm: str = ""

    def validate(self) -> FidelityRequest:
        """This request, or an EstimatesError naming its first bad field."""
        positive_int(self.pairs, "the number of pairs", 100_000)
        non_negative_int(self.seed, "the seed")
        if unknown := [a for a in self.actions if a not in ACTIONS]:
            raise EstimatesError(f"unknown action {unknown[0]!r}; choose insert or screw.")
        if unknown := [s for s in self.starts if s not in STARTS]:
            raise EstimatesError(f"unknown start distribution {unknown[0]!r}; choose {STARTS}.")
        if not self.variants or not all(isinstance(v, Variant) for v in self.variants):
            raise EstimatesError("a fidelity study needs one plant variant or more.")
        if "default" not in [v.name for v in self.variants]:
            raise EstimatesError("a fidelity study compares rates with the default variant.")
        return self

    def header(self) -> dict:
        """The run log's header: what a resumed run must match."""
        return {
            "fidelity": FORMAT, "pairs": self.pairs, "seed": self.seed,
            "robot": self.robot, "arm": self.arm, "reference": REFERENCE.record(),
            "variants": [v.record() for v in self.variants],
        }  # fmt: skip


def run_fidelity(
    request: FidelityRequest, log_path: Path | None = None, resume: bool = False, progress=None
) -> dict:
    """The study's report (module note). `log_path` keeps each finished cell for `resume`;
    `progress(text)` is told of each cell as it starts."""
    request = request.validate()
    log = None
    held: dict[tuple, dict] = {}
    if log_path is not None:
        log = RunLog(
            log_path, request.header(), kind="fidelity", error=EstimatesError,
            what="fidelity run log",
        )  # fmt: skip
        held = {(r["variant"], r["action"], r["starts"]): r for r in log.open(resume=resume)}
    try:
        cells = {}
        for action in request.actions:
            for starts in request.starts:
                cells[action, starts] = _cells(request, action, starts, held, log, progress)
    finally:
        if log is not None:
            log.close()
    return _report(request, cells)


def _cells(request, action, starts, held, log, progress) -> dict:
    """{variant name: its record} of one action and start distribution, the reference's
    ("reference") with its outcomes and paths; what `held` has is not run again."""
    config = WalkoutConfig(
        furniture=ACTIONS[action], action=action, starts=starts, robot=request.robot,
        arm=request.arm,
    )  # fmt: skip
    workers: dict[Variant, WalkoutWorker] = {}
    pair_starts = None
    out = {}
    for variant in (REFERENCE, *request.variants):
        key = (variant.name, action, starts)
        if key not in held:
            if progress:
                progress(f"{action}, {starts} starts: {variant.name}")
            if pair_starts is None:  # sampled on the default plant: a geometric draw
                sampler = _worker(workers, config, REFERENCE)
                pair_starts = paired_starts(sampler, request.pairs, request.seed)
            worker = _worker(workers, config, variant)
            outcomes, paths, rate = walk(worker, pair_starts)
            record = {"variant": variant.name, "action": action, "starts": starts}
            record |= {"outcomes": outcomes, "walkouts_per_s": rate}
            if variant is REFERENCE:
                record["paths"] = [np.round(p, 9).tolist() for p in paths]
            else:
                ref = out["reference"]
                ref_paths = [np.array(p).reshape(len(p), -1) for p in ref["paths"]]
                record |= compare((ref["outcomes"], ref_paths), (outcomes, paths))
            held[key] = record
            if log is not None:
                log.append(record)
        out[variant.name] = held[key]
    return out


def _worker(workers: dict, config: WalkoutConfig, variant: Variant) -> WalkoutWorker:
    if variant not in workers:
        v_config = replace(config, time_step=variant.time_step, plant=variant.plant)
        workers[variant] = WalkoutWorker(v_config)
    return workers[variant]


def _report(request: FidelityRequest, cells: dict) -> dict:
    report = {**request.header(), "reference_time_step": REFERENCE_TIME_STEP}
    report["targets"] = {"same_outcome": TARGETS, "min_rate_vs_default": MIN_RATE}
    report["reference_walkouts_per_s"] = {
        a: {s: cells[a, s]["reference"]["walkouts_per_s"] for s in request.starts}
        for a in request.actions
    }
    rows = []
    for variant in request.variants:
        row = {**variant.record()}
        meets = True
        for (action, starts), cell in cells.items():
            record = cell[variant.name]
            summary = {k: v for k, v in record.items() if k not in _NOT_SUMMARY}
            default_rate = cell["default"]["walkouts_per_s"]
            summary["rate_vs_default"] = record["walkouts_per_s"] / default_rate
            row.setdefault(action, {})[starts] = summary
            meets &= summary["same_outcome"] >= TARGETS[starts]
            meets &= summary["rate_vs_default"] >= MIN_RATE
        row["meets"] = bool(meets)
        rows.append(row)
    report["variants"] = rows
    winners = [r for r in rows if r["meets"]]
    report["winner"] = max(winners, key=_rate)["name"] if winners else None
    return report


def _rate(row: dict) -> float:
    """A variant's slowest rate relative to the default, over its cells."""
    return min(s["rate_vs_default"] for a in ACTIONS if a in row for s in row[a].values())


def format_report(report: dict) -> str:
    """The study as a table: one line per variant, its same-outcome rates and speed."""
    cells = [(a, s) for a in ACTIONS for s in STARTS if a in report["variants"][0]
             and s in report["variants"][0][a]]  # fmt: skip
    head = " | ".join(f"{a} {s}" for a, s in cells)
    lines = [f"variant | same outcome: {head} | walkouts/s vs default (slowest)"]
    for row in report["variants"]:
        same = " | ".join(f"{row[a][s]['same_outcome']:.3f}" for a, s in cells)
        lines.append(f"{row['name']} | {same} | {_rate(row):.2f}{'  meets' * row['meets']}")
    lines.append(f"winner: {report['winner'] or 'none meets the targets'}")
    return "\n".join(lines) + "\n"
