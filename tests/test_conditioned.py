"""ccb.conditioned: state features, walkout records on disk, the state-conditioned kNN
estimator of P̂(s'|s, a) and calibration. No Drake: synthetic walkouts with a known P̂."""

from __future__ import annotations

import pickle
import zipfile

import numpy as np
import pytest

from ccb.conditioned import ConditionedEstimator, Records, calibration, state_features
from ccb.errors import EstimatesError

META = {"action": "insert", "seed": 7, "robot": "baxter/right", "steps": 300}


def limits(n: int) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits [rad] of unequal ranges, so that scaling matters."""
    lo = -np.linspace(0.5, 3.0, n)
    return lo, lo + np.linspace(1.0, 6.0, n)


def sample(n: int, m: int, p_true, seed: int, labels=("a",)):
    """m walkouts per label from states uniform within the limits; outcome Bernoulli(p_true
    (u0, label)) with u0 the first joint's start scaled to [0, 1]; the score is the outcome."""
    rng = np.random.default_rng(seed)
    lo, hi = limits(n)
    rows, truth = [], []
    for label in labels:
        qs, qg = rng.uniform(lo, hi, (m, n)), rng.uniform(lo, hi, (m, n))
        p = p_true((qs[:, 0] - lo[0]) / (hi[0] - lo[0]), label)
        met = rng.random(m) < p
        rows += [(label, qs[i], qg[i], float(met[i]), bool(met[i])) for i in range(m)]
        truth.append(p)
    return Records.from_rows(rows, list(labels), lo, hi, META), np.concatenate(truth)


def logistic(u, label=None, slope=4.0):
    return 1.0 / (1.0 + np.exp(-slope * (u - 0.5)))


# ---- features ----------------------------------------------------------------------------


def test_features_scale_each_joint_range_to_the_unit_interval():
    lo, hi = limits(7)
    x = state_features(lo, hi, lo, hi)
    assert x.shape == (14,)
    np.testing.assert_allclose(x, np.r_[np.zeros(7), np.ones(7)])
    mid = state_features((lo + hi) / 2, lo + 0.25 * (hi - lo), lo, hi)
    np.testing.assert_allclose(mid, np.r_[np.full(7, 0.5), np.full(7, 0.25)])
    rng = np.random.default_rng(0)
    qs, qg = rng.uniform(lo, hi, (5, 7)), rng.uniform(lo, hi, (5, 7))
    batch = state_features(qs, qg, lo, hi)
    assert batch.shape == (5, 14) and ((0 <= batch) & (batch <= 1)).all()
    np.testing.assert_allclose(batch[3], state_features(qs[3], qg[3], lo, hi))


@pytest.mark.parametrize(
    "q_start, q_goal, q_lo, q_hi",
    [
        (np.zeros(7), np.zeros(6), -np.ones(7), np.ones(7)),  # unequal states
        (np.zeros(6), np.zeros(6), -np.ones(7), np.ones(7)),  # wrong n
        (np.zeros((2, 2, 7)), np.zeros((2, 2, 7)), -np.ones(7), np.ones(7)),  # 3-d
        (np.r_[np.nan, np.zeros(6)], np.zeros(7), -np.ones(7), np.ones(7)),
        (np.zeros(7), np.r_[np.inf, np.zeros(6)], -np.ones(7), np.ones(7)),
        (np.zeros(7), np.zeros(7), np.ones(7), -np.ones(7)),  # q_lo > q_hi
        (np.zeros(7), np.zeros(7), np.zeros(7), np.r_[0.0, np.ones(6)]),  # an empty range
        (np.zeros(7), np.zeros(7), -np.ones(7), np.ones(6)),
        ([[0.0, 1.0], [0.0]], np.zeros(2), -np.ones(2), np.ones(2)),  # ragged
        ("abc", np.zeros(2), -np.ones(2), np.ones(2)),
    ],
)
def test_features_refuse_bad_states_and_limits(q_start, q_goal, q_lo, q_hi):
    with pytest.raises(EstimatesError):
        state_features(q_start, q_goal, q_lo, q_hi)


# ---- records on disk ---------------------------------------------------------------------


