"""Matplotlib figures for estimates, potentials and calibration (Agg-safe).

Every function builds a new :class:`matplotlib.figure.Figure` without touching pyplot's
global state (no window, no backend switch), so it works headless and in notebooks, and
returns it for the caller to show or save (``fig.savefig("out.png")``).

``PAPER_TABLE_I`` and ``PAPER_TABLE_II`` are the paper's transition-probability estimates
(Sheetz et al., Tables I and II), by composition label, for plotting beside ours.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from ccb.stats import wilson_interval

#: The paper's Table I (insert): P̂(s'|s, a) per composition, dimensionless in [0, 1].
PAPER_TABLE_I: dict[str, float] = {"pos ◁ rot": 0.723, "rot ◁ pos": 0.711}

#: The paper's Table II (screw): P̂(s'|s, a) per composition, dimensionless in [0, 1].
PAPER_TABLE_II: dict[str, float] = {
    "rot ◁ screw ◁ pos": 0.937,
    "pos ◁ screw ◁ rot": 0.936,
    "screw ◁ pos ◁ rot": 0.929,
    "pos ◁ rot ◁ screw": 0.925,
    "screw ◁ rot ◁ pos": 0.923,
    "rot ◁ pos ◁ screw": 0.904,
}

_OURS, _PAPER = "tab:blue", "tab:orange"


def plot_estimates(table, paper: Mapping[str, float] | None = None, title: str | None = None):
    """A bar chart of p̂ per composition of an :class:`ccb.estimates.EstimateTable`, best
    first, with its 95 % interval as error bars; with ``paper`` (label → p̂), the paper's
    value as a second bar beside each of ours (compositions the paper lacks get none).

    p̂ and the intervals are dimensionless probabilities in [0, 1]. Returns the Figure; its
    first axes holds one bar per composition (ours) plus one per paper value found.
    """
    estimates = table.ranked()
    labels = [e.label for e in estimates]
    p = np.array([e.p_hat for e in estimates])
    lo = np.array([e.ci95[0] for e in estimates])
    hi = np.array([e.ci95[1] for e in estimates])
    x = np.arange(len(labels), dtype=float)
    width = 0.4 if paper else 0.6
    fig = Figure(figsize=(max(4.0, 1.3 * len(labels) + 1.5), 3.6), layout="constrained")
    ax = fig.add_subplot()
    ours_x = x - width / 2 if paper else x
    ax.bar(
        ours_x, p, width, yerr=np.vstack([p - lo, hi - p]), capsize=4, color=_OURS,
        label=f"ours ({table.fidelity}, n = {table.walkouts_per_composition or estimates[0].n})",
    )  # fmt: skip
    if paper:
        found = [(i, paper[lab]) for i, lab in enumerate(labels) if lab in paper]
        if found:
            idx, vals = zip(*found, strict=True)
            ax.bar(x[list(idx)] + width / 2, vals, width, color=_PAPER, label="paper")
    ax.set_xticks(
        x,
        labels,
        rotation=20 if len(labels) > 3 else 0,
        ha="right" if len(labels) > 3 else "center",
    )
    ax.set_ylim(0.0, 1.15)
    ax.set_ylabel("P̂(s′ | s, a)  [–]")
    ax.set_title(title or f"{table.action}: {table.method} estimates, 95 % intervals")
    ax.legend(loc="upper right", ncols=2, fontsize="small")
    ax.grid(axis="y", alpha=0.3)
    return fig


def plot_potentials(log: Mapping[str, Sequence[float]], title: str | None = None):
    """Each controller's normalised potential φ̃ = (error / tolerance)² (dimensionless, log
    scale) against simulated time t [s], from the ``log`` of
    ``ccb.diagrams.compose.run_compose`` (``{"t": [...], name: [...]}``), with the tolerance
    line φ̃ = 1 below which a controller's objective is met.

    Returns the Figure; its axes holds one line per controller plus the tolerance line.
    """
    if "t" not in log:
        raise ValueError("the potentials log needs a 't' entry (times in seconds).")
    t = np.asarray(log["t"], dtype=float)
    names = [k for k in log if k != "t"]
    fig = Figure(figsize=(6.0, 3.6), layout="constrained")
    ax = fig.add_subplot()
    for name in names:
        phi = np.asarray(log[name], dtype=float)
        if phi.shape != t.shape:
            raise ValueError(f"potential '{name}' has {phi.size} values for {t.size} times.")
        ax.plot(t, np.where(phi > 0, phi, np.nan), label=f"φ̃ {name}")  # 0 is off a log axis
    ax.axhline(1.0, color="k", linestyle="--", linewidth=1, label="tolerance (φ̃ = 1)")
    ax.set_yscale("log")
    ax.set_xlabel("t  [s]")
    ax.set_ylabel("φ̃ = (error / tolerance)²  [–]")
    ax.set_title(title or "normalised potentials")
    ax.legend(fontsize="small")
    ax.grid(alpha=0.3, which="both")
    return fig


def plot_calibration(pairs: Iterable[tuple[str, float, int, int]], title: str | None = None):
    """Measured success rate successes / n against the predicted p̂, one point per
    ``(label, p_hat, successes, n)`` tuple, with Wilson 95 % intervals as vertical error
    bars and the diagonal (perfect calibration: success rate = p̂). Both axes are
    dimensionless probabilities in [0, 1].

    Returns the Figure; its axes holds one errorbar container per pair and the diagonal line.
    """
    pairs = list(pairs)
    fig = Figure(figsize=(4.4, 4.2), layout="constrained")
    ax = fig.add_subplot()
    ax.plot([0, 1], [0, 1], color="k", linestyle="--", linewidth=1, label="calibrated")
    for label, p_hat, successes, n in pairs:
        if n < 1:
            raise ValueError(f"'{label}' has n = {n}; a success rate needs n >= 1.")
        rate = successes / n
        lo, hi = wilson_interval(successes, n)
        ax.errorbar(
            [p_hat], [rate], yerr=[[rate - lo], [hi - rate]], fmt="o", capsize=4,
            label=f"{label} ({successes}/{n})",
        )  # fmt: skip
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("predicted P̂(s′ | s, a)  [–]")
    ax.set_ylabel("measured success rate  [–]")
    ax.set_title(title or "calibration: p̂ against execution")
    ax.legend(fontsize="small", loc="upper left")
    ax.grid(alpha=0.3)
    return fig
