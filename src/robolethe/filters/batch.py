"""Deciding a block of snapshots at once: the online filters for robot state and cameras.

A robot commits its joints and pose a hundred times a second or more, and for a vector of
3–20 floats the frequency and similarity filters (Eq. 1) spend nearly all their time in the
interpreter, not in arithmetic: building a prepared snapshot, a decision per filter, the
chain's bookkeeping. A camera's frame costs one pass over it and its
references, plus the same bookkeeping. :class:`BlockDecider` decides a block of such
snapshots while giving every snapshot the verdicts, decisions and scores the one-by-one chain
gives, bit for bit (why, and the timings: docs/decisions/003_online_filters_in_c.md):

- Where the C extension is built, one call decides the whole block and builds its ledger
  decisions: ``_kernels.state_scan`` for small float vectors with MSE (Table I's robot-state
  rules; the code ``_kernels.small_mse`` runs for one vector, which the one-by-one path
  calls), ``_kernels.frame_scan`` for 8-bit frames with MSE, MAE or cosine where the vector
  kernels run (the exact sums ``mean_distance`` gets from the same kernels one by one, then
  the same double operations). Python only turns the kept snapshots into references.
- Otherwise (MAE or cosine on a small vector, or no extension), one loop over Python
  floats: the block's vectors are read with one NumPy call (``tolist``), each snapshot costs
  its ``n`` distances, Eq. 1's mean and its decisions, through
  :func:`~robolethe.filters.distance.small_mean_distance`, which the one-by-one
  :func:`~robolethe.filters.distance.mean_distance` runs too. Frames without the vector
  kernels are decided one by one (OpenCV).
- The chain stays sequential in meaning: whether x_j is kept depends on what was kept before
  it, so a kept snapshot updates the filters' states before the next is scored.
- Each snapshot gets the decisions the chain records: a snapshot the frequency filter rejects
  has that one decision (the similarity filter did not run); one it lets through has both.
- All hold the GIL throughout (no NumPy or OpenCV call per snapshot, which would release and
  win back the GIL from the busy background writer; see :mod:`robolethe.filters.distance`).

Only chains of at most one :class:`~robolethe.filters.frequency.FrequencyFilter` and one
:class:`~robolethe.filters.similarity.SimilarityFilter` comparing one field qualify;
:meth:`BlockDecider.for_chain` returns ``None`` for any other, and a block falls back to the
one-by-one chain where a snapshot does not fit (a field of another shape or type, several
compared fields, a frame that is not C-contiguous).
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

#: The distance kinds as the extension's scans number them.
_KINDS = {"mse": 0, "mae": 1, "cosine": 2}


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
        #: The filters as ``_kernels.state_scan`` and ``frame_scan`` read them, where the
        #: extension is built and holds the references (else ``None``: Python decides).
        self._spec: tuple[Any, ...] | None = None
        if dist.STATE_KERNELS is not None and (sim is None or sim[0].n <= dist.STATE_MAX_REFS):
            self._spec = (Decision, np.ndarray,
                          freq[0].mechanism if freq else None,
                          freq[0].delta_wait_ns if freq else 0,
                          freq[0].delta_wait_ms if freq else None,
                          sim[0].mechanism if sim else None,
                          sim[0].n if sim else 1,
                          sim[0].d_min if sim else None,
                          _KINDS[sim[0].distance] if sim else 0)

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

    def _values(self, fields: Sequence[dict[str, Any]]) -> list[Any] | None:
        """The compared field's value of every snapshot, or ``None`` if the block does not
        qualify: the filter compares several fields, the keys change within the block, or a
        snapshot lacks the field."""
        assert self.sim is not None
        f, state = self.sim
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
            return [snap[name] for snap in fields]
        except KeyError:
            return None

    @staticmethod
    def _matrix(values: list[Any]) -> np.ndarray | None:
        """The compared vectors as a float64 matrix, one row per snapshot, or ``None`` if
        they are not small float vectors of one dtype and length."""
        v = values[0]
        nd = np.ndarray
        # exactly what Prepared.of compares as a small vector (the first decides the type;
        # a stacked block of one dtype and shape means every vector had it)
        if (type(v) is not nd or v.ndim != 1 or not dist.is_small_dtype(v.dtype)
                or len(v) > dist.SMALL or not all(type(u) is nd for u in values)):
            return None
        try:
            x = np.array(values)
        except ValueError:  # vectors of different lengths
            return None
        if x.ndim != 2 or x.dtype != v.dtype:
            return None
        return x if x.dtype == dist._F64 else x.astype(np.float64)

    def decide(self, times: Sequence[int], fields: Sequence[dict[str, Any]],
               one: Callable[[int, dict[str, Any]], tuple[bool, list[Decision]]]
               ) -> Verdicts | None:
        """The verdicts for a block, updating the filters' states; ``None`` (nothing changed)
        if the block does not qualify, for the caller to decide it one by one. ``one`` is the
        chain's one-by-one decision, for a snapshot with nothing to compare with yet."""
        values: list[Any] | None = None
        if self.sim is not None:
            values = self._values(fields)
            if values is None:
                return None
            v = values[0]
            if type(v) is np.ndarray and v.dtype == dist._U8:  # a camera's 8-bit frames
                if self._spec is None or dist.KERNELS is None:
                    return None  # one by one (OpenCV, or the kernels for more references)
                return self._in_c(times, fields, values, one, frames=True)
        if self._spec is not None and (self.sim is None or self.sim[0].distance == "mse"):
            return self._in_c(times, fields, values, one, frames=False)
        return self._in_python(times, fields, values, one)

    def _in_c(self, times: Sequence[int], fields: Sequence[dict[str, Any]],
              values: list[Any] | None,
              one: Callable[[int, dict[str, Any]], tuple[bool, list[Decision]]],
              frames: bool) -> Verdicts | None:
        """:meth:`decide` in one call to the extension: ``state_scan`` for small float
        vectors (MSE, the code ``small_mse`` runs one by one), ``frame_scan`` for 8-bit
        ``frames`` (the kernels ``mean_distance`` calls one by one). Python only turns the
        kept snapshots into references."""
        kernel = dist.STATE_KERNELS
        assert kernel is not None and self._spec is not None
        out: Verdicts = []
        j = 0
        while self._empty():  # nothing to compare with yet (the entity's first snapshot)
            if j == len(times):
                return out
            out.append(one(times[j], fields[j]))
            j += 1
        freq, sim = self.freq, self.sim
        last_ns = freq[1].last_kept_ns if freq is not None else 0
        assert last_ns is not None
        got: tuple[Any, ...] | None = None
        if sim is None:
            got = kernel.state_scan(list(times[j:]), None, None, last_ns, self._spec)
        else:
            assert values is not None
            references = sim[1].references
            if frames:
                if all(len(r.parts) == 1 for r in references):
                    norms = ([r.sq_norm for r in references] if sim[0].distance == "cosine"
                             else None)
                    got = kernel.frame_scan(list(times[j:]), values[j:],
                                            [r.parts[0] for r in references], norms, last_ns,
                                            self._spec)
            else:
                smalls = [r.small for r in references]
                if None not in smalls:
                    got = kernel.state_scan(list(times[j:]), values[j:], smalls, last_ns,
                                            self._spec)
        if got is None:  # a value of another type or size: the chain says what it is
            if j == 0:
                return None
            return out + [one(t, f) for t, f in zip(times[j:], fields[j:], strict=True)]
        out.extend(got[0])
        kept: list[int] = got[1]
        if freq is not None and kept:
            freq[0].accept(freq[1], times[j + kept[-1]], fields[j + kept[-1]])
        if sim is not None:
            assert values is not None
            f, state = sim
            if frames:
                name = f._names(state, fields[j])
                cosine = f.distance == "cosine"
                for k, xx in zip(kept, got[2], strict=True):
                    x = dist.Prepared.of(fields[j + k], name)
                    if cosine:
                        x._sq_norm = xx
                    state.references.append(x)  # maxlen n
            else:
                for k in kept:
                    v = values[j + k]
                    state.references.append(dist.Prepared.small_vector(v, v.tolist()))
            state.candidate = None
        return out

    def _in_python(self, times: Sequence[int], fields: Sequence[dict[str, Any]],
                   values: list[Any] | None,
                   one: Callable[[int, dict[str, Any]], tuple[bool, list[Decision]]]
                   ) -> Verdicts | None:
        """:meth:`decide` for small float vectors in one loop over Python floats (cosine and
        MAE, or without the extension)."""
        rows: list[list[float]] = []
        if values is not None:
            if self.sim is not None and any(r.small is None for r in self.sim[1].references):
                return None
            x = self._matrix(values)
            if x is None:
                return None
            rows = x.tolist()
        out: Verdicts = []
        count = len(times)
        j = 0
        while j < count:
            if self._empty():
                out.append(one(times[j], fields[j]))
                j += 1
                continue
            # rejected snapshots up to the next kept one (or the block's end), against the
            # references as they are now
            j, row = self._scan(times, rows, j, out)
            if j < count:
                out.append((True, row))
                self._accept(times[j], fields[j], rows[j] if rows else None)
                j += 1
        return out

    def _scan(self, times: Sequence[int], rows: list[list[float]], j: int, out: Verdicts
              ) -> tuple[int, list[Decision]]:
        """Append the verdicts of the snapshots from ``j`` on that the current state rejects;
        return the index of the first it keeps (``len(times)`` if none) with its decisions.
        Runs once per snapshot: what it reads is bound to locals."""
        count = len(times)
        append = out.append
        freq, sim = self.freq, self.sim
        refs: list[list[float]] = []
        yys: list[float] = []
        kind = smech = ""
        d_min = 0.0
        if sim is not None:
            kind, smech, d_min = sim[0].distance, sim[0].mechanism, sim[0].d_min
            refs = [r.small for r in sim[1].references]  # type: ignore[misc]
            if kind == "cosine":
                yys = [r.sq_norm for r in sim[1].references]
        novelty = dist.small_mean_distance
        last_ns = freq[1].last_kept_ns if freq is not None else None
        wait_ns = freq[0].delta_wait_ns if freq is not None else 0
        fmech = freq[0].mechanism if freq is not None else ""
        wait_ms = freq[0].delta_wait_ms if freq is not None else 0.0
        while j < count:
            row: list[Decision] = []
            if last_ns is not None:
                elapsed = times[j] - last_ns
                passed = elapsed >= wait_ns
                row.append(_new(Decision, (fmech, passed, elapsed / 1e6, wait_ms)))
                if not passed:
                    append((False, row))
                    j += 1
                    continue
            if sim is not None:
                score = novelty(kind, rows[j], refs, yys)
                passed = d_min <= score
                row.append(_new(Decision, (smech, passed, score, d_min)))
                if not passed:
                    append((False, row))
                    j += 1
                    continue
            return j, row
        return j, []

    def _empty(self) -> bool:
        """No state to compare with yet (the next snapshot is always kept)."""
        return ((self.freq is not None and self.freq[1].last_kept_ns is None)
                or (self.sim is not None and not self.sim[1].references))

    def _accept(self, time_ns: int, fields: dict[str, Any], values: list[float] | None
                ) -> None:
        """Update the states for a kept snapshot (``values``: its compared vector as floats,
        given where there is a similarity filter; they become its reference without being
        read again)."""
        if self.freq is not None:
            self.freq[0].accept(self.freq[1], time_ns, fields)
        if self.sim is not None:
            assert values is not None
            f, state = self.sim
            state.references.append(dist.Prepared.small_vector(
                fields[f._names(state, fields)[0]], values))
            state.candidate = None
