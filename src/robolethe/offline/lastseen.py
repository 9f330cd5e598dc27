"""What a kept camera frame answers to "where did I last see this?", for budgeted eviction.

A budget with ``last_seen = m`` (metres, :class:`robolethe.budget.Budget`) rates an image
entity's frames by the answers that would change if the frame were forgotten, instead of by
its change to the next kept frame (:mod:`robolethe.offline.value`):

**Words.** Each frame is described by the colours it shows and which of them touch
(:func:`colour_words`): pixels are named by the nearest of eight basic hue names (red,
orange, yellow, green, cyan, blue, purple, magenta; saturated pixels only), white (neutral
and bright) or black (dark); a word is a colour name covering at least
:data:`SINGLE_PX` pixels, or an unordered pair of colour names whose regions (each at least
:data:`PAIR_MIN_PX` pixels) touch along at least :data:`TOUCH_PX` pixels. It knows no
object: it is a colour co-occurrence description of the view, computed on the same decoded
image as the value's thumbnail.

With a ``[rule.sightings]`` on the entity, the words are the names its field gives each
frame (what perception named in it) instead of colours.

**Loss.** For each word ``w`` a frame shows, the kept frames showing ``w`` answer "where did
I last see ``w``, as of time ``q``" with the robot's (x, y) at the newest of them at or before
``q`` (the pose entity: :func:`robolethe.recall.pose_entity`; the newest pose at or before
the frame, else the first after). Frame ``x`` is that answer from ``t(x)`` until the next
kept frame showing ``w`` (until the entity's newest stored time for the newest). Forgetting
``x`` hands those questions to the previous kept frame showing ``w``, which answers the same
place if the robot was within ``m`` metres of where it was at ``x``, and another place (or
nothing) otherwise::

    loss(x) = Σ_w  (t(next_w(x)) − t(x)) · [no prev_w(x), or |xy(prev_w(x)) − xy(x)| > m]

in seconds of history. The eviction orders frames by ``loss / L`` per byte saved, ``L`` the
mean loss of the entity's frames when the pass begins (1 where none has any), so that 1 is
"as much as the entity's average frame" and entities under one budget compare as with
:mod:`robolethe.offline.value`'s ``m``; ties (frames whose forgetting changes no answer: no
words, or a kept frame of the same place before them) by that module's value, mapped into
:data:`TIE_S`. Forgetting a frame
changes the loss of its neighbours in each of its words' lists only, so the pass revalues
those (O(words) per eviction).

Without a pose entity every frame places its words elsewhere than every other (the loss is
the whole time it answers). Why this rating, what it was measured against, and its limits:
docs/decisions/022_evicting_by_what_a_frame_last_shows.md.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any, Final

import cv2
import numpy as np

__all__ = ["COLOUR_NAMES", "N_WORDS", "LastSeen", "colour_words", "word_names"]

#: The colour names of the words, in their order: eight hue names, then white and black.
COLOUR_NAMES: Final[tuple[str, ...]] = ("red", "orange", "yellow", "green", "cyan", "blue",
                                        "purple", "magenta", "white", "black")
#: The hue (degrees) each of the eight hue names stands for.
HUE_CENTRES_DEG: Final[tuple[float, ...]] = (0.0, 30.0, 60.0, 120.0, 180.0, 240.0, 270.0,
                                             300.0)
_N_COLOURS: Final[int] = len(COLOUR_NAMES)
#: Words: one per colour name, then one per unordered pair of colour names.
N_WORDS: Final[int] = _N_COLOURS + _N_COLOURS * (_N_COLOURS - 1) // 2

#: A saturated pixel: OpenCV's full-range saturation and value (0–255) at least these.
MIN_SATURATION: Final[int] = 115
MIN_VALUE: Final[int] = 46
#: White: saturation at most, value at least; black: value at most.
WHITE_MAX_SATURATION: Final[int] = 3
WHITE_MIN_VALUE: Final[int] = 115
BLACK_MAX_VALUE: Final[int] = 33
#: Pixels of a colour name for its single word; for it to take part in a pair.
SINGLE_PX: Final[int] = 20
PAIR_MIN_PX: Final[int] = 8
#: Pixels of one colour within 2 px of the other for a pair word.
TOUCH_PX: Final[int] = 4
#: Ties between frames of equal loss are ordered by the value of robolethe.offline.value,
#: mapped into [0, TIE_S): far below the normalised loss of a frame that carries any.
TIE_S: Final[float] = 1e-4

_NS_PER_S: Final[float] = 1e9
_KERNEL = np.ones((5, 5), np.uint8)


def _hue_table() -> np.ndarray:
    """OpenCV's full-range hue (0–255) → 1 + the index of the nearest hue name."""
    deg = np.arange(256) * 360.0 / 256.0
    centres = np.asarray(HUE_CENTRES_DEG)
    d = np.abs((deg[:, None] - centres[None] + 180.0) % 360.0 - 180.0)
    out: np.ndarray = (np.argmin(d, axis=1) + 1).astype(np.uint8)
    return out


