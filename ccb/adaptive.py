"""Adaptive walkout estimates: stop once the best composition is known; Drake-free.

Best-arm identification over the compositions of one action. Each composition `a` is an arm;
its walkout `i` scores X_{a,i} ∈ [0, 1] (Eq. 1) and its P̂ is the mean μ_a = E X_{a,i}. A
walkout draws its start and goal from ``walkout_seed(seed, a, i)`` and resets its simulator,
so X_{a,0}, X_{a,1}, ... are i.i.d. and fixed before any is run: an allocation only chooses
how many of each arm's walkouts, always indices 0 .. n_a - 1, to look at. `next_round` is
that choice, a pure function of the scores so far, so a run is deterministic per seed
(any executor, any worker count) and a resumed run makes the same decisions.

**The rule** (LUCB, Kalyanakrishnan, Tewari, Auer and Stone 2012, in rounds). Settings:
ε (`epsilon`), δ = 1 - `confidence`, n0 (`first`), b (`batch`), N (`max_walkouts`).

1. First round: n0 walkouts of every arm.
2. After each round, each arm gets a mean m_a = fsum(scores) / n_a (exactly the table's
   P̂) and bounds [L_a, U_a] (below). An arm *passes* when L_a > U_c - ε for every other
   arm c. The *tops* are the arms of the highest mean.
3. Stop ``confident`` when every top passes.
4. Else let h be the first failing top by label (the leader; ties break by label), and
   its challengers the other arms with U_c ≥ L_h + ε, strongest (highest U_c, then label)
   first. The contenders are h and its challengers. If every contender has N walkouts,
   stop ``max-walkouts``. Else the next round gives min(b, N - n_a) more walkouts to h (if
   below N) and to the strongest challenger below N; no other arm gets any.

An arm's counts are therefore n0, n0 + b, n0 + 2b, ..., capped at N: its j-th *look*
(j = 1, 2, ...) is at count n_j = min(n0 + (j - 1) b, N), whatever the other arms did.

**The bounds**, at look j of arm a among K arms: the error budget δ_j = δ / (K j (j + 1))
is split in four, δ_j / 4 for each side of two bounds on a mean of n i.i.d. [0, 1] values,
and [L_a, U_a] is their intersection with [0, 1]:

- Chernoff-Hoeffding (Hoeffding 1963, Thm. 1; the Bernoulli relative entropy bounds the
  tails of any [0, 1] mean): U = max{q ≥ m : n kl(m, q) ≤ ln(4 / δ_j)}, and L likewise below
  m; kl is the Bernoulli relative entropy, inverted by bisection to double precision,
  each bound taken on its outer side.
- Empirical Bernstein (Maurer and Pontil 2009, Thm. 4, n ≥ 2), with V the unbiased sample
  variance and λ = ln(8 / δ_j): m ± (√(2 V λ / n) + 7 λ / (3 (n - 1))).

The first is the tighter one for scores that are mostly 0 or 1 (most walkouts meet their
objectives or stall); the second wins when the scores vary little around an inner value.

**The guarantee.** Let G be the event that every bound of every arm at every look contains
its μ_a. A look's count is fixed by its index j, so each of these is a bound at a fixed n,
and P(not G) ≤ Σ_a Σ_j δ / (K j (j + 1)) ≤ δ, however the looks were chosen. On G, when the
run stops ``confident``, every top t has μ_t ≥ L_t > U_c - ε ≥ μ_c - ε for every other arm
c: whichever top the table ranks first is ε-best. So: with probability at least
`confidence`, a run that stops ``confident`` selects a composition whose P̂ is within ε of
the best one's. A run that stops ``max-walkouts`` has no such guarantee: its choice is the
empirical best of at most N walkouts each, as a fixed run's is.

Not promised: the P̂ of an arm dropped early rests on fewer walkouts (its n, and its
interval in the table, say so), and means read at an adaptive stop are slightly biased
towards the decision; the rule decides which composition is best, not every P̂ to ±ε.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

from ccb.checks import is_integer, is_real
from ccb.errors import EstimatesError

RULE = "lucb-kl-bernstein"  # the rule above, as the table records it
CONFIDENT, MAX_WALKOUTS = "confident", "max-walkouts"  # why a run stopped
STOPS = (CONFIDENT, MAX_WALKOUTS)
DEFAULT_EPSILON = 0.03
DEFAULT_CONFIDENCE = 0.95
DEFAULT_MAX_WALKOUTS = 500  # per composition, the paper's fixed count
DEFAULT_FIRST = 20  # walkouts of every composition in the first round
DEFAULT_BATCH = 20  # walkouts per chosen composition in each later round
MAX_COUNT = 1_000_000  # per composition, as ccb.estimators.MAX_WALKOUTS
_TOLERANCE = 1e-12  # the width at which bisection stops, rounding outwards


@dataclass(frozen=True)
class Adaptive:
    """The settings of an adaptive estimate (see the module docstring): the choice is
    `epsilon`-best (P̂ within ε, in [0, 1] units) with probability `confidence`; `first`
    walkouts of every composition, then `batch` more for each chosen one per round, at most
    `max_walkouts` per composition."""

    epsilon: float = DEFAULT_EPSILON
    confidence: float = DEFAULT_CONFIDENCE
    max_walkouts: int = DEFAULT_MAX_WALKOUTS
    first: int = DEFAULT_FIRST
    batch: int = DEFAULT_BATCH

    def validate(self) -> Adaptive:
        """These settings, checked; EstimatesError naming the first bad one."""
        for key in ("epsilon", "confidence"):
            value = getattr(self, key)
            if not is_real(value) or not 0.0 < value < 1.0:
                raise EstimatesError(
                    f"the adaptive {key} must be a number in (0, 1), not {value!r}."
                )
        for key, low in (("first", 2), ("batch", 1), ("max_walkouts", 1)):
            value = getattr(self, key)
            if not is_integer(value) or not low <= value <= MAX_COUNT:
                raise EstimatesError(
                    f"the adaptive {key} must be an integer in [{low}, {MAX_COUNT}], not {value!r}."
                )
        if self.max_walkouts < self.first:
            raise EstimatesError(
                f"the adaptive max_walkouts ({self.max_walkouts}) is below the first round's "
                f"{self.first} walkouts per composition."
            )
        return Adaptive(
            float(self.epsilon), float(self.confidence), int(self.max_walkouts),
            int(self.first), int(self.batch),
        )  # fmt: skip

    def look(self, n: int) -> int:
        """The look index j ≥ 1 of an arm at count `n`, which must be on the schedule
        n0, n0 + b, ..., N (EstimatesError otherwise)."""
        on = self.first <= n <= self.max_walkouts and (
            (n - self.first) % self.batch == 0 or n == self.max_walkouts
        )
        if not on:
            raise EstimatesError(
                f"{n} walkouts is not a count the adaptive rule reaches (first {self.first}, "
                f"batch {self.batch}, at most {self.max_walkouts})."
            )
        return 1 + -(-(n - self.first) // self.batch)


@dataclass(frozen=True)
class Arm:
    """One arm after a round: its walkouts `n`, mean score `mean` and bounds [`lo`, `hi`]
    on its P̂ at this look (all in [0, 1])."""

    n: int
    mean: float
    lo: float
    hi: float


@dataclass(frozen=True)
class Stop:
    """The end of an adaptive run: why (`CONFIDENT` or `MAX_WALKOUTS`), the leader (the
    first top by label) and every arm's state, by label."""

    reason: str
    leader: str
    arms: Mapping[str, Arm] = field(compare=False)


