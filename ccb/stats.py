"""Walkout scores (the paper's Eq. 1) and their confidence intervals.

Both intervals are Wilson score intervals. :func:`wilson_interval` is the textbook one for a
success count. :func:`mean_interval` applies the same formula to the mean of scores in
[0, 1]: for X ∈ [0, 1], Var X = E[X²] − m² ≤ E[X] − m² = m(1 − m), the variance of a
Bernoulli with the same mean, so the Wilson interval at p̂ = mean is valid and conservative
(exact in the common case where nearly every walkout scores 0 or 1). Unlike a t interval it
stays inside [0, 1], is defined for n = 1, and does not collapse to a point when all scores
are equal (500 met walkouts still leave [0.992, 1]); unlike a bootstrap it is deterministic
and costs nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from enum import StrEnum


class Outcome(StrEnum):
    """How a walkout ended: objectives ``met``; ``bad_progress`` (a local minimum: no
    progress while the objectives are unmet); ``partial`` (the update budget T ran out while
    progressing); ``failed`` (the walkout raised; it scores 0 and is counted separately)."""

    MET = "met"
    BAD_PROGRESS = "bad_progress"
    PARTIAL = "partial"
    FAILED = "failed"


def eq1_score(outcome: Outcome | str, phi_start: float | None, phi_end: float | None) -> float:
    """The paper's Eq. 1 for one walkout: 1 if the objectives are met, 0 on bad progress (and
    for a failed walkout), otherwise the fraction of the potential removed,
    (φ(s) − φ(s_T)) / φ(s), clipped to [0, 1]. The φ values matter only for ``partial``; there,
    a φ(s) ≤ 0 or any non-finite or missing φ scores 0: no progress was measurable, and a
    broken measurement must never raise P̂."""
    outcome = Outcome(outcome)
    if outcome is Outcome.MET:
        return 1.0
    if outcome is not Outcome.PARTIAL:
        return 0.0
    if phi_start is None or phi_end is None:
        return 0.0
    start, end = float(phi_start), float(phi_end)
    if not (math.isfinite(start) and math.isfinite(end)) or start <= 0.0:
        return 0.0
    return min(1.0, max(0.0, (start - end) / start))


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for a binomial proportion successes / n; (0, 1) when n = 0."""
    if isinstance(successes, bool) or isinstance(n, bool) or not 0 <= successes <= n:
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}.")
    if n == 0:
        return (0.0, 1.0)
    return _wilson(successes / n, n, z, exact_ends=(successes == 0, successes == n))


def mean_interval(values: Iterable[float], z: float = 1.96) -> tuple[float, float]:
    """Conservative interval for the mean of scores in [0, 1]: the Wilson interval at
    p̂ = mean (see the module docstring for why); (0, 1) for no values."""
    xs = [float(v) for v in values]
    if any(not 0.0 <= x <= 1.0 for x in xs):  # also rejects NaN
        raise ValueError("mean_interval needs scores in [0, 1].")
    if not xs:
        return (0.0, 1.0)
    m = math.fsum(xs) / len(xs)
    return _wilson(m, len(xs), z, exact_ends=(m == 0.0, m == 1.0))


def _wilson(p: float, n: int, z: float, exact_ends: tuple[bool, bool]) -> tuple[float, float]:
    z2 = z * z
    denom = 1.0 + z2 / n
    center = (p + z2 / (2 * n)) / denom
    half = z * math.sqrt(p * (1.0 - p) / n + z2 / (4 * n * n)) / denom
    lo = 0.0 if exact_ends[0] else max(0.0, min(p, center - half))
    hi = 1.0 if exact_ends[1] else min(1.0, max(p, center + half))
    return (lo, hi)
