"""ccb.plots: each figure builds headless from small real data (no image comparison)."""

import io
from importlib import resources

import pytest
from matplotlib.figure import Figure

from ccb import plots
from ccb.estimates import EstimateTable


@pytest.fixture(scope="module")
def insert_table():
    return EstimateTable.load(resources.files("ccb") / "data" / "estimates_insert.json")


def test_plot_estimates_bars_per_composition(insert_table):
    fig = plots.plot_estimates(insert_table)
    assert isinstance(fig, Figure)
    assert len(fig.axes[0].patches) == 2


def test_plot_estimates_beside_the_paper(insert_table):
    fig = plots.plot_estimates(insert_table, paper=plots.PAPER_TABLE_I)
    assert len(fig.axes[0].patches) == 4  # ours and the paper's, per composition
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels()]
    assert set(labels) == set(plots.PAPER_TABLE_I)


def test_paper_tables_match_the_action_spaces():
    from ccb.basis import default_basis

    basis = default_basis()
    assert set(plots.PAPER_TABLE_I) == {c.label for c in basis.action_space("insert")}
    assert set(plots.PAPER_TABLE_II) == {c.label for c in basis.action_space("screw")}


def test_plot_potentials_one_line_per_controller_and_tolerance():
    log = {"t": [0.05, 0.1, 0.15], "pos": [400.0, 90.0, 0.5], "rot": [30.0, 2.0, 0.0]}
    fig = plots.plot_potentials(log)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert len(ax.get_lines()) == 3
    assert ax.get_yscale() == "log"


def test_plot_potentials_rejects_mismatched_log():
    with pytest.raises(ValueError):
        plots.plot_potentials({"t": [0.0, 1.0], "pos": [1.0]})


def test_plot_calibration_points_and_diagonal(insert_table):
    pairs = [(e.label, e.p_hat, e.met, e.n) for e in insert_table.estimates]
    fig = plots.plot_calibration(pairs)
    assert isinstance(fig, Figure)
    ax = fig.axes[0]
    assert len(ax.containers) == 2  # one errorbar per pair
    assert len(ax.get_lines()) >= 1 + 2  # the diagonal and the two points
    fig.savefig(io.BytesIO(), format="png")  # renders under Agg


# ---- graphs without graphviz -------------------------------------------------------------


@pytest.fixture
def no_dot(tmp_path, monkeypatch):
    """A PATH with no graphviz `dot` on it, as on a fresh machine."""
    import shutil

    monkeypatch.setenv("PATH", str(tmp_path))
    assert shutil.which("dot") is None


def _gids(fig, kind: str) -> set[str]:
    ax = fig.axes[0]
    return {a.get_gid()[len(kind) + 1 :] for a in ax.texts if (a.get_gid() or "").startswith(kind)}


def test_the_causal_graph_is_a_picture_of_its_nodes_and_edges(no_dot):
    from ccb.basis import default_basis

    basis = default_basis()
    graph = basis.causal("insert")
    fig = plots.plot_causal_graph(basis, "insert")
    assert isinstance(fig, Figure)
    assert _gids(fig, "node") == {*graph.preconditions, *graph.controllers, *graph.effects}
    edges = _gids(fig, "edge")
    assert f"{graph.preconditions[0]} -> pos" in edges
    assert "rot -> connected(?obj, ?target)" in edges
    assert len(edges) == len(graph.controllers) * (len(graph.preconditions) + len(graph.effects))
    assert "(connect)" in fig.axes[0].get_title()
    fig.savefig(io.BytesIO(), format="png")  # it renders headless


def test_the_temporal_graph_shows_its_steps_in_order_and_the_chosen_composition(no_dot):
    from ccb.basis import default_basis
    from ccb.composition import Composition

    basis = default_basis()
    fig = plots.plot_temporal_graph(basis, "insert", Composition.parse("rot ◁ pos"))
    slot = "compose insert\nrot ◁ pos"
    assert _gids(fig, "node") == {"move ready", slot, "connect", "gripper open"}
    assert _gids(fig, "edge") == {
        f"move ready -> {slot}", f"{slot} -> connect", "connect -> gripper open",
    }  # fmt: skip
    assert fig.axes[0].get_title() == "temporal graph insert(?obj, ?target)"


