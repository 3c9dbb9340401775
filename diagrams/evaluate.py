"""``ccb evaluate``: selectors of compositions judged on paired walkouts.

The paper's P̂(s'|s, a) is averaged over states, so one composition serves every state.
This runs every entry of an action (its compositions and its recovery chains, `escape → c`)
from the same N test pairs (s, s') (`run_walkouts(paired=True)`), and scores the selectors
pair by pair:

- ``global``: the paper's averaged argmax, the composition of highest mean Eq. 1 score in
  the training records (the estimate table those walkouts make);
- ``conditioned``: the argmax of the conditioned P̂ at each pair's start
  (`ccb.conditioned.ConditionedEstimator`, fitted on the training records);
- ``oracle``: the best composition in hindsight for each pair (what online walkouts, which
  are deterministic from the current state, achieve), over the compositions only;
- ``recovery``: the conditioned choice, and on bad progress a re-selection at the state it
  stopped in, among the compositions and the recovery chains, excluding each one that
  failed, at most `switches` times, within the same T updates (`RecoveryPolicy`). It may
  beat the oracle: its chains move the arm, which no composition alone does.

Each gets ``met`` (the fraction of pairs met), ``met_ci95`` (Wilson), ``score`` (mean Eq. 1)
and ``selection_us`` (mean time [µs] of one selection in this process). ``calibration`` judges
the conditioned P̂ of every composition at every pair against whether it met: ``brier``,
``ece`` (10 bins) and the bins; ``calibration_global`` the same for the averaged P̂.

Test pairs draw from ``walkout_seed(seed, "paired", i)``, training walkouts from
``walkout_seed(seed', label, i)``: the keys differ, so test and training draws are disjoint
for any two seeds (records of a paired run with the same seed are refused). The report is
deterministic per seed and the same for any executor but for its timings; the checkpoint
(one JSON line a walkout) makes ``--resume`` safe, as for ``ccb estimate``.
"""

from __future__ import annotations

import hashlib
import math
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from importlib.resources import files
from pathlib import Path

import numpy as np

from ccb.basis import CausalControlBasis, default_basis
from ccb.conditioned import ConditionedEstimator, Records, calibration
from ccb.errors import EstimatesError
from ccb.estimates import FIDELITIES, RECOVERY, STARTS, WalkoutResult
from ccb.estimators import (
    DEFAULT_READY_NOISE,
    MAX_STEPS,
    MAX_WALKOUTS,
    default_furniture,
    non_negative_int,
    positive_int,
    real,
    recovery_space,
)
from ccb.models.furniture import load_furniture
from ccb.stats import Outcome, wilson_interval

from .runner import run_walkouts
from .scenario import Scenario
from .walkout import WalkoutConfig, connect_task

DEFAULT_PAIRS = 500
DEFAULT_SWITCHES = 2  # K: re-selections after a stall, at most
MAX_SWITCHES = 8
SELECTORS = ("global", "conditioned", "oracle", "recovery")
TIMING_REPEATS = 20  # selections timed per pair state, for selection_us


def default_records_path(action: str) -> Path:
    """The shipped training records of `action` (uniform starts; package data)."""
    return Path(str(files("ccb") / "data" / f"records_{action}.npz"))


def records_from_results(results: list[WalkoutResult], q_lo, q_hi, meta: dict) -> Records:
    """The training records of walkouts that recorded their state (q, q'), one row each:
    its Eq. 1 score and whether it met. `meta` names the run (action, seed, ...)."""
    rows = [
        (r.composition_label, r.q_start, r.q_goal, r.score, r.outcome is Outcome.MET)
        for r in results
        if r.q_start is not None
    ]
    labels = list(dict.fromkeys(r.composition_label for r in results))
    return Records.from_rows(rows, labels, q_lo, q_hi, meta)


def merge_records(parts: list[Records]) -> Records:
    """One Records of several of one action, robot and basis, whose labels do not repeat."""
    if len(parts) == 1:
        return parts[0]
    first = parts[0]
    for other in parts[1:]:
        for key in ("action", "robot", "basis_hash", "obstacles"):
            if other.meta.get(key) != first.meta.get(key):
                raise EstimatesError(f"training records of another {key} cannot be merged.")
        if not (np.array_equal(other.q_lo, first.q_lo) and np.array_equal(other.q_hi, first.q_hi)):
            raise EstimatesError("training records of other joint limits cannot be merged.")
    labels = [label for part in parts for label in part.labels]
    if len(set(labels)) != len(labels):
        raise EstimatesError("two training records files hold the same entry; give it once.")
    rows = [
        (part.labels[e], qs, qg, s, bool(m))
        for part in parts
        for e, qs, qg, s, m in zip(
            part.entry, part.q_start, part.q_goal, part.score, part.met, strict=True
        )
    ]
    meta = {**first.meta, "merged": [p.meta for p in parts]}
    return Records.from_rows(rows, labels, first.q_lo, first.q_hi, meta)