def test_records_round_trip_through_a_file(tmp_path):
    records, _ = sample(7, 30, logistic, seed=1, labels=("rot ◁ pos", "escape → rot ◁ pos"))
    path = records.save(tmp_path / "sub" / "insert.npz")
    back = Records.load(path)
    assert back.labels == ("rot ◁ pos", "escape → rot ◁ pos") and back.meta == META
    for key in ("entry", "q_start", "q_goal", "score", "met", "q_lo", "q_hi"):
        a, b = getattr(records, key), getattr(back, key)
        assert a.dtype == b.dtype and np.array_equal(a, b), key
    assert back.q_start.dtype == np.float32 and len(back) == 60
    assert list(back.rows_of("escape → rot ◁ pos")) == list(range(30, 60))
    sub = back.subset(["escape → rot ◁ pos"])
    assert sub.labels == ("escape → rot ◁ pos",) and len(sub) == 30
    assert np.array_equal(sub.q_goal, back.q_goal[30:])
    assert not records.q_start.flags.writeable  # frozen all the way down


def test_q_in_records_is_within_float32_of_the_rows():
    lo, hi = limits(3)
    q = np.array([0.123456789012345, -0.3, 1.0])
    r = Records.from_rows([("a", q, q, 1.0, True)], ["a"], lo, hi, META)
    np.testing.assert_allclose(r.q_start[0], q, rtol=1e-7, atol=1e-7)


def _write_npz(path, **arrays):
    with open(path, "wb") as f:
        np.savez(f, **arrays)
    return path