def test_a_step_that_repeats_is_drawn_once_per_time_it_runs(no_dot, tmp_path):
    import yaml

    from ccb.basis import CausalControlBasis, default_basis

    data = yaml.safe_load(default_basis().to_yaml())
    steps = data["temporal_graphs"]["pick-up"]["steps"]
    steps += ["gripper_open", "gripper_close"]  # a regrasp: close, open, close
    (tmp_path / "basis.yaml").write_text(yaml.safe_dump(data, allow_unicode=True))
    fig = plots.plot_temporal_graph(
        CausalControlBasis.from_yaml(tmp_path / "basis.yaml"), "pick-up"
    )
    texts = [t for t in fig.axes[0].texts if (t.get_gid() or "").startswith("node:")]
    assert [t.get_text() for t in texts].count("gripper close") == 2 and len(texts) == len(steps)
    arrows = [a for a in fig.axes[0].texts if (a.get_gid() or "").startswith("edge:")]
    assert len(arrows) == len(steps) - 1  # one chain, no step joined back to an earlier one
    assert arrows[-1].get_gid() == "edge:gripper open -> gripper close"


def _small_diagram():
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import Adder, ConstantVectorSource, Integrator

    b = DiagramBuilder()
    source = b.AddNamedSystem("source", ConstantVectorSource([1.0]))
    adder, integrator = b.AddSystem(Adder(2, 1)), b.AddNamedSystem("integrator", Integrator(1))
    b.Connect(source.get_output_port(), adder.get_input_port(0))
    b.Connect(adder.get_output_port(), integrator.get_input_port())
    b.Connect(integrator.get_output_port(), adder.get_input_port(1))  # a feedback loop
    diagram = b.Build()
    diagram.set_name("loop")
    return diagram


def test_a_drake_diagram_is_a_picture_and_a_short_text(no_dot):
    diagram = _small_diagram()
    fig = plots.plot_system_diagram(diagram)
    assert _gids(fig, "node") == {"source", "Adder", "integrator"}  # unnamed: its class
    assert _gids(fig, "edge") == {"source -> Adder", "Adder -> integrator", "integrator -> Adder"}
    text = plots.describe_system_diagram(diagram)
    assert text.splitlines()[0] == "loop: 3 systems, 3 connections"
    assert "  integrator.y0 → Adder.u1" in text.splitlines()
    assert len(text) < len(diagram.GetGraphvizString())


def test_a_table_caption_names_its_starts_and_time_step(insert_table):
    caption = plots.table_caption(insert_table)
    assert f"{insert_table.starts} starts" in caption
    assert f"dt = {insert_table.time_step:g} s" in caption
    assert caption in plots.plot_estimates(insert_table).axes[0].get_title()


def test_plot_reliability_draws_bins_and_overlays_on_one_diagonal():
    from ccb.conditioned import calibration
    from ccb.errors import EstimatesError

    p = [0.05, 0.15, 0.15, 0.55, 0.95, 1.0]
    cal = calibration(p, [0, 0, 1, 1, 1, 1])
    ax = plots.plot_reliability(cal, label="kNN")
    assert isinstance(ax.figure, Figure)
    (line,) = [x for x in ax.get_lines() if x.get_gid() == "reliability:kNN"]
    assert list(line.get_xdata()) == pytest.approx([0.05, 0.15, 0.55, 0.975])  # 4 bins used
    assert list(line.get_ydata()) == pytest.approx([0.0, 0.5, 1.0, 1.0])
    sizes = ax.collections[0].get_sizes()
    assert sizes[1] == sizes[3] > sizes[0]  # two states in bins 1 and 9, one in bin 0
    assert "ECE 0.208" in ax.get_legend().get_texts()[1].get_text()  # (.05+.7+.45+.05)/6
    again = plots.plot_reliability(calibration([0.5, 0.5], [0, 1]), ax=ax, label="global")
    assert again is ax and len(ax.collections) == 2
    assert [x.get_gid() for x in ax.get_lines()].count("diagonal") == 1
    ax.figure.savefig(io.BytesIO(), format="png")  # renders under Agg
    with pytest.raises(EstimatesError):
        plots.plot_reliability({"bins": [{"n": 1}]})
