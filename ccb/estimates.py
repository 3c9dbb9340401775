"""Transition-probability estimates P̂(s'|s, a) from walkouts, and their files.

A :class:`WalkoutResult` is one simulated run of one composition, scored by Eq. 1. An
:class:`Estimate` aggregates the walkouts of one composition; an :class:`EstimateTable` holds
the estimates of every composition of one action, precomputes the ranking (so selection at
run time is a constant-time lookup) and is saved atomically as JSON. It is tied to the basis
it was made for by the basis hash and refused for another basis, action or version.

Version rule: a file is read only by a ccb of the same major.minor version as the one that
wrote it. While ccb is 0.x a minor release may change the file format, so a 0.1 file is not
read by 0.2; patch releases never change it.

Walkouts are checkpointed one JSON line each (``ccb.estimators.open_checkpoint``), so a
killed run resumes from the walkouts it finished.

An adaptive table (``ccb.adaptive``) holds as many walkouts of each composition as its rule
gave it (each estimate's n) and an :class:`AdaptiveRecord` of how it stopped, under the
optional key ``adaptive``; a fixed-n table, and every older file, has none.
"""

from __future__ import annotations

import hashlib
import json
import math
import numbers
import operator
import os
import re
from collections import Counter
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ccb import __version__
from ccb.adaptive import RULE, STOPS, Adaptive
from ccb.composition import Chain, Composition, entry_of, parse_entry
from ccb.errors import CcbError, EstimatesError
from ccb.io import atomic_write_text, read_bounded
from ccb.stats import Outcome, eq1_score, mean_interval, wilson_interval

if TYPE_CHECKING:
    from ccb.basis import CausalControlBasis

_EPS = 1e-9  # slack for float round-off in consistency checks
METHODS = ("walkout", "pointwise", "online")  # how a table's walkouts were made
FIDELITIES = ("dynamic", "kinematic")
STARTS = ("uniform", "ready")  # walkouts' start distributions: the paper's, execution's
MAX_TABLE_BYTES = 16 << 20  # [bytes] a table is a few KB
ROBOT = "baxter/right"  # the robot and arm the walkouts ran on; tables before it were all this
_PHI = ("phi_start", "phi_end")
_STATE = ("q_start", "q_goal")
PAIRED = "paired"  # the seed label of paired walkouts: every entry's walkout i from one state
RECOVERY = "recovery"  # the label of the recovery selector's walkouts (`ccb evaluate`)


def walkout_seed(seed: int, composition_label: str, index: int) -> int:
    """A stable seed in [0, 2⁶³) for walkout ``index`` of a composition, from sha256 (never
    Python's salted ``hash``), so every walkout draws the same stream on any worker count."""
    if any(isinstance(x, bool) or not isinstance(x, numbers.Integral) for x in (seed, index)):
        raise EstimatesError(f"walkout_seed needs integer seed and index, got {seed!r}, {index!r}.")
    key = json.dumps([int(seed), composition_label, int(index)], ensure_ascii=False).encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:8], "big") >> 1


# ---- one walkout ------------------------------------------------------------------------


