"""Eq. 1, intervals, estimate tables and their files, checkpoints and walkout seeds."""

import dataclasses
import json
import math
import os

import pytest
from hypothesis import given
from hypothesis import strategies as st

import ccb
from ccb.basis import default_basis
from ccb.composition import Composition
from ccb.errors import EstimatesError
from ccb.estimates import (
    Estimate,
    EstimateTable,
    WalkoutResult,
    format_table,
    walkout_seed,
)
from ccb.stats import Outcome, eq1_score, mean_interval, wilson_interval

INSERT = default_basis().action_space("insert")  # rot ◁ pos, pos ◁ rot


def walkout(label, index, outcome, phi=(1.0, 0.5), updates=100, seconds=0.01, error=None):
    return WalkoutResult(
        label, index, walkout_seed(0, label, index), outcome, *phi, updates, seconds, error
    )


def results(label, met=0, bad=0, partial=(), failed=0):
    """Walkouts of ``label``: ``partial`` lists the φ_end of partial walkouts from φ = 1."""
    kinds = [Outcome.MET] * met + [Outcome.BAD_PROGRESS] * bad + [Outcome.FAILED] * failed
    out = [walkout(label, i, k) for i, k in enumerate(kinds)]
    out += [walkout(label, len(out) + i, "partial", (1.0, e)) for i, e in enumerate(partial)]
    return out


def table(spec=None, **kw):
    """An insert table; spec maps label → results() kwargs."""
    spec = spec or {
        "pos ◁ rot": {"met": 7, "bad": 2, "partial": [0.5]},
        "rot ◁ pos": {"met": 6, "bad": 4},
    }
    rs = [r for label, k in spec.items() for r in results(label, **k)]
    made = EstimateTable.from_results(
        default_basis(), "insert", rs, method="walkout", fidelity="kinematic", steps=300, seed=0
    )
    return EstimateTable(**{**made.to_dict(), "estimates": made.estimates, **kw})


# ---- Eq. 1 ---------------------------------------------------------------------------------


def test_eq1_met_bad_progress_and_failed():
    assert eq1_score(Outcome.MET, 5.0, 5.0) == 1.0
    assert eq1_score("met", None, None) == 1.0
    assert eq1_score(Outcome.BAD_PROGRESS, 1.0, 0.1) == 0.0
    assert eq1_score(Outcome.FAILED, 1.0, 0.0) == 0.0


def test_eq1_partial_is_the_fraction_of_potential_removed():
    assert eq1_score(Outcome.PARTIAL, 4.0, 1.0) == pytest.approx(0.75)
    assert eq1_score("partial", 2.0, 2.0) == 0.0


@pytest.mark.parametrize(
    "start, end, score",
    [
        (1.0, 2.0, 0.0),  # the potential grew: clipped to 0
        (1.0, -0.5, 1.0),  # overshoot below zero: clipped to 1
        (0.0, 0.0, 0.0),  # φ(s) ≤ 0: nothing to measure
        (-1.0, -2.0, 0.0),
        (math.nan, 0.5, 0.0),  # non-finite: never inflates P̂
        (1.0, math.inf, 0.0),
        (math.inf, 1.0, 0.0),
        (None, 0.5, 0.0),
    ],
)
def test_eq1_partial_edge_cases(start, end, score):
    assert eq1_score(Outcome.PARTIAL, start, end) == score


def test_eq1_unknown_outcome():
    with pytest.raises(ValueError):
        eq1_score("won", 1.0, 0.0)


@given(st.floats(allow_nan=True), st.floats(allow_nan=True), st.sampled_from(list(Outcome)))
def test_eq1_is_always_in_the_unit_interval(start, end, outcome):
    assert 0.0 <= eq1_score(outcome, start, end) <= 1.0


# ---- intervals ------------------------------------------------------------------------------


def test_wilson_known_values():
    # By hand, z = 1.96: denominator 1 + z²/n = 1.38416 at n = 10.
    assert wilson_interval(0, 10) == (0.0, pytest.approx(0.38416 / 1.38416))  # 0.27754
    assert wilson_interval(10, 10) == (pytest.approx(1 / 1.38416), 1.0)  # 0.72246
    lo, hi = wilson_interval(5, 10)
    half = 1.96 * math.sqrt(0.025 + 3.8416 / 400) / 1.38416  # 0.26341
    assert (lo, hi) == (pytest.approx(0.5 - half), pytest.approx(0.5 + half))
    assert (round(lo, 4), round(hi, 4)) == (0.2366, 0.7634)


