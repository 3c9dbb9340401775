"""P̂(s'|s, a) conditioned on the state, learnt from walkout records (no Drake).

A state is (q_start, q_goal), the arm's joint angles [rad] at the start and at the goal. Its
features (:func:`state_features`) are both scaled to [0, 1] by the joint range. For each
entry of an action's space (a composition or a recovery chain label), the
:class:`ConditionedEstimator` averages the Eq. 1 scores of the k nearest walkouts, weighted by
a Gaussian kernel, and shrinks the average towards the entry's global mean p̄ (the paper's
averaged P̂) with the weight of `prior` walkouts; k and the prior are chosen per entry by
the leave-one-out Brier score, so an entry whose outcomes the state barely predicts keeps
near its global P̂ (a large prior). The bandwidth adapts to the k-th neighbour, so every
weight is in [e^−½, 1] wherever the state lies: far from the data the prior does not grow.
:func:`calibration` measures how well predictions match outcomes (`Records` keeps the
walkouts, as one compact .npz file).
"""

from __future__ import annotations

import io
import json
import os
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ccb.errors import EstimatesError
from ccb.io import read_bounded

FORMAT = "ccb-records/1"
MAX_RECORDS_BYTES = 64 << 20  # [bytes] on disk; 500 walkouts × 12 entries is about 0.5 MB
MAX_UNPACKED_BYTES = 512 << 20  # [bytes] the arrays a records file may inflate to
K_GRID = (5, 10, 20, 40, 80)  # neighbour counts `fit` chooses from by leave-one-out Brier
PRIOR_GRID = (1.0, 5.0, 20.0, 50.0)  # prior weights [walkouts] it chooses from with k
_FAR = 1e6  # a padding row's features: farther than any real row (those are ~[0, 1])
_SPEC = {  # array in the .npz → (dtype, or "U" for text; ndim)
    "format": ("U", 0), "labels": ("U", 1), "entry": ("int64", 1), "q_start": ("float32", 2),
    "q_goal": ("float32", 2), "score": ("float64", 1), "met": ("bool", 1),
    "q_lo": ("float64", 1), "q_hi": ("float64", 1), "meta": ("U", 0),
}  # fmt: skip


def state_features(q_start, q_goal, q_lo, q_hi) -> np.ndarray:
    """The features of a state: q_start and q_goal [rad], each mapped linearly to [0, 1] by
    the joint limits q_lo, q_hi [rad] (angles outside the limits map outside), concatenated.

    Scaling gives each joint's range the same weight in the kNN's Euclidean distance: radians
    would let a joint with a wide range dominate one with a narrow range. (n,) vectors give
    (2n,), (m, n) batches give (m, 2n); bad shapes or non-finite values raise EstimatesError.
    """
    lo, hi = _limits(q_lo, q_hi)
    return _scaled(*_states(q_start, q_goal, lo.size), lo, hi - lo)


def _scaled(qs: np.ndarray, qg: np.ndarray, lo: np.ndarray, span: np.ndarray) -> np.ndarray:
    return np.concatenate(((qs - lo) / span, (qg - lo) / span), axis=-1)


def _limits(q_lo, q_hi) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = _array(q_lo, "q_lo"), _array(q_hi, "q_hi")
    if lo.ndim != 1 or lo.size == 0 or lo.shape != hi.shape:
        raise EstimatesError(f"joint limits need two (n,) vectors, got {lo.shape}, {hi.shape}.")
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and (hi > lo).all()):
        raise EstimatesError("joint limits must be finite with q_lo < q_hi for every joint.")
    return lo, hi