@dataclass(frozen=True)
class WalkoutResult:
    """One walkout: its composition (or chain), index and seed, how it ended, φ_a at start
    and at the end (dimensionless composed potential), controller updates used, wall time
    [s], the error text when it ``failed``, the arm's angles at the start and at the goal,
    q and q' [rad] (the state it ran from: what a conditioned estimate learns from; None
    when not recorded, as in files written before them), for a chain the labels of the
    stages that ran, and with obstacles (``WalkoutConfig.obstacles``) the controller updates
    at which the arm or the held part touched one (`collisions`)."""

    composition_label: str
    index: int
    seed: int
    outcome: Outcome
    phi_start: float
    phi_end: float
    updates: int
    seconds: float
    error: str | None = None
    q_start: tuple[float, ...] | None = None
    q_goal: tuple[float, ...] | None = None
    stages: tuple[str, ...] | None = None  # a chain's stages that ran, in order
    collisions: int | None = None  # updates in contact with an obstacle (None: no obstacles)

    def __post_init__(self) -> None:
        if self.stages is not None:
            if not all(isinstance(x, str) for x in self.stages) or isinstance(self.stages, str):
                raise EstimatesError("walkout 'stages' must be a list of stage labels.")
            object.__setattr__(self, "stages", tuple(self.stages))
        for key in _STATE:
            if (q := getattr(self, key)) is not None:
                try:
                    q = tuple(float(x) for x in q)
                except (TypeError, ValueError):
                    raise EstimatesError(f"walkout '{key}' must be joint angles [rad].") from None
                if not q or not all(map(math.isfinite, q)):
                    raise EstimatesError(f"walkout '{key}' must be finite joint angles [rad].")
                object.__setattr__(self, key, q)
        try:
            object.__setattr__(self, "outcome", Outcome(self.outcome))
        except ValueError:
            raise EstimatesError(f"walkout outcome {self.outcome!r} is unknown.") from None
        try:  # numpy scalars become plain numbers, so results always serialise
            for key in ("index", "seed", "updates"):
                object.__setattr__(self, key, operator.index(getattr(self, key)))
            if self.collisions is not None:
                key = "collisions"
                object.__setattr__(self, key, operator.index(self.collisions))
            for key in (*_PHI, "seconds"):
                object.__setattr__(self, key, float(getattr(self, key)))
        except (TypeError, ValueError):
            raise EstimatesError(
                f"walkout '{key}' has a bad value {getattr(self, key)!r}."
            ) from None

    @property
    def score(self) -> float:
        """This walkout's P̂ by Eq. 1."""
        return eq1_score(self.outcome, self.phi_start, self.phi_end)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data; non-finite φ values become null (read back as NaN)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["outcome"] = self.outcome.value
        for key in _PHI:
            d[key] = d[key] if d[key] is not None and math.isfinite(d[key]) else None
        for key in (*_STATE, "stages"):
            if d[key] is None:
                del d[key]
            else:
                d[key] = list(d[key])
        if d["collisions"] is None:
            del d["collisions"]
        return d

    @classmethod
    def from_dict(cls, data: Any) -> WalkoutResult:
        """Inverse of :meth:`to_dict`; EstimatesError on missing, unknown or mistyped keys, and
        on values no walkout has: a negative φ, update count or time, or an error text on a
        walkout that did not fail."""
        _keys(
            data,
            "a walkout result",
            [f.name for f in fields(cls)],
            optional=("error", *_STATE, "stages", "collisions"),
        )
        if "collisions" in data:
            _int(data["collisions"], "walkout 'collisions'")
            if data["collisions"] < 0:
                raise EstimatesError("a walkout's collisions must be >= 0.")
        for key in (*_STATE, "stages"):
            if key in data and not isinstance(data[key], list):
                raise EstimatesError(f"walkout '{key}' must be a list.")
        for key in ("index", "seed", "updates"):
            _int(data[key], f"walkout '{key}'")
        for key in ("composition_label", "outcome"):
            _text(data[key], f"walkout '{key}'")
        if data.get("error") is not None:
            _text(data["error"], "walkout 'error'")
        phi = {k: math.nan if data[k] is None else _num(data[k], k) for k in _PHI}
        if any(v < 0 for v in phi.values()) or data["updates"] < 0 or data["seconds"] < 0:
            raise EstimatesError("a walkout's φ, updates and seconds must be >= 0.")
        if data.get("error") is not None and data["outcome"] != Outcome.FAILED.value:
            raise EstimatesError("only a failed walkout carries an error.")
        return cls(**{**data, **phi, "seconds": _num(data["seconds"], "seconds")})


# ---- one composition --------------------------------------------------------------------


