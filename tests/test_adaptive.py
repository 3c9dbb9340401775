"""Adaptive estimates: the stopping rule on synthetic bandits of known means (no Drake), the
table's record of it, and `ccb estimate --adaptive` on real kinematic walkouts: the same
table for any worker count and after a resume, and one-sentence refusals of bad flags."""

from __future__ import annotations

import json
import random
from pathlib import Path

import numpy as np
import pytest
from clitools import ccb, refused

from ccb.adaptive import CONFIDENT, MAX_WALKOUTS, Adaptive, Stop, bounds, next_round
from ccb.basis import default_basis
from ccb.errors import EstimatesError
from ccb.estimates import AdaptiveRecord, EstimateTable, WalkoutResult, format_table, walkout_seed
from ccb.stats import Outcome

TIMING = {"seconds", "wall_s"}


def untimed(data):
    if isinstance(data, dict):
        return {k: untimed(v) for k, v in data.items() if k not in TIMING}
    if isinstance(data, list):
        return [untimed(v) for v in data]
    return data


# ---- the rule, on synthetic bandits -----------------------------------------------------


def bandit(means, seed: int, settings: Adaptive) -> tuple[Stop, dict[str, int]]:
    """One run of the rule on Bernoulli arms of `means`, named a0, a1, ...: the stop and
    each arm's draws. An arm's draws are fixed in advance, as a walkout's score is."""
    rng = np.random.default_rng(seed)
    draws = {f"a{i}": (rng.random(settings.max_walkouts) < m).tolist() for i, m in enumerate(means)}
    have = dict.fromkeys(draws, 0)
    while not isinstance(
        more := next_round({a: draws[a][: have[a]] for a in draws}, settings), Stop
    ):
        assert more and all(k >= 1 for k in more.values())
        for a, k in more.items():
            have[a] += k
    assert all(settings.first <= n <= settings.max_walkouts for n in have.values())
    return more, have


def runs(means, settings: Adaptive, seeds: int):
    """(stops, draws, how many chose an arm that is not ε-best) over `seeds` runs."""
    out = [bandit(means, seed, settings) for seed in range(seeds)]
    worst = max(means) - settings.epsilon
    wrong = sum(means[int(stop.leader[1:])] < worst - 1e-12 for stop, _ in out)
    return [s for s, _ in out], [h for _, h in out], wrong


def test_the_rule_holds_its_error_rate_on_a_hard_bandit():
    settings = Adaptive(epsilon=0.03, confidence=0.95, max_walkouts=500, first=20, batch=50)
    stops, draws, wrong = runs((0.75, 0.72, 0.65, 0.6), settings, seeds=200)
    assert wrong / len(stops) <= 1 - settings.confidence
    assert all(sum(h.values()) <= 4 * 500 for h in draws)


def test_the_rule_holds_its_error_rate_when_it_stops_confident():
    # ε = 0.1: 0.7 is best, 0.55 and below are not ε-best; most runs stop confident, early.
    settings = Adaptive(epsilon=0.1, confidence=0.9, max_walkouts=2000, first=20, batch=40)
    stops, draws, wrong = runs((0.7, 0.55, 0.5, 0.45), settings, seeds=200)
    assert sum(s.reason == CONFIDENT for s in stops) >= 0.95 * len(stops)
    assert wrong / len(stops) <= 1 - settings.confidence
    assert np.mean([sum(h.values()) for h in draws]) < 0.25 * 4 * 2000


def test_an_easy_bandit_stops_early_and_right():
    settings = Adaptive(epsilon=0.03, confidence=0.95, max_walkouts=500)
    stops, draws, wrong = runs((0.9, 0.5), settings, seeds=50)
    assert wrong == 0 and all(s.reason == CONFIDENT and s.leader == "a0" for s in stops)
    assert max(sum(h.values()) for h in draws) < 0.5 * 2 * 500  # measured: about 160
    # of three, the clear loser is left out of the rounds: fewer walkouts than the others
    _, draws, _ = runs((0.9, 0.6, 0.3), settings, seeds=20)
    assert np.mean([h["a2"] for h in draws]) < np.mean([h["a1"] for h in draws])


def test_two_arms_equal_within_epsilon_are_either_accepted():
    settings = Adaptive(epsilon=0.03, confidence=0.95, max_walkouts=200, batch=30)
    stops, _, wrong = runs((0.75, 0.74, 0.5), settings, seeds=60)
    assert wrong == 0  # never the 0.5 arm
    assert {s.leader for s in stops} == {"a0", "a1"}  # either of the two, by their draws


def test_the_rule_is_a_function_of_the_scores_not_of_their_order_by_label():
    rng = random.Random(3)
    scores = {f"c{i}": [rng.random() for _ in range(40)] for i in range(4)}
    settings = Adaptive(first=20, batch=20, max_walkouts=100)
    shuffled = dict(sorted(scores.items(), key=lambda kv: rng.random()))
    assert next_round(scores, settings) == next_round(shuffled, settings)
    assert next_round(dict.fromkeys(scores, []), settings) == dict.fromkeys(sorted(scores), 20)