def _states(q_start, q_goal, n: int, ndim: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    qs, qg = _array(q_start, "q_start"), _array(q_goal, "q_goal")
    if qs.shape != qg.shape or qs.ndim not in (1, 2) or qs.shape[-1] != n:
        raise EstimatesError(
            f"states need (n,) or (m, n) with n = {n}, got {qs.shape}, {qg.shape}."
        )
    if ndim is not None and qs.ndim != ndim:
        raise EstimatesError(f"{'one state' if ndim == 1 else 'a batch'} needs {ndim}-d arrays.")
    if not (np.isfinite(qs).all() and np.isfinite(qg).all()):
        raise EstimatesError("joint angles must be finite.")
    return qs, qg


def _array(value, what: str, dtype=np.float64) -> np.ndarray:
    try:
        return np.asarray(value, dtype=dtype)
    except (TypeError, ValueError):
        raise EstimatesError(f"{what} is not a numeric array.") from None


@dataclass(frozen=True, eq=False)
class Records:
    """The walkout records of one action's entries, one row a walkout: ``entry`` (m,) indexes
    ``labels``; ``q_start``, ``q_goal`` (m, n) [rad], kept as float32; ``score`` (m,), the
    Eq. 1 score in [0, 1]; ``met`` (m,) bool; joint limits ``q_lo``, ``q_hi`` (n,) [rad];
    ``meta`` a JSON-able dict with at least 'action' and 'seed'. Validated at construction
    (EstimatesError); the arrays are read-only."""

    labels: tuple[str, ...]
    entry: np.ndarray
    q_start: np.ndarray
    q_goal: np.ndarray
    score: np.ndarray
    met: np.ndarray
    q_lo: np.ndarray
    q_hi: np.ndarray
    meta: dict

    def __post_init__(self) -> None:
        labels = tuple(self.labels) if isinstance(self.labels, list | tuple) else ()
        if not labels or not all(isinstance(x, str) and x for x in labels):
            raise EstimatesError("records need a non-empty sequence of non-empty labels.")
        if len(set(labels)) != len(labels):
            raise EstimatesError("records labels must be distinct.")
        lo, hi = _limits(self.q_lo, self.q_hi)
        entry, met = np.asarray(self.entry), np.asarray(self.met)
        m = entry.size
        if entry.shape != (m,) or (m and entry.dtype.kind not in "iu"):
            raise EstimatesError("records entry must be an (m,) integer array.")
        if not ((0 <= entry) & (entry < len(labels))).all():
            raise EstimatesError("records entry must index into labels.")
        qs, qg = _states(self.q_start, self.q_goal, lo.size)
        if qs.shape != (m, lo.size):
            raise EstimatesError(f"records q_start and q_goal must be ({m}, {lo.size}).")
        score = _array(self.score, "records score")
        if score.shape != (m,) or not ((score >= 0.0) & (score <= 1.0)).all():
            raise EstimatesError("records score must be (m,) values in [0, 1].")
        if met.shape != (m,) or met.dtype != bool:
            raise EstimatesError("records met must be an (m,) bool array.")
        if not isinstance(self.meta, dict) or not {"action", "seed"} <= self.meta.keys():
            raise EstimatesError("records meta must be a dict with 'action' and 'seed'.")
        try:
            meta = json.loads(json.dumps(self.meta, allow_nan=False))
        except (TypeError, ValueError, RecursionError):
            raise EstimatesError("records meta must be JSON data (no NaN).") from None
        arrays = {"entry": entry.astype(np.int64), "q_start": qs.astype(np.float32),
                  "q_goal": qg.astype(np.float32), "score": score.copy(), "met": met.copy(),
                  "q_lo": lo.copy(), "q_hi": hi.copy()}  # fmt: skip
        for key, value in arrays.items():
            value.flags.writeable = False  # frozen: a caller's later edit cannot reach in
            object.__setattr__(self, key, value)
        object.__setattr__(self, "labels", labels)
        object.__setattr__(self, "meta", meta)

    @classmethod
    def from_rows(cls, rows, labels, q_lo, q_hi, meta: dict) -> Records:
        """Records from (label, q_start, q_goal, score, met) tuples; EstimatesError on a bad row."""
        index = {x: i for i, x in enumerate(labels)} if isinstance(labels, list | tuple) else {}
        n, cols = _limits(q_lo, q_hi)[0].size, []
        for r, row in enumerate(rows):
            if not isinstance(row, tuple | list) or len(row) != 5:
                raise EstimatesError(f"record row {r} is not (label, q_start, q_goal, score, met).")
            label, qs, qg, score, met = row
            if not isinstance(label, str) or label not in index:
                raise EstimatesError(f"record row {r} has an unknown label {label!r}.")
            if isinstance(score, bool) or not isinstance(score, int | float | np.number):
                raise EstimatesError(f"record row {r}: score {score!r} is not a number.")
            if not 0.0 <= score <= 1.0 or not isinstance(met, bool | np.bool_):
                raise EstimatesError(f"record row {r} needs a score in [0, 1] and a bool met.")
            try:
                cols.append((index[label], *_states(qs, qg, n, ndim=1), float(score), met))
            except EstimatesError as e:
                raise EstimatesError(f"record row {r}: {e}") from None
        e, qs, qg, s, met = zip(*cols, strict=True) if cols else ((),) * 5
        qs, qg = (np.array(q, np.float32).reshape(len(e), n) for q in (qs, qg))
        return cls(tuple(labels), np.array(e, np.int64), qs, qg, np.array(s, float),
                   np.array(met, bool), q_lo, q_hi, meta)  # fmt: skip

    def __len__(self) -> int:
        """The number of rows (walkouts)."""
        return int(self.entry.size)

    def rows_of(self, label: str) -> np.ndarray:
        """The row indices of `label`'s walkouts, ascending; EstimatesError if it is unknown."""
        if label not in self.labels:
            raise EstimatesError(f"no entry {label!r} in these records.")
        return np.flatnonzero(self.entry == self.labels.index(label))

    def subset(self, labels) -> Records:
        """The records of `labels` only (in that order), same limits and meta."""
        rows = [self.rows_of(x) for x in labels]
        take = np.concatenate(rows) if rows else np.zeros(0, int)
        entry = np.repeat(np.arange(len(rows)), [r.size for r in rows])
        return Records(tuple(labels), entry, self.q_start[take], self.q_goal[take],
                       self.score[take], self.met[take], self.q_lo, self.q_hi,
                       self.meta)  # fmt: skip

    def save(self, path: str | Path) -> Path:
        """Write a compressed .npz atomically (a temp file beside `path`, then renamed)."""
        buf = io.BytesIO()
        arrays = {key: getattr(self, key) for key in _SPEC if hasattr(self, key)}
        arrays.update(format=np.array(FORMAT), labels=np.array(self.labels, dtype=str),
                      meta=np.array(json.dumps(self.meta)))  # fmt: skip
        np.savez_compressed(buf, **arrays)
        try:
            _write_atomic(Path(path), buf.getvalue())
        except OSError as e:
            raise EstimatesError(
                f"records file {path} cannot be written: {e.strerror or e}."
            ) from None
        return Path(path)

    @classmethod
    def load(cls, path: str | Path) -> Records:
        """Read a file `save` wrote; EstimatesError naming the file if it is missing, larger
        than MAX_RECORDS_BYTES, not an .npz, truncated, or holds other arrays or dtypes."""

        def bad(why: str) -> EstimatesError:
            return EstimatesError(f"records file {path} {why}.")

        if not isinstance(path, str | os.PathLike):
            raise EstimatesError(f"a records file is a path, not {path!r}.")
        try:
            data = read_bounded(path, MAX_RECORDS_BYTES)
        except FileNotFoundError:
            raise bad("does not exist") from None
        except OSError as e:
            raise bad(f"cannot be read: {e.strerror or e}") from None
        try:
            with zipfile.ZipFile(io.BytesIO(data)) as z:
                names = sorted(i.filename for i in z.infolist())
                if sum(i.file_size for i in z.infolist()) > MAX_UNPACKED_BYTES:
                    raise bad("would inflate past its size limit")
            if names != sorted(f"{key}.npy" for key in _SPEC):
                raise bad("is not a ccb records file (other arrays)")
            with np.load(io.BytesIO(data), allow_pickle=False) as npz:
                arrays = {key: npz[key] for key in _SPEC}
        except EstimatesError:
            raise
        except Exception:  # hostile bytes reach zipfile, zlib, lzma and numpy's header parser
            raise bad("is not a readable .npz (truncated or corrupt)") from None
        for key, (dtype, ndim) in _SPEC.items():
            a = arrays[key]
            if a.ndim != ndim or (a.dtype.kind != "U" if dtype == "U" else a.dtype != dtype):
                raise bad(f"has a bad '{key}' array ({a.dtype}, {a.ndim}-d)")
        if str(arrays["format"]) != FORMAT:
            raise bad(f"is of format {str(arrays['format'])!r}, not {FORMAT!r}")
        try:
            meta = json.loads(str(arrays["meta"]))
            return cls(tuple(str(x) for x in arrays["labels"]), arrays["entry"],
                       arrays["q_start"], arrays["q_goal"], arrays["score"], arrays["met"],
                       arrays["q_lo"], arrays["q_hi"], meta)  # fmt: skip
        except (EstimatesError, ValueError) as e:
            raise bad(f"is inconsistent: {e}") from None


def _write_atomic(path: Path, data: bytes) -> None:
    """`data` to `path` through a temp file beside it, fsynced and renamed over it (ccb.io
    has this for text only)."""
    target = Path(os.path.realpath(path))
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


class ConditionedEstimator:
    """P̂(s'|s, a) per entry as a function of the state, by kernel-weighted kNN.

    For entry e and features x, over the k nearest training rows of e (distances d_i, Eq. 1
    scores s_i): P̂(x) = (Σ w_i s_i + m0 p̄_e) / (Σ w_i + m0), with w_i = exp(−d_i² / 2h²),
    h = d_k the adaptive bandwidth (h = 0, all k at x: w_i = 1), p̄_e the entry's mean score
    and m0 = `prior` walkouts of weight. P̂ is in [0, 1]. After `fit`, ``k``, ``prior``,
    ``loo_brier`` (None for an entry of one row), ``p_bar`` and ``n`` map each label to its
    value.

    Batches query a kd-tree per entry. One state (`predict`, `predict_all`, `select`) takes
    one vectorised pass over every entry's rows at once instead, a few numpy calls in all
    rather than a tree query per entry: the same neighbours (up to exact distance ties) and
    the same P̂ to rounding. It pickles: the kd-trees are rebuilt lazily, never sent.
    """

    def __init__(self) -> None:
        self.labels: tuple[str, ...] = ()
        self.k: dict[str, int] = {}
        self.loo_brier: dict[str, float | None] = {}
        self.p_bar: dict[str, float] = {}
        self.n: dict[str, int] = {}
        self.prior: dict[str, float] = {}
        self._trees: dict[int, cKDTree] = {}
        self._x2: np.ndarray | None = None  # squared norms of the padded rows, made lazily

    def __getstate__(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k not in ("_trees", "_x2")}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state, _trees={}, _x2=None)

    def fit(self, records: Records, k: int | None = None, prior: float | None = None):
        """Learn from `records` (every label needs a row) and return self. `k` None chooses
        each entry's k from K_GRID (capped by its rows − 1), and `prior` None its prior
        from PRIOR_GRID, together, by the leave-one-out Brier score of P̂ against ``met``
        (ties to the larger k, then the larger prior: the smoother); a number fixes it."""
        if not isinstance(records, Records):
            raise EstimatesError(f"fit needs Records, not {type(records).__name__}.")
        if k is not None and (isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 1):
            raise EstimatesError(f"k must be a positive integer or None, not {k!r}.")
        if prior is not None and (
            isinstance(prior, bool) or not isinstance(prior, int | float) or not 0 <= prior < 1e9
        ):
            raise EstimatesError(f"prior must be a finite number >= 0 or None, not {prior!r}.")
        rows = [records.rows_of(label) for label in records.labels]
        if empty := [lab for lab, r in zip(records.labels, rows, strict=True) if not r.size]:
            raise EstimatesError(f"entry {empty[0]!r} has no walkout records to fit.")
        self.__init__()
        self.labels = records.labels
        priors = PRIOR_GRID if prior is None else (float(prior),)
        self._lo, self._span = records.q_lo, records.q_hi - records.q_lo
        x = _scaled(records.q_start.astype(float), records.q_goal.astype(float),
                    self._lo, self._span)  # fmt: skip
        # Padded stacks, (entries, most rows, 2n) and (entries, most rows): a padding row is
        # _FAR away, so it is never among an entry's k <= n nearest.
        self._x = np.full((len(rows), max(r.size for r in rows), x.shape[1]), _FAR)
        self._s = np.zeros(self._x.shape[:2])
        for i, (label, r) in enumerate(zip(records.labels, rows, strict=True)):
            self._x[i, : r.size], self._s[i, : r.size] = x[r], records.score[r]
            self.p_bar[label], self.n[label] = float(records.score[r].mean()), int(r.size)
            grid = sorted({min(g, max(r.size - 1, 1)) for g in ([k] if k else K_GRID)})
            choice = self._choose(i, grid, priors, records.met[r])
            self.k[label], self.prior[label], self.loo_brier[label] = choice
        self._k = np.array([self.k[lab] for lab in self.labels])
        self._p = np.array([self.p_bar[lab] for lab in self.labels])
        self._m0 = np.array([self.prior[lab] for lab in self.labels])
        return self

    def _choose(self, i: int, grid: list[int], priors, met: np.ndarray) -> tuple:
        """(k, prior, their leave-one-out Brier score) of the best pair in `grid` × `priors`
        for entry i, ties to the larger k, then the larger prior."""
        m = met.size
        if m < 2:
            return 1, priors[-1], None
        s = self._s[i, :m]
        d, idx = self._tree(i).query(self._x[i, :m], k=grid[-1] + 1)
        d, idx = d.reshape(m, -1), idx.reshape(m, -1)
        is_self = idx == np.arange(m)[:, None]
        p_bar = (s.sum() - s) / (m - 1)  # each row's p̄ without itself
        best = (grid[0], priors[0], np.inf)
        for k in grid:
            drop = is_self[:, : k + 1].copy()
            drop[~drop.any(axis=1), -1] = True  # self hidden among > k duplicates: drop one
            keep = ~drop
            dk, sk = d[:, : k + 1][keep].reshape(m, k), s[idx[:, : k + 1][keep].reshape(m, k)]
            for m0 in priors:
                brier = float(np.mean((_kernel_mean(dk**2, sk, p_bar, m0) - met) ** 2))
                if brier <= best[2]:
                    best = (k, m0, brier)
        return best

    def _tree(self, i: int) -> cKDTree:
        if i not in self._trees:
            self._trees[i] = cKDTree(self._x[i, : self.n[self.labels[i]]])
        return self._trees[i]

    def _features(self, q_start, q_goal, ndim: int) -> np.ndarray:
        if not self.labels:
            raise EstimatesError("the estimator is not fitted; call fit first.")
        qs, qg = _states(q_start, q_goal, self._lo.size, ndim)
        return _scaled(qs, qg, self._lo, self._span)

    def _labels(self, labels) -> tuple[str, ...]:
        if labels is None:
            return self.labels
        try:
            labels = None if isinstance(labels, str) else tuple(labels)
        except TypeError:
            labels = None
        if labels is None or not all(isinstance(x, str) for x in labels):
            raise EstimatesError("labels and exclude must be sequences of entry labels.")
        if unknown := [x for x in labels if x not in self.p_bar]:
            raise EstimatesError(f"no entry {unknown[0]!r} was fitted ({len(self.labels)} were).")
        return tuple(labels)

    def _batch(self, label: str, x: np.ndarray) -> np.ndarray:
        i, k = self.labels.index(label), self.k[label]
        d, idx = self._tree(i).query(x, k=k)
        d, idx = d.reshape(-1, k), idx.reshape(-1, k)
        return _kernel_mean(d**2, self._s[i][idx], self.p_bar[label], self.prior[label])

    def _one(self, x: np.ndarray) -> dict[str, float]:
        """Every entry's P̂ at the features x (2n,), by brute force over the padded stack
        (rows tied at the k-th distance all count)."""
        if self._x2 is None:
            self._x2 = np.square(self._x).sum(axis=2)
        d2 = np.maximum(self._x2 - 2.0 * (self._x @ x) + x @ x, 0.0)  # fewer passes than (x−X)²
        # h² = each entry's k-th smallest d²; its rows with d² <= h² are its k nearest.
        h2 = np.partition(d2, np.unique(self._k - 1), axis=1)[np.arange(self._k.size), self._k - 1]
        h2 = h2[:, None]
        near, w = d2 <= h2, np.zeros_like(d2)
        w[near] = np.exp(((-0.5 / np.where(h2 > 0.0, h2, 1.0)) * d2)[near])  # the few near only
        p = (np.sum(w * self._s, axis=1) + self._m0 * self._p) / (w.sum(axis=1) + self._m0)
        return dict(zip(self.labels, p.tolist(), strict=True))

    def predict(self, label: str, q_start, q_goal) -> float:
        """P̂ of entry `label` from one state ((n,) vectors [rad])."""
        return self.predict_all(q_start, q_goal, (label,))[label]

    def predict_batch(self, label: str, q_start, q_goal) -> np.ndarray:
        """P̂ of entry `label` for each of m states ((m, n) arrays [rad]): an (m,) array."""
        (label,) = self._labels((label,))
        return self._batch(label, self._features(q_start, q_goal, 2))

    def predict_all(self, q_start, q_goal, labels=None) -> dict[str, float]:
        """P̂ of each of `labels` (default: all fitted) from one state ((n,) vectors [rad])."""
        p = self._one(self._features(q_start, q_goal, 1))
        return {lab: p[lab] for lab in self._labels(labels)}

    def predict_all_batch(self, q_start, q_goal, labels=None) -> dict[str, np.ndarray]:
        """P̂ of each of `labels` for each of m states ((m, n) arrays): label → (m,) array."""
        x = self._features(q_start, q_goal, 2)
        return {lab: self._batch(lab, x) for lab in self._labels(labels)}

    def select(self, q_start, q_goal, labels=None, exclude=()) -> tuple[str, float]:
        """(label, P̂) of the entry with the highest P̂ from one state, among `labels`
        (default: all) less `exclude`; ties go to the higher p̄, then the first label in
        sorted order. EstimatesError if no entry is left."""
        excluded = set(self._labels(exclude))
        p = self.predict_all(
            q_start, q_goal, [x for x in self._labels(labels) if x not in excluded]
        )
        if not p:
            raise EstimatesError("no entry is left to select from after the exclusions.")
        best = min(p, key=lambda lab: (-p[lab], -self.p_bar[lab], lab))
        return best, p[best]

    def summary(self) -> dict:
        """JSON data: per label its rows n, chosen k and prior, leave-one-out Brier and p̄."""
        return {"entries": {
            lab: {"n": self.n[lab], "k": self.k[lab], "prior": self.prior[lab],
                  "loo_brier": self.loo_brier[lab],
                  "p_bar": self.p_bar[lab]} for lab in self.labels}}  # fmt: skip