@dataclass(frozen=True)
class Estimate:
    """P̂ of one composition over n walkouts: the mean Eq. 1 score ``p_hat`` and its interval,
    the count and Wilson interval of met walkouts, the other outcome counts (met +
    bad_progress + partial + failed = n), mean controller updates and total seconds, and with
    obstacles the mean `collisions` of the walkouts that ran (None: no obstacles)."""

    label: str
    priority: tuple[str, ...]
    n: int
    p_hat: float
    ci95: tuple[float, float]
    met: int
    met_ci95: tuple[float, float]
    bad_progress: int
    partial: int
    failed: int
    mean_updates: float
    seconds: float
    collisions: float | None = None  # updates touching an obstacle, per walkout

    def __post_init__(self) -> None:
        object.__setattr__(self, "priority", tuple(self.priority))
        object.__setattr__(self, "ci95", tuple(self.ci95))
        object.__setattr__(self, "met_ci95", tuple(self.met_ci95))
        _check_estimate(self)

    @property
    def composition(self) -> Composition | Chain:
        """The entry this estimate is of (a composition, or a chain), from ``priority``."""
        return entry_of(self.label, self.priority)

    @property
    def met_fraction(self) -> float:
        """The fraction of the n walkouts that met the objectives, met / n."""
        return self.met / self.n

    @classmethod
    def from_results(cls, composition: Composition | str, results: Iterable[WalkoutResult]):
        """Aggregate the walkouts of ``composition`` (or a chain; each index once)."""
        comp, results = parse_entry(composition), tuple(results)
        if not results:
            raise EstimatesError(f"no walkouts to estimate '{comp.label}' from.")
        for r in results:
            if r.composition_label != comp.label:
                raise EstimatesError(f"a walkout of '{r.composition_label}' is not '{comp.label}'.")
        repeated = [i for i, k in Counter(r.index for r in results).items() if k > 1]
        if repeated:
            raise EstimatesError(f"walkout index {repeated[0]} of '{comp.label}' appears twice.")
        n, counts = len(results), Counter(r.outcome for r in results)
        scores = [r.score for r in results]
        touched = [r.collisions for r in results if r.collisions is not None]
        return cls(
            label=comp.label,
            priority=comp.priority,
            n=n,
            p_hat=math.fsum(scores) / n,
            ci95=mean_interval(scores),
            met=counts[Outcome.MET],
            met_ci95=wilson_interval(counts[Outcome.MET], n),
            bad_progress=counts[Outcome.BAD_PROGRESS],
            partial=counts[Outcome.PARTIAL],
            failed=counts[Outcome.FAILED],
            mean_updates=math.fsum(r.updates for r in results) / n,
            seconds=math.fsum(r.seconds for r in results),
            collisions=math.fsum(touched) / len(touched) if touched else None,
        )

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data: every field, with its tuples as lists (no `collisions` without
        obstacles, as before them)."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        if d["collisions"] is None:
            del d["collisions"]
        return {
            **d,
            "priority": list(self.priority),
            "ci95": list(self.ci95),
            "met_ci95": list(self.met_ci95),
        }


def _check_estimate(e: Estimate) -> None:
    try:
        label = entry_of(e.label, e.priority).label
    except CcbError as err:
        raise EstimatesError(f"estimate '{e.label}' has a bad priority: {err}") from None
    if label != e.label:
        raise EstimatesError(f"estimate label '{e.label}' does not match its priority {label!r}.")
    for key in ("n", "met", "bad_progress", "partial", "failed"):
        if _int(getattr(e, key), f"'{key}' of '{e.label}'") < 0:
            raise EstimatesError(f"'{key}' of '{e.label}' is negative.")
    if e.n < 1 or e.met + e.bad_progress + e.partial + e.failed != e.n:
        raise EstimatesError(
            f"counts of '{e.label}' are inconsistent: met + bad_progress + partial + failed "
            f"= {e.met + e.bad_progress + e.partial + e.failed}, but n = {e.n}."
        )
    _unit(e.p_hat, f"p_hat of '{e.label}'")
    for key, centre in (("ci95", e.p_hat), ("met_ci95", e.met / e.n)):
        lo, hi = _pair(getattr(e, key), f"{key} of '{e.label}'")
        if not lo - _EPS <= centre <= hi + _EPS:
            raise EstimatesError(f"{key} of '{e.label}' = [{lo}, {hi}] does not contain {centre}.")
    if not e.met / e.n - _EPS <= e.p_hat <= (e.met + e.partial) / e.n + _EPS:
        raise EstimatesError(
            f"p_hat of '{e.label}' = {e.p_hat} is inconsistent with its counts: Eq. 1 puts it "
            f"between met/n and (met + partial)/n."
        )
    for key in ("mean_updates", "seconds"):
        if _num(getattr(e, key), f"{key} of '{e.label}'") < 0:
            raise EstimatesError(f"{key} of '{e.label}' is negative.")
    if e.collisions is not None and _num(e.collisions, f"collisions of '{e.label}'") < 0:
        raise EstimatesError(f"collisions of '{e.label}' is negative.")


# ---- an adaptive run --------------------------------------------------------------------