def test_a_single_composition_is_decided_after_the_first_round():
    stop = next_round({"pos ◁ rot": [1.0] * 20}, Adaptive())
    assert isinstance(stop, Stop) and (stop.reason, stop.leader) == (CONFIDENT, "pos ◁ rot")


def test_every_contender_at_the_cap_stops_at_max_walkouts():
    settings = Adaptive(first=20, batch=20, max_walkouts=20)
    stop = next_round({"a": [1.0, 0.0] * 10, "b": [0.0, 1.0] * 10}, settings)
    assert isinstance(stop, Stop) and stop.reason == MAX_WALKOUTS and stop.leader == "a"


def test_bounds_cover_the_mean_of_non_binary_scores():
    rng = np.random.default_rng(0)
    mean, delta, misses = 0.7 + 0.3 * 0.3, 0.2, 0  # 70 % met, the rest partial in [0.1, 0.5]
    for _ in range(1000):
        x = np.where(rng.random(40) < 0.7, 1.0, rng.uniform(0.1, 0.5, 40)).tolist()
        lo, hi = bounds(x, delta)
        assert 0.0 <= lo <= np.mean(x) <= hi <= 1.0
        misses += not lo <= mean <= hi
    assert misses / 1000 <= delta

    # a bound narrows with more scores, and a lower error rate widens it
    def width(n: int, delta: float) -> float:
        lo, hi = bounds([0.0, 1.0] * (n // 2), delta)
        return hi - lo

    assert width(200, 0.05) < width(20, 0.05) < width(20, 0.001)


@pytest.mark.parametrize(
    ("scores", "message"),
    [
        ({"a": [1.0] * 25, "b": [1.0] * 20}, "not a count the adaptive rule reaches"),
        ({"a": [1.5] * 20, "b": [1.0] * 20}, "must lie in"),
        ({"a": [1.0] * 20, "b": []}, "not a count"),
        ({}, "at least one composition"),
    ],
)
def test_the_rule_refuses_scores_it_did_not_ask_for(scores, message):
    with pytest.raises(EstimatesError, match=message):
        next_round(scores, Adaptive())


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"epsilon": 0.0}, "epsilon must be a number in"),
        ({"confidence": 1.0}, "confidence must be a number in"),
        ({"first": 1}, "first must be an integer"),
        ({"max_walkouts": 10}, "below the first round"),
        ({"batch": True}, "batch must be an integer"),
    ],
)
def test_bad_settings_are_refused(kwargs, message):
    with pytest.raises(EstimatesError, match=message):
        Adaptive(**kwargs).validate()


# ---- the table --------------------------------------------------------------------------


def walkouts(label: str, scores: list[int]) -> list[WalkoutResult]:
    return [
        WalkoutResult(
            label,
            i,
            walkout_seed(0, label, i),
            Outcome.MET if s else Outcome.BAD_PROGRESS,
            1.0,
            1.0 - s,
            10,
            0.01,
        )  # fmt: skip
        for i, s in enumerate(scores)
    ]


def adaptive_table(**record) -> EstimateTable:
    rs = walkouts("pos ◁ rot", [1] * 35 + [0] * 5) + walkouts("rot ◁ pos", [1] * 5 + [0] * 15)
    fields = dict(
        rule="lucb-kl-bernstein", epsilon=0.03, confidence=0.95, first=20, batch=20,
        max_walkouts=500, rounds=2, stopped=CONFIDENT, walkouts=60,
    )  # fmt: skip
    return EstimateTable.from_results(
        default_basis(), "insert", rs, method="walkout", fidelity="kinematic", steps=300, seed=0,
        adaptive=AdaptiveRecord(**{**fields, **record}),
    )  # fmt: skip


def test_an_adaptive_table_records_its_stop_and_round_trips(tmp_path):
    table = adaptive_table()
    assert [e.n for e in table.ranked()] == [40, 20] and table.walkouts_per_composition == 40
    loaded = EstimateTable.load(table.save(tmp_path / "t.json"), default_basis(), "insert")
    assert loaded == table and loaded.adaptive.stopped == CONFIDENT
    assert table.summary_dict()["adaptive"] == table.adaptive.to_dict()
    text = format_table(table)
    assert "stopped confident" in text and "60 walkouts of at most 1000" in text
    fixed = EstimateTable(**{**table.to_dict(), "estimates": table.estimates, "adaptive": None})
    assert "adaptive" not in fixed.to_dict() and fixed.summary_dict()["adaptive"] is None
    assert "adaptive" not in format_table(fixed)