def _kernel_mean(d2: np.ndarray, s: np.ndarray, p_bar, prior: float) -> np.ndarray:
    """Row-wise (Σ w s + prior p̄) / (Σ w + prior), w = exp(−d² / 2h²), from the squared
    distances d2 (m, k), ascending; h² = each row's last d2 (h = 0: every w = 1)."""
    h2 = d2[:, -1:]
    w = np.exp(-0.5 * d2 / np.where(h2 > 0.0, h2, 1.0))
    return (np.sum(w * s, axis=1) + prior * p_bar) / (np.sum(w, axis=1) + prior)


def calibration(p, y, bins: int = 10) -> dict:
    """How predictions p ∈ [0, 1] match outcomes y ∈ {0, 1}: ``brier`` = mean (p − y)²,
    ``ece`` = Σ_b (n_b / N) |mean p_b − mean y_b| over `bins` equal-width bins of [0, 1]
    (p = 1 in the last), and ``bins``: [{"lo", "hi", "n", "mean_p", "mean_y"}] (means None
    for an empty bin). JSON data; EstimatesError for empty, unequal or out-of-range input."""
    p, y = _array(p, "p"), _array(y, "y")
    if isinstance(bins, bool) or not isinstance(bins, int) or not 1 <= bins <= 1000:
        raise EstimatesError(f"bins must be an integer in [1, 1000], not {bins!r}.")
    if p.ndim != 1 or p.shape != y.shape or p.size == 0:
        raise EstimatesError(f"p and y must be equal non-empty vectors, got {p.shape}, {y.shape}.")
    if not ((p >= 0.0) & (p <= 1.0)).all() or not ((y == 0.0) | (y == 1.0)).all():
        raise EstimatesError("p must be in [0, 1] and y must be 0 or 1.")
    b = np.minimum((p * bins).astype(int), bins - 1)
    table, ece = [], 0.0
    for i in range(bins):
        mask = b == i
        n = int(mask.sum())
        mp, my = (float(p[mask].mean()), float(y[mask].mean())) if n else (None, None)
        ece += n / p.size * abs(mp - my) if n else 0.0
        table.append({"lo": i / bins, "hi": (i + 1) / bins, "n": n, "mean_p": mp, "mean_y": my})
    return {"brier": float(np.mean((p - y) ** 2)), "ece": float(ece), "bins": table}