def test_wilson_edges():
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(1, 1)
    assert hi == 1.0 and 0 < lo < 1
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_mean_interval_of_zero_one_scores_is_wilson():
    assert mean_interval([1.0] * 5 + [0.0] * 5) == pytest.approx(wilson_interval(5, 10))


def test_mean_interval_n1_and_all_equal_values_are_not_degenerate():
    lo, hi = mean_interval([0.4])
    assert 0.0 < lo < 0.4 < hi < 1.0
    lo, hi = mean_interval([1.0] * 500)
    assert hi == 1.0 and lo == pytest.approx(500 / (500 + 1.96**2))
    lo, hi = mean_interval([0.7] * 50)
    assert lo < 0.7 < hi
    assert mean_interval([]) == (0.0, 1.0)
    with pytest.raises(ValueError):
        mean_interval([0.5, 1.5])


@given(st.lists(st.floats(0, 1), min_size=1, max_size=60))
def test_mean_interval_contains_the_mean_inside_the_unit_interval(xs):
    lo, hi = mean_interval(xs)
    assert 0.0 <= lo <= math.fsum(xs) / len(xs) <= hi <= 1.0


# ---- walkout results and estimates ----------------------------------------------------------


def test_walkout_result_round_trip_and_score():
    r = walkout("pos ◁ rot", 3, "partial", (2.0, 0.5), error=None)
    assert r.outcome is Outcome.PARTIAL and r.score == pytest.approx(0.75)
    assert WalkoutResult.from_dict(json.loads(json.dumps(r.to_dict()))) == r
    failed = walkout("pos ◁ rot", 4, "failed", (1.0, math.nan), error="solver diverged")
    d = failed.to_dict()
    assert d["phi_end"] is None and d["error"] == "solver diverged"
    back = WalkoutResult.from_dict(d)
    assert math.isnan(back.phi_end) and back.score == 0.0


def test_walkout_result_refuses_bad_data():
    good = walkout("pos ◁ rot", 0, "met").to_dict()
    with pytest.raises(EstimatesError, match="missing 'updates'"):
        WalkoutResult.from_dict({k: v for k, v in good.items() if k != "updates"})
    with pytest.raises(EstimatesError, match="outcome 'won' is unknown"):
        WalkoutResult.from_dict({**good, "outcome": "won"})
    with pytest.raises(EstimatesError, match="'index' must be an integer"):
        WalkoutResult.from_dict({**good, "index": 1.5})
    with pytest.raises(EstimatesError, match="'updates' has a bad value 'many'"):
        WalkoutResult("pos ◁ rot", 0, 1, "met", 1.0, 0.0, "many", 0.1)


def test_walkout_result_takes_numpy_scalars():
    np = pytest.importorskip("numpy")
    r = WalkoutResult("pos ◁ rot", np.int64(2), np.uint64(9), "met", np.float64(1), 0, 7, 0.1)
    assert type(r.index) is int and type(r.phi_start) is float
    assert json.loads(json.dumps(r.to_dict()))["seed"] == 9


def test_estimate_from_results():
    comp = Composition(("rot", "pos"))
    rs = results(comp.label, met=6, bad=2, partial=[0.5], failed=1)
    e = Estimate.from_results(comp, rs)
    assert (e.label, e.priority, e.n) == ("pos ◁ rot", ("rot", "pos"), 10)
    assert (e.met, e.bad_progress, e.partial, e.failed) == (6, 2, 1, 1)
    assert e.p_hat == pytest.approx(0.65)
    assert e.ci95 == pytest.approx(mean_interval(r.score for r in rs))
    assert e.met_ci95 == wilson_interval(6, 10)
    assert e.mean_updates == 100 and e.seconds == pytest.approx(0.1)
    assert Estimate.from_results("pos ◁ rot", rs) == e


def test_estimate_refuses_other_compositions_duplicates_and_nothing():
    rs = results("pos ◁ rot", met=2)
    with pytest.raises(EstimatesError, match="'pos ◁ rot' is not 'rot ◁ pos'"):
        Estimate.from_results(Composition(("pos", "rot")), rs)
    with pytest.raises(EstimatesError, match="index 0 of 'pos ◁ rot' appears twice"):
        Estimate.from_results("pos ◁ rot", rs + rs[:1])
    with pytest.raises(EstimatesError, match="no walkouts"):
        Estimate.from_results("pos ◁ rot", [])


# ---- tables: best, ranked, summaries ---------------------------------------------------------


def test_best_and_ranked():
    t = table()
    assert t.best().label == "pos ◁ rot"  # 7.5/10 beats 6/10
    assert t.best("insert") is t.best()
    assert [e.label for e in t.ranked()] == ["pos ◁ rot", "rot ◁ pos"]
    with pytest.raises(EstimatesError, match="for 'insert', not 'screw'"):
        t.best("screw")


