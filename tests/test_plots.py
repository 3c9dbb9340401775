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
