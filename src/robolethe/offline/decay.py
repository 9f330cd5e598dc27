"""Time-based decay (Eq. 2 of the paper and the lifelong variants), vectorised.

Two modes:

``normalized`` (paper-faithful, docs/ARCHITECTURE.md §Equations): ``a = e^(−Δt)`` with
``Δt = (t_start − t(x)) / (t_end − t_start)`` over the entity's timeline being judged, so
``a`` runs from 1 (first snapshot) to e (last); ``a_min = 1.679`` forgets the first
ln 1.679 = 51.8 % of the span. With ``function = "ebbinghaus"`` the savings curve is applied
to each snapshot's age at the end of that timeline.

``age`` (for robots that run for days): age relative to ``now``:
``exponential`` ``a = e^(−age / tau_s)``; ``ebbinghaus`` ``b = 1.84 / ((log10 t)^1.25 + 1.84)``
with t in minutes (b = 1 for t ≤ 1 min); ``actr`` base-level activation ``ln Σ_j t_j^−d``
over the snapshot's creation and every recall (t_j in seconds since each use, d = 0.5).

A snapshot is forgotten if its activation is below ``a_min``. The exponential and Ebbinghaus
activations are positive, so a negative ``a_min`` would forget nothing and is refused with
them (``a_min = 0`` says "keep everything" on purpose); ACT-R's activation is a logarithm,
negative where ``Σ t_j^−d < 1`` (a snapshot used once, more than a second ago), so any finite
``a_min`` is meaningful there.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import cast

import numpy as np

from robolethe.filters.base import check_duration, check_number

#: Largest ACT-R decay exponent ``d``: with ages clamped to [1 ms, 2**63 ns], every
#: ``t_j^−d`` then stays a finite, non-zero float (1e30 down to 1e-100); ACT-R uses ~0.5.
MAX_ACTR_D = 10.0

#: Decay mode → the activation functions it offers (the one table of them).
MODES: dict[str, tuple[str, ...]] = {"normalized": ("exponential", "ebbinghaus"),
                                     "age": ("exponential", "ebbinghaus", "actr")}


def ebbinghaus(age_minutes: np.ndarray) -> np.ndarray:
    """Ebbinghaus' savings ``b = 1.84 / ((log10 t)^1.25 + 1.84)``, t in minutes (1 for t ≤ 1)."""
    t = np.maximum(np.asarray(age_minutes, dtype=np.float64), 1.0)
    return 1.84 / (np.log10(t) ** 1.25 + 1.84)


@dataclass(frozen=True)
class DecayFilter:
    """Offline time-based decay.

    Args:
        a_min: minimum activation to be kept (finite; unitless, on the scale of the chosen
            function: 1 to e for normalized exponential, so the paper's 1.679 forgets the
            oldest 51.8 % and anything up to 1 nothing; (0, 1] for age-mode exponential and
            Ebbinghaus; any real for ACT-R). Negative values are refused except for ACT-R:
            the other activations are positive, so a negative threshold forgets nothing and
            is most likely a sign slip (``0`` keeps everything; so does no decay step).
        mode: ``"normalized"`` or ``"age"`` (see :data:`MODES`).
        function: ``"exponential"``, ``"ebbinghaus"`` or (age mode) ``"actr"``.
        tau_s: time constant of the age-mode exponential, seconds, from 1 ns to 2**63 ns
            (about 292 years, the span of snapshot times; see
            :func:`~robolethe.filters.base.check_duration`); required there, unused
            elsewhere.
        d: ACT-R decay exponent (unitless, in (0, :data:`MAX_ACTR_D`]).

    Raises:
        ValueError: naming the parameter, for any value out of type or range.
    """

    a_min: float
    mode: str = "normalized"
    function: str = "exponential"
    tau_s: float | None = None
    d: float = 0.5

    mechanism = "decay"

    def __post_init__(self) -> None:
        if not isinstance(self.mode, str) or self.mode not in MODES:
            raise ValueError(f"`mode` must be one of {', '.join(MODES)}, got {self.mode!r}")
        if not isinstance(self.function, str) or self.function not in MODES[self.mode]:
            raise ValueError(f"`function` {self.function!r} does not exist in {self.mode} mode; "
                             f"choose one of {', '.join(MODES[self.mode])}")
        a_min = check_number(self.a_min, "a_min")
        if a_min < 0 and self.function != "actr":
            raise ValueError(f"`a_min` must be >= 0 with the {self.function} function, got "
                             f"{a_min:g}: its activations are positive, so a negative "
                             "threshold forgets nothing (use 0, or no decay step, to keep "
                             "everything)")
        object.__setattr__(self, "a_min", a_min)
        if self.tau_s is not None:
            object.__setattr__(self, "tau_s", check_duration(self.tau_s, "tau_s",
                                                             positive=True))
        elif self.mode == "age" and self.function == "exponential":
            raise ValueError("age-mode exponential decay needs `tau_s` > 0 (seconds)")
        object.__setattr__(self, "d", check_number(self.d, "d", minimum=0, exclusive=True,
                                                   maximum=MAX_ACTR_D))

    def activation(self, times_ns: np.ndarray, now_ns: int | None = None,
                   uses: Mapping[int, Sequence[int]] | None = None) -> np.ndarray:
        """Activation of each snapshot time (ascending int64 ns).

        Args:
            times_ns: the timeline being judged.
            now_ns: "now" for age mode (default: the newest time of ``times_ns``).
            uses: snapshot time → recall times, for ACT-R.
        """
        t = np.asarray(times_ns, dtype=np.int64)
        if t.size == 0:
            return np.zeros(0)
        if self.mode == "normalized":
            span = float(t[-1] - t[0])
            if self.function == "exponential":
                if span <= 0:
                    return np.full(t.size, np.e)  # a single instant is the newest part
                rel: np.ndarray = np.exp((t - t[0]) / span)  # e^(−Δt), Δt = (t_start − t) / span
                return rel
            return ebbinghaus((t[-1] - t) / 60e9)
        now = int(t[-1] if now_ns is None else now_ns)
        age_s = np.maximum((now - t) / 1e9, 0.0)
        if self.function == "exponential":
            # __post_init__ requires tau_s here (age-mode exponential).
            act: np.ndarray = np.exp(-age_s / float(cast(float, self.tau_s)))
            return act
        if self.function == "ebbinghaus":
            return ebbinghaus(age_s / 60.0)
        # ACT-R: each use contributes t_j^−d; ages under 1 ms are clamped to keep it finite.
        out = np.empty(t.size)
        uses = uses or {}
        for i, ti in enumerate(t.tolist()):
            ages = [max((now - ti) / 1e9, 1e-3)]
            ages += [max((now - u) / 1e9, 1e-3) for u in uses.get(ti, ()) if u <= now]
            out[i] = np.log(np.sum(np.power(ages, -self.d)))
        return out

    def judge(self, times_ns: np.ndarray, now_ns: int | None = None,
              uses: Mapping[int, Sequence[int]] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(kept mask, activations)`` for the timeline."""
        a = self.activation(times_ns, now_ns, uses)
        return a >= self.a_min, a