@dataclass(frozen=True)
class AdaptiveRecord:
    """How an adaptive estimate was made and stopped (``ccb.adaptive``): its `rule`, the
    settings (`epsilon` [P̂ units], `confidence`, `first` and `batch` walkouts, at most
    `max_walkouts` per composition), the `rounds` it ran, why it `stopped` (``confident``:
    the choice is ε-best at the confidence; ``max-walkouts``: every contender reached the
    cap) and its `walkouts` over all compositions."""

    rule: str
    epsilon: float
    confidence: float
    first: int
    batch: int
    max_walkouts: int
    rounds: int
    stopped: str
    walkouts: int

    def __post_init__(self) -> None:
        if self.rule != RULE:
            raise EstimatesError(f"the adaptive rule {self.rule!r} is unknown; ccb makes {RULE!r}.")
        if self.stopped not in STOPS:
            raise EstimatesError(
                f"the adaptive stop {self.stopped!r} is unknown; it is one of {', '.join(STOPS)}."
            )
        settings = self.settings.validate()  # as plain float and int
        for key in ("epsilon", "confidence", "first", "batch", "max_walkouts"):
            object.__setattr__(self, key, getattr(settings, key))
        for key in ("rounds", "walkouts"):
            if _int(getattr(self, key), f"the adaptive '{key}'") < 1:
                raise EstimatesError(f"the adaptive '{key}' must be >= 1.")

    @property
    def settings(self) -> Adaptive:
        """The settings the run was made with."""
        return Adaptive(self.epsilon, self.confidence, self.max_walkouts, self.first, self.batch)

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data: every field."""
        return {f.name: getattr(self, f.name) for f in fields(self)}

    @classmethod
    def from_dict(cls, data: Any) -> AdaptiveRecord:
        """Inverse of :meth:`to_dict`, strictly (no missing or unknown keys)."""
        _keys(data, "the adaptive record", [f.name for f in fields(cls)])
        for key in ("rule", "stopped"):
            _text(data[key], f"the adaptive '{key}'")
        for key in ("first", "batch", "max_walkouts", "rounds", "walkouts"):
            _int(data[key], f"the adaptive '{key}'")
        return cls(**data)


# ---- one action -------------------------------------------------------------------------

_TABLE_KEYS = (
    "action",
    "method",
    "fidelity",
    "steps",
    "seed",
    "walkouts_per_composition",
    "basis_hash",
    "version",
    "estimates",
    "starts",
    "time_step",
    "robot",
    "adaptive",
    "obstacles",
)


@dataclass(frozen=True)
class EstimateTable:
    """The estimates of every composition of ``action``, made by ``method`` (e.g. walkouts)
    at ``fidelity`` (e.g. kinematic, dynamic) with at most ``steps`` controller updates per
    walkout, from ``seed``; ``adaptive`` records an adaptive run's rule and stop (None: a
    fixed n). ``best()`` and ``ranked()`` are precomputed at construction."""

    action: str
    method: str
    fidelity: str
    steps: int
    seed: int
    estimates: tuple[Estimate, ...]
    basis_hash: str
    version: str = __version__
    walkouts_per_composition: int = 0
    starts: str = "uniform"  # the walkouts' start distribution: "uniform" or "ready"
    time_step: float | None = None  # [s] the dynamic walkout plant's step (None: not recorded)
    robot: str = ROBOT  # "<robot>/<arm>" the walkouts ran on
    adaptive: AdaptiveRecord | None = None
    obstacles: int = 0  # K: clutter boxes per walkout (`WalkoutConfig.obstacles`)
    _ranked: tuple[Estimate, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "estimates", tuple(self.estimates))
        for key in ("action", "method", "fidelity", "basis_hash", "version", "starts", "robot"):
            if not isinstance(getattr(self, key), str) or not getattr(self, key):
                raise EstimatesError(f"the table's '{key}' must be non-empty text.")
        for key, known in (("method", METHODS), ("fidelity", FIDELITIES)):
            if getattr(self, key) not in known:
                raise EstimatesError(
                    f"the table's {key} {getattr(self, key)!r} is unknown; ccb makes "
                    f"{', '.join(known)}."
                )
        for key in ("steps", "seed", "walkouts_per_composition", "obstacles"):
            _int(getattr(self, key), f"the table's '{key}'")
        if self.obstacles < 0:
            raise EstimatesError("the table's 'obstacles' must be >= 0.")
        if self.steps < 1 or self.seed < 0:
            raise EstimatesError("the table's 'steps' must be >= 1 and its 'seed' >= 0.")
        dt = self.time_step
        if dt is not None and not (
            isinstance(dt, int | float) and not isinstance(dt, bool) and 0 < dt < math.inf
        ):
            raise EstimatesError(f"the table's 'time_step' must be a positive number, not {dt!r}.")
        _major_minor(self.version)
        if not self.estimates or not all(isinstance(e, Estimate) for e in self.estimates):
            raise EstimatesError(f"the table for '{self.action}' needs at least one Estimate.")
        if self.walkouts_per_composition != max(e.n for e in self.estimates):
            raise EstimatesError(
                f"the table's walkouts_per_composition {self.walkouts_per_composition} is not "
                f"its largest n, {max(e.n for e in self.estimates)}."
            )
        labels = Counter(e.label for e in self.estimates)
        if max(labels.values()) > 1:
            raise EstimatesError(f"the table repeats composition '{labels.most_common(1)[0][0]}'.")
        self._check_adaptive()
        ranked = sorted(
            self.estimates, key=lambda e: (-e.p_hat, -e.met_fraction, e.mean_updates, e.label)
        )
        object.__setattr__(self, "_ranked", tuple(ranked))

    def _check_adaptive(self) -> None:
        """An adaptive record (a mapping is read as one) agrees with the estimates."""
        if isinstance(self.adaptive, Mapping):
            object.__setattr__(self, "adaptive", AdaptiveRecord.from_dict(self.adaptive))
        a = self.adaptive
        if a is None:
            return
        if not isinstance(a, AdaptiveRecord):
            raise EstimatesError(f"the table's 'adaptive' must be an AdaptiveRecord, not {a!r}.")
        if self.method != "walkout":
            raise EstimatesError(f"an adaptive table is made by walkouts, not {self.method!r}.")
        total = sum(e.n for e in self.estimates)
        if a.walkouts != total or self.walkouts_per_composition > a.max_walkouts:
            raise EstimatesError(
                f"the adaptive record ({a.walkouts} walkouts, at most {a.max_walkouts} each) "
                f"does not match the estimates' {total} (at most {self.walkouts_per_composition})."
            )

    def best(self, action: str | None = None) -> Estimate:
        """The estimate of highest p̂ (ties: higher met fraction, then fewer mean updates,
        then label): a lookup."""
        if action is not None and action != self.action:
            raise EstimatesError(f"these estimates are for '{self.action}', not '{action}'.")
        return self._ranked[0]

    def ranked(self) -> tuple[Estimate, ...]:
        """All estimates, best first: the order of the next-best retry policy."""
        return self._ranked

    @classmethod
    def from_results(
        cls,
        basis: CausalControlBasis,
        action: str,
        results: Iterable[WalkoutResult],
        *,
        method: str,
        fidelity: str,
        steps: int,
        seed: int,
        starts: str = "uniform",
        time_step: float | None = None,
        robot: str = ROBOT,
        adaptive: AdaptiveRecord | None = None,
        obstacles: int = 0,
    ) -> EstimateTable:
        """Group ``results`` by composition over ``basis.action_space(action)``; every
        composition needs walkouts, and a walkout of any other composition is refused.
        `robot` is ``"<robot>/<arm>"``, the arm the walkouts ran on; `adaptive` records an
        adaptive run."""
        results = tuple(results)
        space = {c.label: c for c in _space(basis, action, results)}
        groups: dict[str, list[WalkoutResult]] = {label: [] for label in space}
        for r in results:
            if r.composition_label not in groups:
                raise EstimatesError(f"'{r.composition_label}' is not a composition of '{action}'.")
            groups[r.composition_label].append(r)
        estimates = tuple(Estimate.from_results(space[k], v) for k, v in groups.items())
        n = max(e.n for e in estimates)
        return cls(
            action, method, fidelity, steps, seed, estimates, basis.hash,
            walkouts_per_composition=n, starts=starts, time_step=time_step, robot=robot,
            adaptive=adaptive, obstacles=obstacles,
        )  # fmt: skip

    # ---- files --------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON data, the estimates as their own dicts: the inverse of :meth:`from_dict`.
        A fixed-n table has no ``adaptive`` key, as before adaptive runs existed, and one
        without obstacles no ``obstacles``."""
        d = {key: getattr(self, key) for key in _TABLE_KEYS if key not in ("adaptive", "obstacles")}
        if self.adaptive is not None:
            d["adaptive"] = self.adaptive.to_dict()
        if self.obstacles:
            d["obstacles"] = self.obstacles
        return {**d, "estimates": [e.to_dict() for e in self.estimates]}

    def to_json(self) -> str:
        """The table as indented JSON text ending in a newline; NaN and infinities are refused."""
        return json.dumps(self.to_dict(), indent=2, ensure_ascii=False, allow_nan=False) + "\n"

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write atomically: a temporary file beside ``path``, fsynced, then renamed over it,
        so a crash never leaves a half-written table in place of a good one."""
        if not isinstance(path, str | os.PathLike):
            raise EstimatesError(f"estimates are saved to a path, not {path!r}.")
        text = self.to_json()
        try:
            return atomic_write_text(path, text)
        except OSError as e:
            raise EstimatesError(f"cannot write estimates to {path}: {e.strerror or e}.") from e

    @classmethod
    def from_dict(cls, data: Any) -> EstimateTable:
        """Parse the JSON data of :meth:`to_dict`, strictly (no missing or unknown keys)."""
        # Older tables lack 'starts', 'time_step' or 'robot'; fixed-n ones lack 'adaptive',
        # and those without obstacles 'obstacles' (and their estimates 'collisions').
        optional = ("starts", "time_step", "robot", "adaptive", "obstacles")
        _keys(data, "the estimates file", _TABLE_KEYS, optional=optional)
        if not isinstance(data["estimates"], list):
            raise EstimatesError("'estimates' must be a list.")
        names = [f.name for f in fields(Estimate)]
        estimates = []
        for i, e in enumerate(data["estimates"]):
            _keys(e, f"estimate {i}", names, optional=("collisions",))
            _text(e["label"], f"'label' of estimate {i}")
            if not isinstance(e["priority"], list):
                raise EstimatesError(f"'priority' of estimate {i} must be a list of names.")
            estimates.append(Estimate(**e))
        adaptive = data.get("adaptive")
        if adaptive is not None:
            adaptive = AdaptiveRecord.from_dict(adaptive)
        return cls(**{**data, "estimates": tuple(estimates), "adaptive": adaptive})

    @classmethod
    def load(
        cls,
        path: str | os.PathLike[str],
        basis: CausalControlBasis | None = None,
        action: str | None = None,
        robot: str | None = None,
    ) -> EstimateTable:
        """Read a table, refusing (EstimatesError) a missing, truncated, too deeply nested or
        malformed file, out-of-range or inconsistent values, an unknown method or fidelity,
        another ccb major.minor version, and, when given, another ``action`` or ``robot``
        (``"<robot>/<arm>"``), or another ``basis``: its hash, and compositions that are not
        exactly the action space the basis gives the table's action."""
        if not isinstance(path, str | os.PathLike):
            raise EstimatesError(f"an estimates file is a path, not {path!r}.")
        if basis is not None and not isinstance(getattr(basis, "hash", None), str):
            raise EstimatesError(f"the basis must be a CausalControlBasis, not {basis!r}.")
        path = Path(path)
        try:
            data = json.loads(read_bounded(path, MAX_TABLE_BYTES).decode("utf-8"))
        except FileNotFoundError:
            raise EstimatesError(f"estimates file {path} does not exist.") from None
        except json.JSONDecodeError as e:
            raise EstimatesError(
                f"estimates file {path} is not valid JSON at line {e.lineno}, column {e.colno} "
                f"(truncated or corrupt)."
            ) from None
        except RecursionError:
            raise EstimatesError(f"estimates file {path} is nested too deeply.") from None
        except ValueError as e:  # an integer of more than 4300 digits
            raise EstimatesError(f"estimates file {path} holds a bad number: {e}.") from None
        except (OSError, UnicodeDecodeError) as e:
            why = e.strerror if isinstance(e, OSError) and e.strerror else type(e).__name__
            raise EstimatesError(f"estimates file {path} cannot be read: {why}.") from None
        if isinstance(data, dict) and isinstance(data.get("version"), str):
            try:
                written = _major_minor(data["version"])
            except EstimatesError as e:
                raise EstimatesError(f"estimates file {path}: {e}") from None
            if written != _major_minor(__version__):
                raise EstimatesError(
                    f"estimates file {path} was written by ccb {data['version']}; this is ccb "
                    f"{__version__}, which reads only {'.'.join(__version__.split('.')[:2])}.x "
                    f"files. Re-run the estimation."
                )
        try:
            table = cls.from_dict(data)
        except EstimatesError as e:
            raise EstimatesError(f"estimates file {path}: {e}") from None
        if basis is not None and table.basis_hash != basis.hash:
            raise EstimatesError(
                f"estimates file {path} was made for another basis (hash {table.basis_hash[:12]}, "
                f"this basis is {basis.hash[:12]}). Re-run the estimation."
            )
        if action is not None and table.action != action:
            raise EstimatesError(f"estimates file {path} is for '{table.action}', not '{action}'.")
        if robot is not None and table.robot != robot:
            raise EstimatesError(
                f"estimates file {path} was made on robot {table.robot!r}, not {robot!r}."
            )
        if basis is not None:
            _check_space(table, basis, path)
        return table

    # ---- reporting ----------------------------------------------------------------------

    def summary_dict(self) -> dict[str, Any]:
        """The machine-readable summary (CLI ``--json``), estimates best first with all their
        fields; ``seconds`` is the total walkout time, independent of the number of workers;
        ``adaptive`` is the adaptive record, or None for a fixed n."""
        return {
            "action": self.action,
            "method": self.method,
            "fidelity": self.fidelity,
            "steps": self.steps,
            "seed": self.seed,
            "walkouts_per_composition": self.walkouts_per_composition,
            "starts": self.starts,
            "time_step": self.time_step,
            "seconds": math.fsum(e.seconds for e in self.estimates),
            "estimates": [e.to_dict() for e in self._ranked],
            "adaptive": None if self.adaptive is None else self.adaptive.to_dict(),
            **({"obstacles": self.obstacles} if self.obstacles else {}),
        }