_HUES = _hue_table()
_PAIRS: Final[list[tuple[int, int]]] = [(a, b) for a in range(_N_COLOURS)
                                        for b in range(a + 1, _N_COLOURS)]


def word_names() -> list[str]:
    """The words' names, in column order: ``"red"``, …, ``"red+orange"``, …"""
    return [*COLOUR_NAMES, *(f"{COLOUR_NAMES[a]}+{COLOUR_NAMES[b]}" for a, b in _PAIRS)]


def colour_words(image: np.ndarray) -> np.ndarray:
    """The words an RGB image (H×W×3 or ×4, uint8) shows: a boolean row of
    :data:`N_WORDS` (see the module's docstring). A grey or other image has no words."""
    img = np.asarray(image)
    out = np.zeros(N_WORDS, bool)
    if img.ndim != 3 or img.shape[-1] not in (3, 4) or img.dtype != np.uint8:
        return out
    hsv = cv2.cvtColor(np.ascontiguousarray(img[..., :3]), cv2.COLOR_RGB2HSV_FULL)
    h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
    label = np.where((s >= MIN_SATURATION) & (v >= MIN_VALUE), _HUES[h], 0).astype(np.uint8)
    label[(s <= WHITE_MAX_SATURATION) & (v >= WHITE_MIN_VALUE)] = 9
    label[v <= BLACK_MAX_VALUE] = 10
    counts = np.bincount(label.ravel(), minlength=_N_COLOURS + 1)[1:]
    out[:_N_COLOURS] = counts >= SINGLE_PX
    present = [c for c in range(_N_COLOURS) if counts[c] >= PAIR_MIN_PX]
    if len(present) < 2:
        return out
    masks = {c: (label == c + 1).astype(np.uint8) for c in present}
    grown = {c: cv2.dilate(masks[c], _KERNEL) for c in present}
    for k, (a, b) in enumerate(_PAIRS):
        if a in masks and b in masks and int(np.count_nonzero(grown[a] & masks[b])) >= TOUCH_PX:
            out[_N_COLOURS + k] = True
    return out