@dataclass(frozen=True)
class RecoveryPolicy:
    """The recovery selector a walkout worker runs (`WalkoutWorker.run_recovery`): the
    conditioned argmax among `compositions` first, then among `entries` (compositions and
    recovery chains) less what failed, after at most `switches` stalls. Picklable."""

    estimator: ConditionedEstimator
    compositions: tuple[str, ...]
    entries: tuple[str, ...]
    switches: int
    records_sha256: str

    def select(self, q, q_goal, labels, exclude) -> str | None:
        """The entry of highest conditioned P̂ at (q, q'), or None when none is left."""
        left = [label for label in labels if label not in exclude]
        if not left:
            return None
        return self.estimator.select(q, q_goal, left)[0]

    def fingerprint(self) -> dict:
        """What a checkpoint records of the policy: its training data and its K."""
        return {"records_sha256": self.records_sha256, "switches": self.switches}


@dataclass(frozen=True)
class EvaluateRequest:
    """What to evaluate: `n` test pairs of `action` from `seed`, at most `steps` updates
    each, from `starts` (``uniform`` or ``ready`` ±`ready_noise` [rad]), at `fidelity`;
    `train` the training records files (default: the shipped ones), made at that fidelity;
    `switches` the recovery's K; `time_step` [s] the walkout plant's step (None: the
    default)."""

    action: str
    n: int = DEFAULT_PAIRS
    fidelity: str = "dynamic"
    seed: int = 1
    steps: int = 300
    starts: str = "uniform"
    ready_noise: float = DEFAULT_READY_NOISE
    time_step: float | None = None
    furniture: str | None = None
    furniture_path: tuple[str, ...] = ()
    train: tuple[str, ...] = field(default_factory=tuple)
    switches: int = DEFAULT_SWITCHES

    def validate(self) -> EvaluateRequest:
        """The request with its numbers checked; EstimatesError naming the first bad one."""
        positive_int(self.n, "the number of pairs", MAX_WALKOUTS)
        non_negative_int(self.seed, "the seed")
        positive_int(self.steps, "steps", MAX_STEPS)
        non_negative_int(self.switches, "switches", MAX_SWITCHES)
        if self.fidelity not in FIDELITIES:
            raise EstimatesError(
                f"unknown fidelity {self.fidelity!r}; choose {', '.join(FIDELITIES)}."
            )
        if self.starts not in STARTS:
            raise EstimatesError(f"unknown starts {self.starts!r}; choose {', '.join(STARTS)}.")
        real(self.ready_noise, "the ready noise [rad]", 0.0, math.pi)
        if self.time_step is not None:
            real(self.time_step, "the time step [s]", 0.0, math.inf)
        if isinstance(self.train, str | os.PathLike) or not all(
            isinstance(p, str | os.PathLike) for p in self.train
        ):
            raise EstimatesError("train takes a list of records files.")
        return self