def format_table(table: EstimateTable) -> str:
    """The paper's table form as text (composition, P̂, 95% interval, n), best first, and
    for an adaptive table a line on how it stopped. An online table's walkouts are one per
    composition, deterministic from one start: no interval is shown, since there is no
    sample to draw one from."""
    online = table.method == "online"
    rows = [(e.label, f"{e.p_hat:.3f}", _interval(e, online), str(e.n)) for e in table.ranked()]
    head = ("composition a", "P̂(s'|s,a)", "95% interval", "n")
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    title = (
        f"{table.action}: {table.method} ({table.fidelity}, T = {table.steps}, seed {table.seed})"
    )
    if online:
        title += ": one walkout per composition, deterministic from one start"

    def line(r: tuple[str, ...]) -> str:
        return f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:>{widths[2]}}  {r[3]:>{widths[3]}}"

    if table.obstacles:
        title += f", {table.obstacles} obstacles"
    lines = [title, line(head), *map(line, rows)]
    if table.obstacles:  # an obstacle's contacts, per walkout
        touched = [
            f"{e.label} {e.collisions:.1f}" for e in table.ranked() if e.collisions is not None
        ]
        lines.append("updates touching an obstacle, per walkout: " + ", ".join(touched))
    if table.adaptive is not None:
        lines.append(_adaptive_line(table.adaptive, len(table.estimates)))
    return "\n".join(lines) + "\n"