class LastSeen:
    """The loss terms of one image entity's stored frames for one eviction pass.

    Args:
        times_ns: stored frame times, ascending.
        words: ``(n, W)`` booleans, one row per frame: :func:`colour_words`, or the names a
            ``[rule.sightings]`` field gives the frames (one column per name).
        xy: ``(n, 2)`` the robot's (x, y) at each frame (NaN: unknown), or ``None`` without a
            pose entity.
        place_m: ``m``: answers within this distance name the same place.
        now_ns: the end of the last answer (the entity's newest stored time).
    """

    def __init__(self, times_ns: np.ndarray, words: np.ndarray, xy: np.ndarray | None,
                 place_m: float, now_ns: int) -> None:
        if not (math.isfinite(place_m) and place_m > 0):
            raise ValueError(f"place_m must be a positive number, got {place_m!r}")
        times = np.asarray(times_ns, np.int64)
        w = np.asarray(words, bool)
        if w.ndim != 2 or w.shape[0] != times.size:
            raise ValueError(f"words must be ({times.size}, W), got {w.shape}")
        if xy is not None and np.shape(xy) != (times.size, 2):
            raise ValueError(f"xy must be ({times.size}, 2), got {np.shape(xy)}")
        self.times: list[int] = times.tolist()
        self.now = int(now_ns)
        self.place_m = float(place_m)
        self.xy = None if xy is None else np.asarray(xy, np.float64)
        #: Per frame, the words it shows (column indices).
        self.words_of: list[list[int]] = [np.flatnonzero(row).tolist() for row in w]
        #: Per frame and word, the previous / next kept frame showing the word (−1: none).
        self.prev: list[dict[int, int]] = [{} for _ in self.times]
        self.next: list[dict[int, int]] = [{} for _ in self.times]
        for col in range(w.shape[1]):
            idx = np.flatnonzero(w[:, col]).tolist()
            for k, i in enumerate(idx):
                self.prev[i][col] = idx[k - 1] if k > 0 else -1
                self.next[i][col] = idx[k + 1] if k + 1 < len(idx) else -1
        first = [self.loss(i) for i in range(len(self.times))]
        mean = sum(first) / len(first) if first else 0.0
        #: ``L``: the mean loss when the pass begins (s; 1 where it is 0).
        self.scale = mean if mean > 0 else 1.0

    def __len__(self) -> int:
        return len(self.times)

    def _elsewhere(self, a: int, b: int) -> bool:
        xy = self.xy
        if xy is None:
            return True
        d = math.hypot(xy[a, 0] - xy[b, 0], xy[a, 1] - xy[b, 1])
        return not d <= self.place_m  # NaN: unknown, another place

    def loss(self, i: int) -> float:
        """``loss(x_i)`` in seconds (see the module's docstring)."""
        total = 0
        t = self.times
        for col in self.words_of[i]:
            p, n = self.prev[i][col], self.next[i][col]
            if p >= 0 and not self._elsewhere(p, i):
                continue
            total += (t[n] if n >= 0 else max(self.now, t[i])) - t[i]
        return total / _NS_PER_S

    def value(self, i: int, tie_value: float) -> float:
        """``loss(x_i) / L`` plus ``tie_value`` (a value of :mod:`robolethe.offline.value`)
        mapped into ``[0, TIE_S)``."""
        return self.loss(i) / self.scale + tie(tie_value)

    def remove(self, i: int) -> set[int]:
        """Forget frame ``i``: link its neighbours in each of its words. Returns the frames
        whose loss changed (those neighbours)."""
        touched: set[int] = set()
        for col in self.words_of[i]:
            p, n = self.prev[i].pop(col), self.next[i].pop(col)
            if p >= 0:
                self.next[p][col] = n
                touched.add(p)
            if n >= 0:
                self.prev[n][col] = p
                touched.add(n)
        self.words_of[i] = []
        return touched


def tie(value: float) -> float:
    """A value of :mod:`robolethe.offline.value` mapped into ``[0, TIE_S)``."""
    if not value >= 0:
        return 0.0
    if math.isinf(value):
        return TIE_S
    return TIE_S * value / (1.0 + value)


def name_words(labels: Sequence[Any]) -> np.ndarray:
    """``(n, W)``: one column per name the labels (one ``[rule.sightings]`` field value per
    frame: comma-separated text, or ``None``) carry, in order of first appearance."""
    from robolethe.filters.sightings import labels_of

    names: dict[str, int] = {}
    rows = [[names.setdefault(name, len(names)) for name in sorted(labels_of(v))]
            for v in labels]
    out = np.zeros((len(rows), len(names)), bool)
    for i, cols in enumerate(rows):
        out[i, cols] = True
    return out


def positions_at(pose_times: np.ndarray, pose_xy: np.ndarray,
                 frame_times: Iterable[int]) -> np.ndarray:
    """The robot's (x, y) at each frame time: the newest pose at or before, else the first
    after; NaN where there is no pose at all."""
    from robolethe.filters.sightings import pose_index

    ft = np.fromiter(frame_times, np.int64)
    out = np.full((ft.size, 2), np.nan)
    pt = np.asarray(pose_times, np.int64)
    if pt.size == 0 or ft.size == 0:
        return out
    out[:] = np.asarray(pose_xy, np.float64)[pose_index(pt, ft)]
    return out