def run_evaluate(
    request: EvaluateRequest,
    basis: CausalControlBasis | None = None,
    *,
    workers: int | None = None,
    client=None,
    scheduler: str | None = None,
    checkpoint: Path | None = None,
    resume: bool = False,
    progress: bool = True,
    scenario: Scenario | None = None,
) -> dict:
    """The evaluation report of `request` (the module note), as JSON data."""
    if not isinstance(request, EvaluateRequest):
        raise EstimatesError(f"run_evaluate takes an EvaluateRequest, not {request!r}.")
    r = request.validate()
    basis = default_basis() if basis is None else basis
    if not isinstance(basis, CausalControlBasis):
        raise EstimatesError(f"the basis must be a CausalControlBasis, not {basis!r}.")
    scenario = (Scenario() if scenario is None else scenario).validate()
    if r.action not in basis.connect_actions:
        known = ", ".join(basis.connect_actions) or "none"
        raise EstimatesError(f"unknown connect action {r.action!r}; the basis has {known}.")
    compositions = tuple(c.label for c in basis.action_space(r.action))
    chains = tuple(c.label for c in recovery_space(basis, r.action))
    spec = load_furniture(
        default_furniture(r.action, r.furniture), r.furniture_path or scenario.furniture_path
    )
    step = {} if r.time_step is None else {"time_step": float(r.time_step)}
    config = WalkoutConfig.from_scenario(
        scenario, spec, r.action, fidelity=r.fidelity, steps=int(r.steps), starts=r.starts,
        ready_noise=float(r.ready_noise), **step,
    ).validate()  # fmt: skip
    connect_task(spec, r.action, config.part or None)  # fail early
    records, sha = _training(r, basis, config, compositions + chains)
    estimator = ConditionedEstimator().fit(records.subset(compositions + chains))
    policy = RecoveryPolicy(estimator, compositions, compositions + chains, r.switches, sha)
    results = run_walkouts(
        config, [*compositions, *chains, RECOVERY], int(r.n), int(r.seed), workers=workers,
        client=client, scheduler=scheduler, checkpoint=checkpoint, resume=resume,
        progress=progress, basis=basis, paired=True, policy=policy,
    )  # fmt: skip
    report = _report(results, int(r.n), policy, records)
    return {
        "action": r.action,
        "pairs": int(r.n),
        "seed": int(r.seed),
        "starts": r.starts if r.starts == "uniform" else f"{r.starts} ±{r.ready_noise:g} rad",
        "fidelity": config.fidelity,
        "steps": config.steps,
        "time_step": config.time_step if config.fidelity == "dynamic" else None,
        "robot": config.robot_arm,
        "switches": r.switches,
        "train": {
            "files": [str(p) for p in (r.train or (default_records_path(r.action),))],
            "sha256": sha,
            "rows": len(records),
            "estimator": estimator.summary(),
        },
        **report,
    }


def _training(r: EvaluateRequest, basis, config, labels) -> tuple[Records, str]:
    """The training records (merged) and their sha256, checked against the run: its action,
    robot, basis and fidelity."""
    paths = [Path(p) for p in r.train] or [default_records_path(r.action)]
    return load_training(paths, r.action, config.robot_arm, basis, config.fidelity, labels, r.seed)


def load_training(
    paths, action: str, robot: str, basis, fidelity: str, labels, own_seed: int | None = None
) -> tuple[Records, str]:
    """The training records files `paths` merged, and their sha256, checked against a run:
    its `action`, `robot` ("<robot>/<arm>"), basis and `fidelity`, with walkouts of every
    one of `labels`; records of a paired run of seed `own_seed` (an evaluation's own pairs)
    are refused. EstimatesError in one sentence otherwise."""
    paths = [Path(p) for p in paths]
    parts, digest = [], hashlib.sha256()
    for path in paths:
        if not path.is_file():
            raise EstimatesError(
                f"training records {path} do not exist (made by `ccb estimate --records`)."
            )
        part = Records.load(path)
        meta = part.meta
        if meta.get("action") != action:
            raise EstimatesError(
                f"training records {path} are of '{meta.get('action')}', not '{action}'."
            )
        if meta.get("robot") != robot:
            raise EstimatesError(
                f"training records {path} were made on {meta.get('robot')!r}, not {robot!r}."
            )
        if meta.get("basis_hash") != basis.hash:
            raise EstimatesError(
                f"training records {path} were made for another basis; re-run them."
            )
        if meta.get("fidelity") != fidelity:
            raise EstimatesError(
                f"training records {path} are of {meta.get('fidelity')} walkouts, not "
                f"{fidelity} ones."
            )
        if meta.get("obstacles"):  # evaluation and the assembly run without them
            raise EstimatesError(
                f"training records {path} were made among {meta['obstacles']} obstacles; "
                "these states have none."
            )
        if own_seed is not None and meta.get("paired") and meta.get("seed") == own_seed:
            raise EstimatesError(
                f"training records {path} are this evaluation's own pairs (seed {own_seed}); "
                "choose another seed."
            )
        parts.append(part)
        digest.update(path.read_bytes())
    records = merge_records(parts)
    if missing := [label for label in labels if label not in records.labels]:
        raise EstimatesError(f"the training records hold no walkouts of '{missing[0]}'.")
    return records, digest.hexdigest()