def _adaptive_line(a: AdaptiveRecord, compositions: int) -> str:
    """How an adaptive run stopped, in words."""
    within = f"within ε = {a.epsilon:g} of the best P̂ with confidence {a.confidence:g}"
    stop = "confident" if a.stopped == "confident" else "at max-walkouts"
    why = f"the first is {within}" if a.stopped == "confident" else f"none was shown {within}"
    return (
        f"adaptive ({a.rule}): stopped {stop} after {a.rounds} round{'s' * (a.rounds != 1)}, "
        f"{a.walkouts} walkouts of at most {a.max_walkouts * compositions}: {why}"
    )


def _interval(e: Estimate, online: bool) -> str:
    """The estimate's 95 % interval as text; none for an online table's one walkout."""
    return "—" if online else f"[{e.ci95[0]:.3f}, {e.ci95[1]:.3f}]"


# ---- checkpoints ------------------------------------------------------------------------


def walkout_from_record(record: dict, path) -> WalkoutResult:
    """One checkpointed walkout from its JSON record (its run id, if any, dropped);
    EstimatesError naming the checkpoint ``path`` if the record is corrupt."""
    try:
        return WalkoutResult.from_dict({k: v for k, v in record.items() if k != "run"})
    except EstimatesError as e:
        raise EstimatesError(f"checkpoint {path} holds a corrupt walkout: {e}") from None