def test_best_breaks_ties_by_met_fraction_then_label():
    # equal p_hat 0.6: 6 met of 10, versus 4 met + 4 partial halves
    t = table(
        {"pos ◁ rot": {"met": 4, "partial": [0.5] * 4, "bad": 2}, "rot ◁ pos": {"met": 6, "bad": 4}}
    )
    assert t.estimates[0].p_hat == t.estimates[1].p_hat
    assert t.best().label == "rot ◁ pos"
    t = table({"pos ◁ rot": {"met": 5, "bad": 5}, "rot ◁ pos": {"met": 5, "bad": 5}})
    assert t.best().label == "pos ◁ rot"  # by label


def test_best_is_precomputed():
    t = table()
    assert t.best() is t.ranked()[0] is t.best()  # a lookup; its speed is measured, not asserted


def test_summary_dict_shape():
    s = table().summary_dict()
    assert list(s)[:10] == [
        "action",
        "method",
        "fidelity",
        "steps",
        "seed",
        "walkouts_per_composition",
        "starts",
        "time_step",
        "seconds",
        "estimates",
    ]
    assert (s["action"], s["steps"], s["walkouts_per_composition"]) == ("insert", 300, 10)
    first = s["estimates"][0]
    assert first["label"] == "pos ◁ rot" and first["priority"] == ["rot", "pos"]
    for key in ("n", "p_hat", "ci95", "met", "met_ci95", "bad_progress", "partial", "mean_updates"):
        assert key in first
    for e in s["estimates"]:
        assert e["met"] + e["bad_progress"] + e["partial"] + e["failed"] == e["n"]
        assert len(e["ci95"]) == 2 and len(e["met_ci95"]) == 2
    json.dumps(s, allow_nan=False)


def test_format_table_is_sorted_and_shows_the_columns():
    text = format_table(table())
    lines = text.splitlines()
    assert "insert" in lines[0] and "T = 300" in lines[0]
    assert "P̂" in lines[1] and "95% interval" in lines[1]
    assert lines[2].startswith("pos ◁ rot") and lines[3].startswith("rot ◁ pos")
    assert "0.750" in lines[2] and lines[2].rstrip().endswith("10")


def test_table_from_results_needs_every_composition():
    with pytest.raises(EstimatesError, match="no walkouts"):
        table({"pos ◁ rot": {"met": 3}})
    with pytest.raises(EstimatesError, match="'screw ◁ pos' is not a composition of 'insert'"):
        table({"pos ◁ rot": {"met": 3}, "rot ◁ pos": {"met": 3}, "screw ◁ pos": {"met": 1}})


# ---- files ------------------------------------------------------------------------------------


def test_save_load_round_trip(tmp_path):
    t = dataclasses.replace(table(), time_step=0.05)
    path = t.save(tmp_path / "insert.json")
    again = EstimateTable.load(path, basis=default_basis(), action="insert")
    assert again == t and again.best() == t.best() and again.time_step == 0.05
    assert again.version == ccb.__version__ and again.basis_hash == default_basis().hash
    assert [p.name for p in tmp_path.iterdir()] == ["insert.json"]  # no temp file left


def test_load_refuses_a_missing_file(tmp_path):
    with pytest.raises(EstimatesError, match="does not exist"):
        EstimateTable.load(tmp_path / "none.json")


def test_load_refuses_a_truncated_file(tmp_path):
    path = table().save(tmp_path / "t.json")
    path.write_text(path.read_text()[:200])
    with pytest.raises(EstimatesError, match=r"is not valid JSON at line \d+.*truncated"):
        EstimateTable.load(path)


def edited(tmp_path, edit):
    data = json.loads(table().to_json())
    edit(data)
    path = tmp_path / "edited.json"
    path.write_text(json.dumps(data))
    return path


def of(data, label):
    return next(e for e in data["estimates"] if e["label"] == label)


def test_load_refuses_a_wrong_schema(tmp_path):
    path = edited(tmp_path, lambda d: d.pop("seed"))
    with pytest.raises(EstimatesError, match="missing 'seed' \\(wrong schema\\)"):
        EstimateTable.load(path)
    path = edited(tmp_path, lambda d: d["estimates"][0].update(colour="red"))
    with pytest.raises(EstimatesError, match="unknown key 'colour'"):
        EstimateTable.load(path)
    path.write_text("[1, 2]")
    with pytest.raises(EstimatesError, match="must be a JSON object"):
        EstimateTable.load(path)