def _report(results: list[WalkoutResult], n: int, policy: RecoveryPolicy, records) -> dict:
    """Selectors, entries and calibration from the paired walkouts (the module note)."""
    by = {}
    for res in results:
        by.setdefault(res.composition_label, [None] * n)[res.index] = res
    comps, est = policy.compositions, policy.estimator
    met = {k: np.array([x.outcome is Outcome.MET for x in v]) for k, v in by.items()}
    score = {k: np.array([x.score for x in v]) for k, v in by.items()}
    # Every entry's walkout i starts from pair i: read the state off the first composition's.
    # A pair whose sampling failed has none; it met nowhere, so any state predicts it.
    zero = (0.0,) * len(records.q_lo)
    qs = np.array([by[comps[0]][i].q_start or zero for i in range(n)])
    qg = np.array([by[comps[0]][i].q_goal or zero for i in range(n)])
    p = {label: est.predict_batch(label, qs, qg) for label in comps}
    p_bar = {label: est.p_bar[label] for label in comps}  # the averaged P̂ of the records
    best = min(comps, key=lambda c: (-p_bar[c], c))
    picks = [min(comps, key=lambda c: (-p[c][i], -p_bar[c], c)) for i in range(n)]
    pairs = np.arange(n)

    def selector(m, s, us):
        k = int(np.sum(m))
        return {
            "met": k / n,
            "met_ci95": list(wilson_interval(k, n)),
            "score": float(np.mean(s)),
            "selection_us": us,
        }

    columns = np.array([met[c] for c in comps])
    scores = np.array([score[c] for c in comps])
    pick_index = np.array([comps.index(c) for c in picks])
    selectors = {
        "global": selector(
            met[best], score[best], _time(lambda: min(p_bar, key=lambda c: (-p_bar[c], c)))
        ),
        "conditioned": selector(
            columns[pick_index, pairs], scores[pick_index, pairs], _time_select(est, comps, qs, qg)
        ),
        "oracle": selector(columns.any(axis=0), scores.max(axis=0), None),
        "recovery": selector(
            met[RECOVERY], score[RECOVERY], _time_select(est, policy.entries, qs, qg)
        ),
    }
    selectors["global"]["composition"] = best
    selectors["conditioned"]["chosen"] = dict(Counter(picks))
    runs = Counter(" → ".join(res.stages or ()) for res in by[RECOVERY])
    selectors["recovery"]["runs"] = dict(sorted(runs.items(), key=lambda kv: (-kv[1], kv[0])))
    entries = {
        label: {"met": float(np.mean(met[label])), "score": float(np.mean(score[label])),
                "mean_updates": float(np.mean([x.updates for x in by[label]]))}
        for label in by
    }  # fmt: skip
    y = columns.ravel().astype(float)
    return {
        "selectors": selectors,
        "calibration": calibration(np.concatenate([p[c] for c in comps]), y),
        "calibration_global": calibration(np.repeat([p_bar[c] for c in comps], n), y),
        "entries": entries,
        "failed": {
            label: int(sum(x.outcome is Outcome.FAILED for x in v)) for label, v in by.items()
        },
    }


def _time(select) -> float:
    """Mean time [µs] of one call of `select`."""
    started = time.perf_counter()
    for _ in range(TIMING_REPEATS):
        select()
    return (time.perf_counter() - started) / TIMING_REPEATS * 1e6


def _time_select(est: ConditionedEstimator, labels, qs, qg) -> float:
    """Mean time [µs] of one conditioned selection among `labels`, over the pairs' starts."""
    m = min(len(qs), TIMING_REPEATS)
    est.select(qs[0], qg[0], labels)  # its kd-trees are built on first use
    started = time.perf_counter()
    for i in range(m):
        est.select(qs[i], qg[i], labels)
    return (time.perf_counter() - started) / m * 1e6


def format_report(report: dict) -> str:
    """The selectors as a text table (met, its interval, mean Eq. 1 score, selection time)."""
    head = ("selector", "met", "95% interval", "score", "selection [µs]")
    rows = []
    for name in SELECTORS:
        sel = report["selectors"][name]
        us = "—" if sel["selection_us"] is None else f"{sel['selection_us']:.1f}"
        lo, hi = sel["met_ci95"]
        rows.append((name, f"{sel['met']:.3f}", f"[{lo:.3f}, {hi:.3f}]", f"{sel['score']:.3f}", us))
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(5)]
    lines = [
        f"{report['action']}: {report['pairs']} paired starts ({report['starts']}, seed "
        f"{report['seed']}, T = {report['steps']}), every entry from each",
        *("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in
                    enumerate(zip(r, widths, strict=True))) for r in [head, *rows]),
    ]  # fmt: skip
    cal = report["calibration"]
    lines.append(
        f"conditioned P̂: Brier {cal['brier']:.4f}, ECE {cal['ece']:.4f} (averaged P̂: ECE "
        f"{report['calibration_global']['ece']:.4f})"
    )
    return "\n".join(lines) + "\n"