def test_a_bad_records_file_is_one_error_naming_it(tmp_path):
    records, _ = sample(3, 20, logistic, seed=2)
    good = records.save(tmp_path / "good.npz")
    data = good.read_bytes()
    cases = {"missing.npz": None, "garbage.npz": b"not an npz at all\n" * 50}
    cases["truncated.npz"] = data[: len(data) // 2]
    cases["empty.npz"] = b""
    for name, content in cases.items():
        if content is not None:
            (tmp_path / name).write_bytes(content)
    _write_npz(tmp_path / "foreign.npz", x=np.zeros(3), y=np.ones(2))
    with np.load(good) as npz:
        arrays = {k: npz[k] for k in npz.files}
    _write_npz(tmp_path / "f64.npz", **{**arrays, "q_start": arrays["q_start"].astype(float)})
    _write_npz(tmp_path / "extra.npz", **arrays, more=np.zeros(1))
    _write_npz(tmp_path / "format.npz", **{**arrays, "format": np.array("other/9")})
    _write_npz(tmp_path / "rows.npz", **{**arrays, "met": arrays["met"][:-1]})
    _write_npz(tmp_path / "meta.npz", **{**arrays, "meta": np.array("{not json")})
    _write_npz(tmp_path / "score.npz", **{**arrays, "score": arrays["score"] + 2.0})
    names = [*cases, "foreign.npz", "f64.npz", "extra.npz", "format.npz", "rows.npz"]
    for name in [*names, "meta.npz", "score.npz"]:
        with pytest.raises(EstimatesError) as e:
            Records.load(tmp_path / name)
        message = str(e.value)
        assert str(tmp_path / name) in message and "\n" not in message, name
    with pytest.raises(EstimatesError, match="is a path"):
        Records.load(None)
    with pytest.raises(EstimatesError, match="cannot be read"):
        Records.load(tmp_path)  # a directory


def test_every_truncation_or_flipped_byte_of_a_records_file_is_an_error_or_the_file(tmp_path):
    records, _ = sample(2, 8, logistic, seed=3)
    data = records.save(tmp_path / "r.npz").read_bytes()
    rng = np.random.default_rng(0)
    bad = tmp_path / "bad.npz"
    for i in range(400):
        if i % 2:
            cut = data[: int(rng.integers(0, len(data)))]
        else:
            flip = bytearray(data)
            flip[int(rng.integers(0, len(data)))] ^= 0xFF
            cut = bytes(flip)
        bad.write_bytes(cut)
        try:
            back = Records.load(bad)
        except EstimatesError:
            continue
        assert back.labels == records.labels  # a flip in zip padding may change nothing


def test_a_records_file_that_would_inflate_past_the_limit_is_refused(tmp_path, monkeypatch):
    import ccb.conditioned as conditioned

    records, _ = sample(2, 200, logistic, seed=3)
    path = records.save(tmp_path / "r.npz")
    with zipfile.ZipFile(path) as z:
        unpacked = sum(i.file_size for i in z.infolist())
    monkeypatch.setattr(conditioned, "MAX_UNPACKED_BYTES", unpacked - 1)
    with pytest.raises(EstimatesError, match="inflate"):
        Records.load(path)


def test_records_refuse_bad_rows():
    lo, hi = limits(2)
    q = np.zeros(2)

    def make(*rows, meta=META, labels=("a",)):
        return Records.from_rows(list(rows), list(labels), lo, hi, meta)

    assert len(make(("a", q, q, 0.5, False), ("a", q, q, 1, True))) == 2
    bad = [
        [("b", q, q, 1.0, True)],  # unknown label
        [("a", q, np.zeros(3), 1.0, True)],
        [("a", q, np.r_[np.nan, 0.0], 1.0, True)],
        [("a", q, q, 1.5, True)],
        [("a", q, q, -0.1, False)],
        [("a", q, q, float("nan"), False)],
        [("a", q, q, 1.0, 1)],  # met is not a bool
        [("a", q, q, "x", True)],
        [("a", q, q, 1.0)],  # four fields
        ["a"],
    ]
    for rows in bad:
        with pytest.raises(EstimatesError, match="record row 0"):
            make(*rows)
    for meta in ({"action": "insert"}, {"seed": 1}, "insert", {"action": "x", "seed": np.nan}):
        with pytest.raises(EstimatesError, match="meta"):
            make(("a", q, q, 1.0, True), meta=meta)
    for labels in ((), ("a", "a"), ("a", "")):
        with pytest.raises(EstimatesError, match="labels"):
            make(labels=labels)


# ---- the estimator -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def known():
    """Fitted on 2000 walkouts of a known logistic P̂ of the start angle of a one-joint arm
    (2 features), with a disjoint 2000-state test set and its true P̂. Over 10 seeds its ECE
    was at most 0.029 and its mean |P̂ − P̂_true| at most 0.046; with two joints (4 features)
    0.056 and 0.063: kNN's neighbourhoods widen with the dimension (see the 14-d test)."""

    def p_true(u, label):
        return logistic(u, slope=6.0)

    train, _ = sample(1, 2000, p_true, seed=11)
    test, p_true = sample(1, 2000, p_true, seed=12)
    return ConditionedEstimator().fit(train), test, p_true


def test_the_estimator_is_calibrated_on_a_known_answer(known):
    est, test, p_true = known
    p = est.predict_batch("a", test.q_start, test.q_goal)
    cal = calibration(p, test.met)
    assert cal["ece"] < 0.05
    assert np.abs(p - p_true).mean() < 0.08
    assert np.corrcoef(p, p_true)[0, 1] > 0.9
    # the paper's averaged P̂ (one global mean) is calibrated on average but fails the
    # state-wise test, so these bounds do tell a conditioned estimator from a broken one
    flat = np.full_like(p, est.p_bar["a"])
    assert np.abs(flat - p_true).mean() > 0.2
    assert calibration(flat, test.met)["brier"] > cal["brier"] + 0.03
    assert est.k["a"] in (5, 10, 20, 40, 80) and 0 < est.loo_brier["a"] < 0.25


def test_in_fourteen_dimensions_the_estimator_still_ranks_states():
    """Baxter's n = 7: 14 features, of which one matters. kNN is weaker here (its
    neighbourhoods are wide), but P̂ still tracks the truth and beats the global mean."""
    train, _ = sample(7, 2000, logistic, seed=21)
    test, p_true = sample(7, 2000, logistic, seed=22)
    est = ConditionedEstimator().fit(train)
    p = est.predict_batch("a", test.q_start, test.q_goal)
    assert np.corrcoef(p, p_true)[0, 1] > 0.8
    flat_brier = calibration(np.full_like(p, est.p_bar["a"]), test.met)["brier"]
    assert calibration(p, test.met)["brier"] < flat_brier - 0.02


def test_one_state_and_a_batch_give_the_same_estimates(known):
    est, test, _ = known
    batch = est.predict_all_batch(test.q_start[:50], test.q_goal[:50])
    for i in range(50):
        one = est.predict_all(test.q_start[i], test.q_goal[i])
        assert one.keys() == batch.keys() == {"a"}
        assert abs(one["a"] - batch["a"][i]) < 1e-12
        assert one["a"] == est.predict("a", test.q_start[i], test.q_goal[i])
    assert isinstance(est.predict("a", test.q_start[0], test.q_goal[0]), float)


def test_entries_of_unequal_sizes_agree_between_one_state_and_a_batch():
    full, _ = sample(3, 300, two_sided, seed=41, labels=("left", "right"))
    keep = np.r_[0:300, 300:330]  # 'right' keeps 30 of its 300 rows
    cols = [getattr(full, key)[keep] for key in ("entry", "q_start", "q_goal", "score", "met")]
    records = Records(full.labels, *cols, full.q_lo, full.q_hi, full.meta)
    est = ConditionedEstimator().fit(records)
    assert est.n == {"left": 300, "right": 30} and est.k["right"] <= 29
    test, _ = sample(3, 40, logistic, seed=42)
    batch = est.predict_all_batch(test.q_start, test.q_goal)
    assert np.ptp(batch["left"]) > 0.3  # states differ: a comparison that can fail
    for i in range(40):
        for label, p in est.predict_all(test.q_start[i], test.q_goal[i]).items():
            assert abs(p - batch[label][i]) < 1e-12


def two_sided(u, label):
    """Entry 'left' succeeds mostly for u < 0.5, 'right' for u > 0.5."""
    left = np.where(u < 0.5, 0.9, 0.2)
    return left if label == "left" else 1.1 - left


def test_select_picks_the_better_entry_on_each_side_of_the_space():
    train, _ = sample(7, 400, two_sided, seed=31, labels=("left", "right"))
    est = ConditionedEstimator().fit(train)
    assert abs(est.p_bar["left"] - est.p_bar["right"]) < 0.1  # globally a coin toss
    lo, hi = limits(7)
    rng = np.random.default_rng(32)
    for side, (a, b) in (("left", (0.0, 0.3)), ("right", (0.7, 1.0))):
        for _ in range(20):
            qs, qg = rng.uniform(lo, hi), rng.uniform(lo, hi)
            qs[0] = lo[0] + rng.uniform(a, b) * (hi[0] - lo[0])
            label, p = est.select(qs, qg)
            assert label == side and p == est.predict(side, qs, qg)
            assert est.select(qs, qg, exclude=[side])[0] != side


def test_select_excludes_and_breaks_ties_by_global_mean_then_label():
    lo, hi = limits(2)
    x0, far = np.array([0.0, 0.0]), np.array([1.0, 1.0])
    rows = [("low", x0, x0, 1.0, True)] * 2 + [("low", far, far, 0.0, False)] * 2
    rows += [(lab, q, q, 1.0, True) for lab in ("zeta", "beta") for q in (x0, x0, far, far)]
    est = ConditionedEstimator().fit(
        Records.from_rows(rows, ["low", "zeta", "beta"], lo, hi, META), k=2, prior=0.0
    )
    assert est.predict_all(x0, x0) == {"low": 1.0, "zeta": 1.0, "beta": 1.0}  # a three-way tie
    assert est.p_bar == {"low": 0.5, "zeta": 1.0, "beta": 1.0}
    assert est.select(x0, x0) == ("beta", 1.0)  # the higher p̄, then the first label
    assert est.select(x0, x0, exclude=["beta"]) == ("zeta", 1.0)
    assert est.select(x0, x0, labels=["low", "zeta"], exclude=["zeta"]) == ("low", 1.0)
    with pytest.raises(EstimatesError, match="no entry is left"):
        est.select(x0, x0, exclude=["low", "zeta", "beta"])
    with pytest.raises(EstimatesError, match="'gamma'"):
        est.select(x0, x0, exclude=["gamma"])  # a typo never excludes silently


def test_leave_one_out_ties_go_to_the_larger_k():
    """All walkouts met: every k predicts 1 with Brier 0, so fit keeps the largest k the
    entry's rows allow (rows − 1), and an entry of one row gets k = 1."""
    lo, hi = limits(2)
    rng = np.random.default_rng(4)
    rows = [("many", q, q, 1.0, True) for q in rng.uniform(lo, hi, (100, 2))]
    rows += [("few", q, q, 1.0, True) for q in rng.uniform(lo, hi, (7, 2))]
    rows += [("one", lo, hi, 0.0, False)]
    records = Records.from_rows(rows, ["many", "few", "one"], lo, hi, META)
    est = ConditionedEstimator().fit(records)
    assert est.k == {"many": 80, "few": 6, "one": 1}
    assert est.loo_brier["many"] == 0.0 and est.loo_brier["one"] is None
    assert est.predict("one", lo, lo) == 0.0
    assert ConditionedEstimator().fit(records, k=500).k == {"many": 99, "few": 6, "one": 1}


def test_estimator_refuses_bad_queries(known):
    est, test, _ = known
    q = test.q_start[0]
    for call in (
        lambda: est.predict("nope", q, q),
        lambda: est.predict("a", np.r_[q, 0.0], np.r_[q, 0.0]),  # n + 1 joints
        lambda: est.predict("a", np.r_[np.nan, q[1:]], q),
        lambda: est.predict("a", test.q_start[:3], test.q_goal[:3]),  # a batch to predict
        lambda: est.predict_batch("a", q, q),  # one state to predict_batch
        lambda: est.predict_all(q, q, labels="a"),
        lambda: est.select(q, q, exclude="a"),
        lambda: est.select(q, q, exclude=3),
        lambda: ConditionedEstimator().predict("a", q, q),  # not fitted
        lambda: ConditionedEstimator().fit(test, k=0),
        lambda: ConditionedEstimator().fit(test, prior=float("nan")),
        lambda: ConditionedEstimator().fit("records"),
        lambda: ConditionedEstimator().fit(test.subset([])),
    ):
        with pytest.raises(EstimatesError):
            call()
    lo, hi = limits(2)
    empty = Records.from_rows([("a", lo, hi, 1.0, True)], ["a", "b"], lo, hi, META)
    with pytest.raises(EstimatesError, match="'b' has no walkout records"):
        ConditionedEstimator().fit(empty)


def test_a_pickled_estimator_predicts_the_same(known):
    est, test, _ = known
    est.predict_all(test.q_start[0], test.q_goal[0])  # build the caches before pickling
    blob = pickle.dumps(est)
    back = pickle.loads(blob)
    assert back._trees == {} and back._x2 is None  # rebuilt lazily, never sent
    assert back.k == est.k and back.summary() == est.summary()
    np.testing.assert_array_equal(
        back.predict_batch("a", test.q_start, test.q_goal),
        est.predict_batch("a", test.q_start, test.q_goal),
    )
    assert back.select(test.q_start[5], test.q_goal[5]) == est.select(
        test.q_start[5], test.q_goal[5]
    )


# ---- calibration -------------------------------------------------------------------------


def test_calibration_by_hand():
    cal = calibration([0.05, 0.95], [0, 1])
    assert cal["brier"] == pytest.approx(0.0025)
    assert cal["ece"] == pytest.approx(0.05)
    bins = cal["bins"]
    assert len(bins) == 10 and (bins[0]["lo"], bins[9]["hi"]) == (0.0, 1.0)
    assert bins[0] == {"lo": 0.0, "hi": 0.1, "n": 1, "mean_p": 0.05, "mean_y": 0.0}
    assert bins[9]["n"] == 1 and bins[9]["mean_y"] == 1.0
    assert all(b["n"] == 0 and b["mean_p"] is None for b in bins[1:9])
    # p = 1 goes in the last bin; mixed outcomes in one bin average out
    cal = calibration([1.0, 1.0, 0.3, 0.3], [True, False, 1, 0], bins=2)
    assert [b["n"] for b in cal["bins"]] == [2, 2]
    assert cal["ece"] == pytest.approx(0.5 * 0.2 + 0.5 * 0.5)
    assert cal["brier"] == pytest.approx((0 + 1 + 0.49 + 0.09) / 4)


@pytest.mark.parametrize(
    "p, y, bins",
    [([], [], 10), ([0.5], [1, 0], 10), ([1.2], [1], 10), ([np.nan], [1], 10),
     ([0.5], [0.5], 10), ([0.5], [2], 10), ([[0.5]], [[1]], 10), ([0.5], [1], 0),
     ([0.5], [1], True), (["x"], [1], 10)],
)  # fmt: skip
def test_calibration_refuses_bad_input(p, y, bins):
    with pytest.raises(EstimatesError):
        calibration(p, y, bins=bins)