@pytest.mark.parametrize(
    ("record", "message"),
    [
        ({"walkouts": 59}, "does not match"),
        ({"max_walkouts": 30}, "does not match"),
        ({"stopped": "bored"}, "adaptive stop"),
        ({"rule": "guess"}, "adaptive rule"),
    ],
)
def test_an_adaptive_record_that_disagrees_is_refused(record, message):
    with pytest.raises(EstimatesError, match=message):
        adaptive_table(**record)


def test_a_file_with_a_bad_adaptive_record_is_refused(tmp_path):
    data = adaptive_table().to_dict()
    data["adaptive"]["rounds"] = "two"
    (path := tmp_path / "t.json").write_text(json.dumps(data))
    with pytest.raises(EstimatesError, match="adaptive 'rounds' must be an integer"):
        EstimateTable.load(path)


# ---- real walkouts, through the command line --------------------------------------------

SMALL = [
    "estimate", "insert", "--adaptive", "--fidelity", "kinematic", "--max-walkouts", "40",
    "--first", "10", "--batch", "10", "--seed", "0", "--quiet",
]  # fmt: skip


def estimate(tmp: Path, *extra: str) -> tuple[dict, str]:
    out = ccb(*SMALL, *extra, "--json", str(tmp / "summary.json"), cwd=tmp, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads((tmp / "summary.json").read_text()), out.stdout


@pytest.fixture(scope="module")
def two_workers(tmp_path_factory) -> tuple[dict, Path]:
    """An uninterrupted adaptive run on 2 workers: its summary and its table's path."""
    tmp = tmp_path_factory.mktemp("two")
    summary, _ = estimate(tmp, "--workers", "2", "--out", str(tmp / "t.json"))
    return summary, tmp / "t.json"


def test_an_adaptive_estimate_is_the_same_on_1_and_2_workers(tmp_path, two_workers):
    two, _ = two_workers
    one, stdout = estimate(tmp_path, "--workers", "1")
    assert untimed(one) == untimed(two)
    record = one["adaptive"]
    assert record["rounds"] >= 2 and record["walkouts"] == sum(e["n"] for e in one["estimates"])
    assert all(e["n"] in (10, 20, 30, 40) for e in one["estimates"])
    assert "adaptive (lucb-kl-bernstein): stopped" in stdout


def test_a_resumed_adaptive_estimate_gives_the_uninterrupted_table(tmp_path, two_workers):
    _, table = two_workers
    lines = Path(f"{table}.ckpt.jsonl").read_text().splitlines(keepends=True)
    assert len(lines) == 1 + json.loads(table.read_text())["adaptive"]["walkouts"]
    # What a kill in the second round leaves: the header, the first round's walkouts and a
    # few of the second's, the last one cut mid-line.
    kept = 1 + 2 * 10 + 3
    out = tmp_path / "t.json"
    Path(f"{out}.ckpt.jsonl").write_text("".join(lines[:kept]) + lines[kept][:30])
    resumed = ccb(*SMALL, "--workers", "2", "--out", str(out), "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert f"after the {kept - 1} the checkpoint held" in resumed.stdout
    assert untimed(json.loads(out.read_text())) == untimed(json.loads(table.read_text()))
    records = [json.loads(x) for x in Path(f"{out}.ckpt.jsonl").read_text().splitlines()[1:]]
    keys = [(r["composition_label"], r["index"]) for r in records]
    assert len(keys) == len(set(keys)) == len(lines) - 1  # every walkout once, none rerun


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--adaptive", "--method", "pointwise"], ["--adaptive", "--method walkout"]),
        (["--adaptive", "--method", "online"], ["--adaptive", "not online"]),
        (["--adaptive", "--walkouts", "10"], ["--max-walkouts", "--walkouts"]),
        (["--adaptive", "--epsilon", "0"], ["--epsilon", "(0, 1)"]),
        (["--adaptive", "--epsilon", "1.5"], ["--epsilon", "(0, 1)"]),
        (["--adaptive", "--confidence", "1"], ["--confidence", "(0, 1)"]),
        (["--adaptive", "--max-walkouts", "10"], ["--max-walkouts 10", "--first", "20"]),
        (["--adaptive", "--first", "30", "--max-walkouts", "25"], ["--max-walkouts 25", "30"]),
        (["--epsilon", "0.1"], ["--epsilon", "add --adaptive"]),
        (["--max-walkouts", "40"], ["--max-walkouts", "add --adaptive"]),
    ],
)
def test_bad_adaptive_flags_are_one_sentence(args, words):
    refused(ccb("estimate", "insert", "--fidelity", "kinematic", *args), *words)


def test_a_clear_decision_stops_before_the_cap_on_real_walkouts(tmp_path):
    summary, stdout = estimate(tmp_path, "--epsilon", "0.4", "--confidence", "0.6")
    record = summary["adaptive"]
    assert (record["stopped"], record["rounds"]) == ("confident", 1)
    assert record["walkouts"] == 20 < 2 * 40 and [e["n"] for e in summary["estimates"]] == [10, 10]
    assert "stopped confident" in stdout and "20 walkouts of at most 80" in stdout