# ---- checks -----------------------------------------------------------------------------


def _check_space(table: EstimateTable, basis: CausalControlBasis, path) -> None:
    """A table holds exactly its action's compositions in `basis`: none missing, none extra."""
    if table.action not in basis.connect_actions:
        known = ", ".join(basis.connect_actions) or "none"
        raise EstimatesError(
            f"estimates file {path} is for '{table.action}', which is not a connect action of "
            f"the basis ({known})."
        )
    have = {e.label for e in table.estimates}
    want = {c.label for c in _space(basis, table.action, table.estimates)}
    if extra := sorted(have - want):
        raise EstimatesError(
            f"estimates file {path} holds '{extra[0]}', which is not a composition of "
            f"'{table.action}'."
        )
    if missing := sorted(want - have):
        raise EstimatesError(f"estimates file {path} lacks '{missing[0]}' of '{table.action}'.")


def _space(basis: CausalControlBasis, action: str, entries) -> tuple:
    """The space a table's entries are of: the action's recovery chains when the first is
    a chain (a table of ``ccb estimate --recovery``), else its compositions."""
    first = next(iter(entries), None)
    label = getattr(first, "composition_label", None) or getattr(first, "label", "")
    return basis.recovery_space(action) if "→" in label else basis.action_space(action)


def _keys(data: Any, what: str, required: Iterable[str], optional: Iterable[str] = ()) -> None:
    if not isinstance(data, Mapping):
        raise EstimatesError(f"{what} must be a JSON object.")
    required, optional = [k for k in required if k not in optional], list(optional)
    missing = [k for k in required if k not in data]
    if missing:
        raise EstimatesError(f"{what} is missing '{missing[0]}' (wrong schema).")
    unknown = [k for k in data if k not in required and k not in optional]
    if unknown:
        raise EstimatesError(f"{what} has unknown key '{unknown[0]}' (wrong schema).")


