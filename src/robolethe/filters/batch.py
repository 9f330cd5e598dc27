"""Deciding a block of snapshots at once: the online filters for robot state, vectorised.

A robot commits its joints and pose a hundred times a second or more, and for a vector of
3–20 floats the frequency and similarity filters (Eq. 1) spend nearly all their time in the
interpreter, not in arithmetic: a few microseconds per snapshot, which at 200 Hz is most of
the online time of a whole episode (issue 15). :class:`BlockDecider` decides a block of such
snapshots with NumPy while giving every snapshot the verdicts the one-by-one chain gives:

- The chain stays sequential in meaning: whether x_j is kept depends on what was kept before
  it. So the block is decided in rounds: score every remaining snapshot against the current
  state (time since the last kept one; mean distance to the last ``n`` kept), keep the first
  that passes every filter, reject the ones before it, update the state, go on after it. A
  round costs a few array operations, and rounds are as many as the block keeps (robot state
  keeps a few percent).
- Each snapshot gets the decisions the chain records: a snapshot the frequency filter rejects
  has that one decision (the similarity filter did not run); one it lets through has both.
- Scores are the same numbers up to rounding: a NumPy sum of squares instead of
  :func:`math.dist` (within an ulp or two; a test compares kept sets and scores).

Only chains of at most one :class:`~robolethe.filters.frequency.FrequencyFilter` and one
:class:`~robolethe.filters.similarity.SimilarityFilter` whose compared fields form one small
float vector (at most :data:`~robolethe.filters.distance.SMALL` values) qualify;
:meth:`BlockDecider.for_chain` returns ``None`` for any other, and the block falls back to the
one-by-one chain if a snapshot does not fit (a field of another shape or type).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from robolethe.filters import distance as dist
from robolethe.filters.base import Decision
from robolethe.filters.frequency import FrequencyFilter, FrequencyState
from robolethe.filters.similarity import SimilarityFilter, SimilarityState

#: A block's verdicts: per snapshot, (kept, its decisions), in order.
Verdicts = list[tuple[bool, list[Decision]]]

_new = tuple.__new__  # Decision(...) without the NamedTuple's Python-level __new__


class BlockDecider:
    """Decides blocks of snapshots for one entity's chain (its filters and their states).

    Build it with :meth:`for_chain`; :meth:`decide` updates the same states the chain's
    one-by-one :meth:`~robolethe.filters.chain.FilterChain.decide` uses, so the two can be
    mixed freely.
    """

    def __init__(self, freq: tuple[FrequencyFilter, FrequencyState] | None,
                 sim: tuple[SimilarityFilter, SimilarityState] | None) -> None:
        self.freq = freq
        self.sim = sim

    @classmethod
    def for_chain(cls, pairs: Sequence[tuple[Any, Any]]) -> BlockDecider | None:
        """A decider for a chain's (filter, state) pairs, or ``None`` if it does not qualify."""
        freq = sim = None
        for f, state in pairs:
            if type(f) is FrequencyFilter and freq is None:
                freq = (f, state)
            elif type(f) is SimilarityFilter and sim is None:
                sim = (f, state)
            else:
                return None
        if freq is None and sim is None:
            return None
        return cls(freq, sim)

    def _matrix(self, fields: Sequence[dict[str, Any]]) -> np.ndarray | None:
        """The compared vectors as a float64 matrix, one row per snapshot, or ``None`` if a
        snapshot's compared fields are not one small float vector."""
        assert self.sim is not None
        f, state = self.sim
        if any(r.small is None for r in state.references):
            return None
        first = fields[0]
        names = f._names(state, first)
        if len(names) != 1:
            return None
        if f.fields is None:  # the names come from the keys: every snapshot must have the same
            keys = tuple(first)
            if any(tuple(snap) != keys for snap in fields):
                return None
        name = names[0]
        try:
            values = [snap[name] for snap in fields]
        except KeyError:
            return None
        v = values[0]
        nd = np.ndarray
        # exactly what Prepared.of compares as a small vector (the first decides the type;
        # a stacked block of one dtype and shape means every vector had it)
        if (type(v) is not nd or v.ndim != 1 or not (v.dtype is dist._F64 or v.dtype is dist._F32)
                or len(v) > dist.SMALL or not all(type(u) is nd for u in values)):
            return None
        try:
            x = np.array(values)
        except ValueError:  # vectors of different lengths
            return None
        if x.ndim != 2 or x.dtype != v.dtype:
            return None
        return x if x.dtype is dist._F64 else x.astype(np.float64)

    def decide(self, times: Sequence[int], fields: Sequence[dict[str, Any]],
               one: Callable[[int, dict[str, Any]], tuple[bool, list[Decision]]]
               ) -> Verdicts | None:
        """The verdicts for a block, updating the filters' states; ``None`` (nothing changed)
        if the block does not qualify, for the caller to decide it one by one. ``one`` is the
        chain's one-by-one decision, for a snapshot with nothing to compare with yet."""
        count = len(times)
        x = None
        if self.sim is not None:
            x = self._matrix(fields)
            if x is None:
                return None
        t = np.fromiter(times, dtype=np.int64, count=count)
        out: Verdicts = []
        j = 0
        while j < count:
            if self._empty():
                out.append(one(times[j], fields[j]))
                j += 1
                continue
            k, elapsed, let_through, novelty = self._round(t[j:], None if x is None else x[j:])
            self._emit(out, k, count - j, elapsed, let_through, novelty)
            if k < 0:  # nothing of the rest passes
                break
            j += k
            self._accept(int(times[j]), fields[j])
            j += 1
        return out

    # --- one round ------------------------------------------------------------------------

    def _empty(self) -> bool:
        """No state to compare with yet (the next snapshot is always kept)."""
        return ((self.freq is not None and self.freq[1].last_kept_ns is None)
                or (self.sim is not None and not self.sim[1].references))

    def _round(self, t: np.ndarray, x: np.ndarray | None
               ) -> tuple[int, np.ndarray | None, np.ndarray | None, np.ndarray | None]:
        """Against the current state, for the remaining snapshots: the offset of the first
        that every filter keeps (-1: none), the time since the last kept one, whether the
        frequency filter lets each through, and Eq. 1's novelty."""
        elapsed = let_through = novelty = None
        passed: np.ndarray | None = None
        if self.freq is not None:
            f, fstate = self.freq
            assert fstate.last_kept_ns is not None
            elapsed = t - fstate.last_kept_ns
            passed = let_through = elapsed >= f.delta_wait_ns
        if self.sim is not None:
            assert x is not None
            novelty = self._novelty(x)
            ok = novelty >= self.sim[0].d_min
            passed = ok if passed is None else passed & ok
        assert passed is not None
        first = int(np.argmax(passed)) if passed.any() else -1
        return first, elapsed, let_through, novelty

    def _novelty(self, x: np.ndarray) -> np.ndarray:
        """Eq. 1's right side for every row of ``x``: the mean distance to the references."""
        assert self.sim is not None
        f, state = self.sim
        refs = np.array([r.small for r in state.references], dtype=np.float64)
        diff = x[:, None, :] - refs[None, :, :]
        size = x.shape[1]
        out: np.ndarray
        if f.distance == "mae":
            out = np.abs(diff).sum(axis=2).sum(axis=1) / (len(refs) * size)
            return out
        d2 = np.square(diff).sum(axis=2)
        if f.distance == "mse":
            out = d2.sum(axis=1) / (len(refs) * size)
            return out
        xx = np.square(x).sum(axis=1)[:, None]
        yy = np.array([r.sq_norm for r in state.references])[None, :]
        cos = dist.cosine_distances((xx + yy - d2) / 2.0, xx, yy)
        out = np.clip(cos, 0.0, 2.0).sum(axis=1) / len(refs)
        return out

    def _emit(self, out: Verdicts, k: int, remaining: int, elapsed: np.ndarray | None,
              let_through: np.ndarray | None, novelty: np.ndarray | None) -> None:
        """Append the verdicts of the next ``k + 1`` snapshots (the last one kept), or of all
        ``remaining`` ones, rejected, when ``k`` is -1."""
        stop = remaining if k < 0 else k + 1
        rows: list[list[Decision]]
        if self.freq is not None:
            assert elapsed is not None and let_through is not None
            freq = self.freq[0]
            mech, wait_ms = freq.mechanism, freq.delta_wait_ms
            ok = let_through[:stop].tolist()
            rows = [[_new(Decision, (mech, o, ms, wait_ms))]
                    for o, ms in zip(ok, (elapsed[:stop] / 1e6).tolist(), strict=True)]
        else:
            ok = [True] * stop
            rows = [[] for _ in range(stop)]
        if self.sim is not None:
            assert novelty is not None
            sim = self.sim[0]
            mech, d_min = sim.mechanism, sim.d_min
            for row, o, score in zip(rows, ok, novelty[:stop].tolist(), strict=True):
                if o:  # the similarity filter runs where the frequency filter let x through
                    row.append(_new(Decision, (mech, d_min <= score, score, d_min)))
        out.extend([(False, row) for row in (rows[:-1] if k >= 0 else rows)])
        if k >= 0:
            out.append((True, rows[-1]))

    def _accept(self, time_ns: int, fields: dict[str, Any]) -> None:
        if self.freq is not None:
            self.freq[0].accept(self.freq[1], time_ns, fields)
        if self.sim is not None:
            self.sim[0].accept(self.sim[1], time_ns, fields)