def bounds(scores: Sequence[float], delta: float) -> tuple[float, float]:
    """[L, U] on the mean of i.i.d. scores in [0, 1], failing with probability at most
    `delta`: the intersection of the Chernoff-Hoeffding and empirical-Bernstein bounds, each
    side of each at delta / 4 (module docstring). Needs two scores or more."""
    n = len(scores)
    if n < 2 or not 0.0 < delta < 1.0:
        raise EstimatesError(f"bounds need n >= 2 scores and delta in (0, 1), got {n}, {delta}.")
    m = math.fsum(scores) / n
    variance = math.fsum((x - m) ** 2 for x in scores) / (n - 1)
    lam = math.log(8.0 / delta)
    radius = math.sqrt(2.0 * variance * lam / n) + 7.0 * lam / (3.0 * (n - 1))
    level = math.log(4.0 / delta) / n
    lo = max(0.0, m - radius, 1.0 - _kl_upper(1.0 - m, level))
    hi = min(1.0, m + radius, _kl_upper(m, level))
    return lo, hi


def next_round(
    scores_by_label: Mapping[str, Sequence[float]], settings: Adaptive
) -> dict[str, int] | Stop:
    """The next round of the rule (module docstring), from each arm's scores so far (by
    label, walkouts 0 .. n - 1 in index order): how many *more* walkouts each chosen arm
    gets (indices continue from its count; arms not named get none), or `Stop`. With no
    scores yet it is the first round. EstimatesError for a count off the schedule or a
    score outside [0, 1]."""
    s = settings.validate() if isinstance(settings, Adaptive) else None
    if s is None:
        raise EstimatesError(f"the adaptive settings must be an Adaptive, not {settings!r}.")
    if not isinstance(scores_by_label, Mapping) or not scores_by_label:
        raise EstimatesError("the adaptive rule needs the scores of at least one composition.")
    labels = sorted(scores_by_label)
    if all(len(scores_by_label[a]) == 0 for a in labels):
        return {a: s.first for a in labels}
    delta, k = 1.0 - s.confidence, len(labels)
    arms: dict[str, Arm] = {}
    for a in labels:
        scores = [float(x) for x in scores_by_label[a]]
        if not all(0.0 <= x <= 1.0 for x in scores):  # also refuses NaN
            raise EstimatesError(f"the scores of '{a}' must lie in [0, 1].")
        j = s.look(len(scores))
        lo, hi = bounds(scores, delta / (k * j * (j + 1)))
        arms[a] = Arm(len(scores), math.fsum(scores) / len(scores), lo, hi)

    def passes(a: str) -> bool:
        return all(arms[a].lo > arms[c].hi - s.epsilon for c in labels if c != a)

    best = max(arm.mean for arm in arms.values())
    tops = [a for a in labels if arms[a].mean == best]
    failing = [a for a in tops if not passes(a)]
    if not failing:
        return Stop(CONFIDENT, tops[0], arms)
    h = failing[0]
    challengers = sorted(
        (c for c in labels if c != h and arms[c].hi >= arms[h].lo + s.epsilon),
        key=lambda c: (-arms[c].hi, c),
    )
    chosen = [h] if arms[h].n < s.max_walkouts else []
    chosen += [c for c in challengers if arms[c].n < s.max_walkouts][:1]
    if not chosen:
        return Stop(MAX_WALKOUTS, tops[0], arms)
    return {a: min(s.batch, s.max_walkouts - arms[a].n) for a in chosen}


def _kl(p: float, q: float) -> float:
    """The Bernoulli relative entropy kl(p, q) [nats], p in [0, 1], q in [0, 1]."""
    if q <= 0.0 or q >= 1.0:
        return 0.0 if p == q else math.inf
    out = p * math.log(p / q) if p > 0.0 else 0.0
    return out + ((1.0 - p) * math.log((1.0 - p) / (1.0 - q)) if p < 1.0 else 0.0)


def _kl_upper(m: float, level: float) -> float:
    """The largest q ≥ m with kl(m, q) ≤ `level`, by bisection to `_TOLERANCE`, rounded up
    (so the bound stays valid). Pinsker's kl(m, q) ≥ 2 (q - m)² brackets it."""
    lo, hi = m, min(1.0, m + math.sqrt(0.5 * level))
    while hi - lo > _TOLERANCE:
        mid = 0.5 * (lo + hi)
        if mid <= lo or mid >= hi:
            break
        if _kl(m, mid) > level:
            hi = mid
        else:
            lo = mid
    return hi