def _text(value: Any, what: str) -> str:
    if not isinstance(value, str):
        raise EstimatesError(f"{what} must be text, got {value!r}.")
    return value


def _int(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise EstimatesError(f"{what} must be an integer, got {value!r}.")
    return value


def _num(value: Any, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise EstimatesError(f"{what} must be a finite number, got {value!r}.")
    return float(value)


def _unit(value: Any, what: str) -> float:
    if not 0.0 <= _num(value, what) <= 1.0:
        raise EstimatesError(f"{what} = {value} is outside [0, 1].")
    return float(value)


def _pair(value: Any, what: str) -> tuple[float, float]:
    if not isinstance(value, tuple | list) or len(value) != 2:
        raise EstimatesError(f"{what} must be a pair [lo, hi].")
    lo, hi = _unit(value[0], what), _unit(value[1], what)
    if lo > hi:
        raise EstimatesError(f"{what} = [{lo}, {hi}] has lo > hi.")
    return lo, hi


def _major_minor(version: str) -> tuple[int, int]:
    m = re.match(r"(\d+)\.(\d+)", version) if isinstance(version, str) else None
    if m is None:
        raise EstimatesError(f"version {version!r} is not of the form major.minor.patch.")
    return int(m[1]), int(m[2])


def default_estimates_path(action: str, starts: str = "ready", robot: str = ROBOT) -> Path:
    """The shipped estimates of `action` on `robot` ("<robot>/<arm>"; package data), which
    may not exist: walkouts from `ready` starts (what the assembly selects with), or from
    the paper's `uniform` starts (Tables I and II). Baxter's right arm's have no robot in
    their name; another arm's end in ``_<robot>_<arm>``."""
    from importlib.resources import files

    suffix = "" if starts == "uniform" else f"_{starts}"
    if robot != ROBOT:
        suffix += "_" + robot.replace("/", "_")
    return Path(str(files("ccb") / "data" / f"estimates_{action}{suffix}.json"))


def load_estimates(
    basis: CausalControlBasis,
    actions: Iterable[str],
    paths: Iterable[str | os.PathLike] = (),
    robot: str = ROBOT,
) -> dict[str, EstimateTable]:
    """Estimate tables for `actions` (names of connect actions): from `paths`, one table per
    file, which must then cover every action; with no `paths`, the shipped tables. Each is
    checked against `basis` and `robot` (`EstimateTable.load`), and must be made without
    obstacles (as the assembly runs); EstimatesError otherwise."""
    from ccb.basis import CausalControlBasis

    if not isinstance(basis, CausalControlBasis):
        raise EstimatesError(f"load_estimates needs a CausalControlBasis, not {basis!r}.")
    actions, paths = _names(actions, "actions", str), _names(paths, "paths", str | os.PathLike)
    tables: dict[str, EstimateTable] = {}
    sources: dict[str, str | os.PathLike] = {}
    for path in paths:
        table = EstimateTable.load(path, basis=basis, robot=robot)
        if table.obstacles:  # the station holds no boxes: its predictions would be wrong
            raise EstimatesError(
                f"estimates file {path} was made among {table.obstacles} obstacles; the "
                "assembly's scene has none."
            )
        if table.action in tables:  # which one would win is not for us to guess
            raise EstimatesError(
                f"estimates files {sources[table.action]} and {path} are both for "
                f"'{table.action}': give one table per action."
            )
        tables[table.action], sources[table.action] = table, path
    for action in actions:
        if action in tables:
            continue
        if paths:  # a mix of the user's tables and ours would be a silent surprise
            raise EstimatesError(
                f"the estimates given have no table for '{action}', which the task needs: add "
                f"one (made by `ccb estimate {action}`), or give none to use the shipped ones."
            )
        path = default_estimates_path(action, robot=robot)
        if not path.exists():
            raise EstimatesError(
                f"no estimates for action '{action}' on {robot}: give --estimates FILE "
                f"(made by `ccb estimate {action}`)."
            )
        tables[action] = EstimateTable.load(path, basis=basis, action=action, robot=robot)
    return tables


def _names(values: Any, what: str, kind) -> list:
    """`values` as a list of `kind`; a lone string (whose characters would be iterated) or
    anything else is an EstimatesError."""
    if isinstance(values, str | bytes | os.PathLike) or not isinstance(values, Iterable):
        raise EstimatesError(f"{what} must be a list, not {values!r}.")
    values = list(values)
    if not all(isinstance(v, kind) for v in values):
        raise EstimatesError(f"{what} must be a list of names or paths, not {values!r}.")
    return values
