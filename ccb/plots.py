"""Matplotlib figures for estimates, potentials and calibration (Agg-safe).

Every function builds a new :class:`matplotlib.figure.Figure` without touching pyplot's
global state (no window, no backend switch), so it works headless and in notebooks, and
returns it for the caller to show or save (``fig.savefig("out.png")``). The one exception,
:func:`plot_reliability`, may draw on the caller's Axes instead, and returns the Axes.

``PAPER_TABLE_I`` and ``PAPER_TABLE_II`` are the paper's transition-probability estimates
(Sheetz et al., Tables I and II), by composition label, for plotting beside ours.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
from matplotlib.figure import Figure

from ccb.errors import EstimatesError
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
    ax.set_title(title or f"{table_caption(table)}; 95 % intervals", fontsize="medium")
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


def plot_reliability(calibration: Mapping, ax=None, label: str | None = None):
    """The reliability diagram of a :func:`ccb.conditioned.calibration` result: for each
    non-empty bin, the observed success frequency (its mean y) against the mean predicted P̂
    (its mean p), joined by a line, each marker's area growing with the bin's count; the
    diagonal (perfect calibration); the legend gives `label` with the ECE and Brier score.
    Both axes are dimensionless probabilities in [0, 1].

    Draws on `ax` when given (to overlay estimators; the diagonal is drawn once per Axes,
    gid "diagonal"), else on a new Figure's axes, and returns the Axes (``ax.figure`` is the
    Figure). Each call adds one line (gid "reliability:<label>") and one scatter collection.
    EstimatesError for a dict that is not a calibration result.
    """
    try:
        full = [b for b in calibration["bins"] if b["n"] > 0]
        x, y = [float(b["mean_p"]) for b in full], [float(b["mean_y"]) for b in full]
        counts = np.array([int(b["n"]) for b in full], dtype=float)
        ece, brier = float(calibration["ece"]), float(calibration["brier"])
    except (KeyError, TypeError, ValueError):
        raise EstimatesError(
            "plot_reliability needs a ccb.conditioned.calibration result."
        ) from None
    if not full:
        raise EstimatesError("plot_reliability needs at least one non-empty bin.")
    if ax is None:
        ax = Figure(figsize=(4.4, 4.2), layout="constrained").add_subplot()
    if not any(line.get_gid() == "diagonal" for line in ax.get_lines()):
        ax.plot([0, 1], [0, 1], color="k", linestyle="--", linewidth=1, label="calibrated",
                gid="diagonal")  # fmt: skip
    name = label or "P̂"
    (line,) = ax.plot(x, y, linewidth=1, label=f"{name} (ECE {ece:.3f}, Brier {brier:.3f})",
                      gid=f"reliability:{name}")  # fmt: skip
    ax.scatter(x, y, s=15 + 285 * counts / counts.sum(), color=line.get_color(), zorder=3,
               edgecolors="white", linewidths=0.5)  # fmt: skip
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(0.0, 1.05)
    ax.set_xlabel("mean predicted P̂(s′ | s, a)  [–]")
    ax.set_ylabel("observed success frequency  [–]")
    ax.set_title("reliability (marker area: states per bin)", fontsize="medium")
    ax.legend(fontsize="small", loc="upper left")
    ax.grid(alpha=0.3)
    return ax


# ---- graphs, drawn without graphviz's `dot` binary ---------------------------------------

_UNNAMED = re.compile(r"drake/(?:\w+/)*(\w+)@[0-9a-f]+")  # Drake's default system name
_BLUE = "#1f5fa8"  # the compose slot and a connect action's controllers, as in the DOT
_NODE_STYLES = {  # box style, face colour, text colour
    "condition": ("round,pad=0.35", "white", "black"),
    "effect": ("round4,pad=0.35", "#eef3e8", "black"),
    "controller": ("square,pad=0.35", "white", "black"),
    "slot": ("square,pad=0.35", _BLUE, "white"),
    "step": ("round,pad=0.35", "#f4f4f4", "black"),
    "system": ("square,pad=0.3", "#f4f4f4", "black"),
}


def table_caption(table) -> str:
    """What an :class:`ccb.estimates.EstimateTable` was measured from, for titles: action,
    start distribution, walkout plant step [s] (dynamic tables), fidelity, robot and n."""
    dt = f", dt = {table.time_step:g} s" if table.fidelity == "dynamic" and table.time_step else ""
    n = table.walkouts_per_composition or table.estimates[0].n
    return (
        f"{table.action}: {table.starts} starts{dt}, {table.fidelity} {table.method}, "
        f"{table.robot}, n = {n}"
    )


def plot_causal_graph(basis, name: str, title: str | None = None):
    """The causal graph `name` of a :class:`ccb.basis.CausalControlBasis` as a picture:
    preconditions → controllers → effects, left to right; a connect action's controllers in
    blue (they are composed). Needs matplotlib and networkx only, no graphviz binary.

    Returns the Figure; each node is a text of its label (gid "node:<label>") and each edge
    an arrow (gid "edge:<from> -> <to>")."""
    import networkx as nx

    graph = basis.causal(name)
    g = nx.DiGraph()
    kind = "slot" if graph.connect else "controller"
    for layer, labels, style in (
        (0, graph.preconditions, "condition"),
        (1, graph.controllers, kind),
        (2, graph.effects, "effect"),
    ):
        for label in labels:
            g.add_node(label, layer=layer, style=style)
    g.add_edges_from((p, c) for p in graph.preconditions for c in graph.controllers)
    g.add_edges_from((c, e) for c in graph.controllers for e in graph.effects)
    head = f"causal graph {graph.name}" + (" (connect)" if graph.connect else "")
    return _draw_graph(g, title or head)


def plot_temporal_graph(basis, action: str, composition=None, title: str | None = None):
    """`action`'s temporal graph as a picture: its steps in order, left to right, the
    compose slot in blue showing `composition` (a Composition) when given, else the set of
    controllers it composes (as `CausalControlBasis.temporal_dot`). Returns the Figure, its
    nodes and edges with gids as in `plot_causal_graph`."""
    import networkx as nx

    graph = basis.temporal(action)
    g = nx.DiGraph()  # nodes are step indices: a step may repeat (close, open, close)
    for i, s in enumerate(graph.steps):
        if s.kind == "compose":
            cg = basis.slot_graph(action)
            chosen = composition.label if composition else "{" + ", ".join(cg.controllers) + "}"
            label, style = f"compose {cg.name}\n{chosen}", "slot"
        else:
            label, style = s.text.replace("_", " "), "step"
        g.add_node(i, layer=i, style=style, label=label)
    g.add_edges_from((i, i + 1) for i in range(len(graph.steps) - 1))
    head = f"{graph.action}({', '.join('?' + p for p in graph.params)})"
    return _draw_graph(g, title or f"temporal graph {head}")


def system_graph(diagram) -> tuple[list[str], list[tuple[str, str, str, str]]]:
    """A Drake Diagram's subsystems (names) and its internal connections as (from system,
    output port, to system, input port), sorted: the structure `GetGraphvizString` draws.
    An unnamed system ("drake/systems/Adder@00005d...") is named by its class, numbered
    when its class repeats."""
    names, seen = {}, Counter()
    for system in diagram.GetSystems():
        name = system.get_name()
        if (unnamed := _UNNAMED.fullmatch(name)) is not None:
            seen[unnamed[1]] += 1
            name = unnamed[1] + (f" {seen[unnamed[1]]}" if seen[unnamed[1]] > 1 else "")
        names[id(system)] = name
    edges = sorted(
        (names[id(src)], src.get_output_port(o).get_name(), names[id(dst)],
         dst.get_input_port(i).get_name())
        for (dst, i), (src, o) in diagram.connection_map().items()
    )  # fmt: skip
    return list(names.values()), edges


def describe_system_diagram(diagram) -> str:
    """The short text form of a Drake Diagram, where a picture cannot be shown: its
    subsystems, then one line per connection, "system.output → system.input"."""
    systems, edges = system_graph(diagram)
    lines = [f"{diagram.get_name()}: {len(systems)} systems, {len(edges)} connections"]
    lines += [f"  {s}" for s in systems]
    lines += [f"  {a}.{o} → {b}.{i}" for a, o, b, i in edges]
    return "\n".join(lines)


def plot_system_diagram(diagram, title: str | None = None):
    """A Drake Diagram as a picture: one box per subsystem, one arrow per pair of connected
    subsystems (however many ports join them), laid out left to right in the order signals
    flow (feedback loops share a column); `describe_system_diagram` lists the ports. Returns
    the Figure, its nodes and edges with gids as in `plot_causal_graph`."""
    import networkx as nx

    systems, edges = system_graph(diagram)
    g = nx.DiGraph()
    g.add_nodes_from(systems, style="system")
    g.add_edges_from((a, b) for a, _, b, _ in edges if a != b)
    dag = nx.condensation(g)  # strongly connected components: a DAG to layer
    for layer, members in enumerate(nx.topological_generations(dag)):
        for c in members:
            for name in dag.nodes[c]["members"]:
                g.nodes[name]["layer"] = layer
    return _draw_graph(g, title or diagram.get_name(), font=7)


def _draw_graph(g, title: str, font: float = 9):
    """Draw a networkx DiGraph whose nodes carry "layer" (column), "style" (a key of
    _NODE_STYLES) and optionally "label" (default: the node itself): a text box per node, an
    arrow per edge, on a new Figure."""
    import networkx as nx

    layers = max(d["layer"] for _, d in g.nodes(data=True)) + 1
    tallest = max(sum(d["layer"] == k for _, d in g.nodes(data=True)) for k in range(layers))
    pos = nx.multipartite_layout(g, subset_key="layer", align="vertical", scale=1.0)
    fig = Figure(figsize=(max(4.0, 2.1 * layers), max(1.6, 0.75 * tallest + 0.8)))
    ax = fig.add_subplot()
    texts = {}
    for node, data in g.nodes(data=True):
        box, face, colour = _NODE_STYLES[data["style"]]
        x, y, label = *pos[node], data.get("label", node)
        texts[node] = ax.text(
            x, y, label, ha="center", va="center", fontsize=font, color=colour, zorder=3,
            bbox={"boxstyle": box, "facecolor": face, "edgecolor": "0.3"}, gid=f"node:{label}",
        )  # fmt: skip
    for a, b in g.edges():
        back = g.nodes[b]["layer"] <= g.nodes[a]["layer"]  # feedback: curve it aside
        ax.annotate(
            "", xy=(0.5, 0.5), xycoords=texts[b], xytext=(0.5, 0.5), textcoords=texts[a],
            arrowprops={
                "arrowstyle": "-|>", "color": "0.35", "shrinkA": 0, "shrinkB": 0,
                "patchA": texts[a].get_bbox_patch(), "patchB": texts[b].get_bbox_patch(),
                "connectionstyle": "arc3,rad=0.3" if back else "arc3",
            },
            gid=f"edge:{g.nodes[a].get('label', a)} -> {g.nodes[b].get('label', b)}",
        )  # fmt: skip
    xs, ys = zip(*pos.values(), strict=True)
    pad_x = 0.6 / max(layers - 1, 1) + 0.25
    ax.set_xlim(min(xs) - pad_x, max(xs) + pad_x)
    ax.set_ylim(min(ys) - 0.5, max(ys) + 0.5)
    ax.set_axis_off()
    ax.set_title(title, fontsize=font + 1)
    return fig