def test_load_refuses_p_hat_out_of_range(tmp_path):
    path = edited(tmp_path, lambda d: of(d, "pos ◁ rot").update(p_hat=1.2))
    with pytest.raises(EstimatesError, match=r"p_hat of 'pos ◁ rot' = 1.2 is outside \[0, 1\]"):
        EstimateTable.load(path)


def test_load_refuses_an_interval_out_of_range(tmp_path):
    path = edited(tmp_path, lambda d: of(d, "rot ◁ pos").update(ci95=[-0.1, 0.9]))
    with pytest.raises(EstimatesError, match=r"ci95 of 'rot ◁ pos' = -0.1 is outside \[0, 1\]"):
        EstimateTable.load(path)
    path = edited(tmp_path, lambda d: of(d, "rot ◁ pos").update(met_ci95=[0.9, 0.95]))
    with pytest.raises(EstimatesError, match=r"met_ci95 of 'rot ◁ pos' .* does not contain 0.6"):
        EstimateTable.load(path)


def test_load_refuses_inconsistent_counts(tmp_path):
    path = edited(tmp_path, lambda d: of(d, "pos ◁ rot").update(met=8))
    with pytest.raises(EstimatesError, match=r"counts of 'pos ◁ rot' are inconsistent.*n = 10"):
        EstimateTable.load(path)
    path = edited(tmp_path, lambda d: of(d, "rot ◁ pos").update(p_hat=0.9, ci95=[0.5, 0.95]))
    with pytest.raises(EstimatesError, match="inconsistent with its counts"):
        EstimateTable.load(path)


def test_load_refuses_another_basis(tmp_path):
    path = table(basis_hash="0" * 64).save(tmp_path / "t.json")
    assert EstimateTable.load(path).basis_hash == "0" * 64  # without a basis: no check
    with pytest.raises(EstimatesError, match="made for another basis"):
        EstimateTable.load(path, basis=default_basis())


def test_load_refuses_another_version(tmp_path):
    major, minor, *_ = ccb.__version__.split(".")
    path = table(version=f"{major}.{int(minor) + 1}.0").save(tmp_path / "t.json")
    with pytest.raises(EstimatesError, match=r"written by ccb .*; this is ccb"):
        EstimateTable.load(path)
    patch = table(version=f"{major}.{minor}.99").save(tmp_path / "p.json")
    assert EstimateTable.load(patch).version.endswith(".99")  # same major.minor: read


def test_load_refuses_another_action(tmp_path):
    path = table().save(tmp_path / "t.json")
    with pytest.raises(EstimatesError, match="is for 'insert', not 'screw'"):
        EstimateTable.load(path, action="screw")


def test_load_refuses_a_table_missing_a_composition(tmp_path):
    t = table()
    only = tuple(e for e in t.estimates if e.label == "pos ◁ rot")
    path = EstimateTable(**{**t.to_dict(), "estimates": only}).save(tmp_path / "t.json")
    with pytest.raises(EstimatesError, match="lacks 'rot ◁ pos'"):
        EstimateTable.load(path, basis=default_basis(), action="insert")


def test_table_refuses_duplicate_compositions():
    t = table()
    with pytest.raises(EstimatesError, match="repeats composition"):
        EstimateTable(**{**t.to_dict(), "estimates": t.estimates * 2})


def test_failed_save_leaves_the_previous_file_intact(tmp_path, monkeypatch):
    path = tmp_path / "insert.json"
    good = table().save(path).read_text()

    def refuse(*args):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", refuse)
    with pytest.raises(EstimatesError, match="cannot write estimates .*No space left"):
        table(seed=7).save(path)
    assert path.read_text() == good
    assert [p.name for p in tmp_path.iterdir()] == ["insert.json"]  # temp file removed


# ---- checkpoints and seeds ------------------------------------------------------------------


def test_walkout_seed_is_stable_distinct_and_63_bit():
    a = walkout_seed(0, "pos ◁ rot", 5)
    assert a == walkout_seed(0, "pos ◁ rot", 5)
    others = {
        walkout_seed(1, "pos ◁ rot", 5),
        walkout_seed(0, "rot ◁ pos", 5),
        walkout_seed(0, "pos ◁ rot", 6),
    }
    assert a not in others and len(others) == 3
    seeds = [walkout_seed(s, c.label, i) for s in range(3) for c in INSERT for i in range(50)]
    assert len(set(seeds)) == len(seeds)
    assert all(isinstance(x, int) and 0 <= x < 2**63 for x in seeds)


def test_a_table_without_a_time_step_loads_as_not_recorded(tmp_path):
    data = table().to_dict()
    del data["time_step"]
    path = tmp_path / "insert.json"
    path.write_text(json.dumps(data))
    assert EstimateTable.load(path, basis=default_basis(), action="insert").time_step is None
