"""A pixel-based object detector: it reads RGB pixels only.

Each household object is two-toned (a primary colour over most of it, a secondary band, cap
or head), and no two objects share a colour pair (the simulator's catalogue). The detector
knows each object's two colours, as a colour-histogram detector knows its object models,
and finds an object where a blob of its primary colour touches enough pixels of its
secondary colour:

1. Classify pixels by colour (HSV): saturated pixels by nearest hue centre, within a
   tolerance; white and black by value and saturation; everything else is background.
2. Connected blobs of each primary colour, at least ``min_pixels`` large.
3. For each blob and each candidate secondary colour, the secondary pixels within
   ``ring_px`` of the blob. The object is the candidate with the most such pixels, if they
   are at least ``min_secondary`` of the blob's area (and ``min_secondary_px``), if the
   touching secondary regions are not much larger than the blob (a secondary part is the
   smaller part), and if the blob is not explained away as another, larger object's band.

It never looks at the simulator's segmentation; that only validates it
(:func:`validate`).
"""

from __future__ import annotations

import colorsys
import hashlib
import json
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray


@dataclass(frozen=True)
class ObjectModel:
    """What the detector knows of an object: its name and its two colours (RGB 0–255)."""

    name: str
    primary_rgb: tuple[int, int, int]
    secondary_rgb: tuple[int, int, int]

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> ObjectModel:
        return cls(d["name"], tuple(d["primary_rgb"]), tuple(d["secondary_rgb"]))


@dataclass(frozen=True)
class _Colour:
    kind: str          # "hue", "white" or "black"
    hue_deg: float = 0.0


def _colour_of(rgb: Sequence[int]) -> _Colour:
    h, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in rgb))
    if s >= 0.4:
        return _Colour("hue", round(h * 360.0, 1))
    return _Colour("white" if v >= 0.5 else "black")


@dataclass(frozen=True)
class Detection:
    """One detected object: its blob's pixel count, bounding box (x, y, w, h), evidence."""

    name: str
    pixels: int
    bbox: tuple[int, int, int, int]
    secondary_pixels: int


class ColourPairDetector:
    """Find two-tone objects by colour.

    Args:
        models: the objects to know.
        hue_tolerance_deg: a saturated pixel belongs to the nearest hue centre within this.
        min_saturation, min_value: what counts as a saturated colour (0–1).
        white_max_saturation, white_min_value: what counts as white. Shading turns a white
            part grey, so white is told from the room's greys by saturation, not brightness:
            a white surface stays neutral (S ≈ 0) under white light, while walls, floor and
            furniture are tinted (S ≥ 0.025).
        black_max_value: what counts as black.
        min_pixels: smallest primary blob.
        ring_px: how far from the blob secondary pixels may lie.
        min_secondary: secondary pixels needed, as a share of the blob's area.
        min_secondary_px: and in pixels.
        max_secondary_ratio: the touching secondary-coloured regions may be at most this
            many times the blob's area (a secondary part is the smaller part).
        explain_away: ignore a blob that touches a larger blob of an object whose secondary
            has the blob's colour (it is most likely that object's band or cap).
    """

    def __init__(self, models: Iterable[ObjectModel], hue_tolerance_deg: float = 13.0,
                 min_saturation: float = 0.45, min_value: float = 0.18,
                 white_max_saturation: float = 0.012, white_min_value: float = 0.45,
                 black_max_value: float = 0.13, min_pixels: int = 4, ring_px: int = 2,
                 min_secondary: float = 0.04, min_secondary_px: int = 1,
                 max_secondary_ratio: float = 3.0, explain_away: bool = True) -> None:
        self.models = list(models)
        if not self.models:
            raise ValueError("a detector needs at least one object model")
        names = [m.name for m in self.models]
        if len(set(names)) != len(names):
            raise ValueError("object names must be unique")
        self.params = dict(hue_tolerance_deg=hue_tolerance_deg, min_saturation=min_saturation,
                           min_value=min_value, white_max_saturation=white_max_saturation,
                           white_min_value=white_min_value, black_max_value=black_max_value,
                           min_pixels=min_pixels, ring_px=ring_px, min_secondary=min_secondary,
                           min_secondary_px=min_secondary_px,
                           max_secondary_ratio=max_secondary_ratio, explain_away=explain_away)
        colours: list[_Colour] = []
        self._pairs: list[tuple[int, int, str]] = []
        for m in self.models:
            p, s = _colour_of(m.primary_rgb), _colour_of(m.secondary_rgb)
            if p.kind != "hue":
                raise ValueError(f"{m.name}: the primary colour must be saturated")
            for c in (p, s):
                if c not in colours:
                    colours.append(c)
            self._pairs.append((colours.index(p) + 1, colours.index(s) + 1, m.name))
        if len({(a, b) for a, b, _ in self._pairs}) != len(self._pairs):
            raise ValueError("two objects share a colour pair; the detector cannot tell them apart")
        self._colours = colours
        # A lookup table from OpenCV's full-range hue (0–255) to a hue class (0: none).
        hue_lut = np.zeros(256, np.uint8)
        centres = [(i + 1, c.hue_deg) for i, c in enumerate(colours) if c.kind == "hue"]
        for h in range(256):
            deg = h * 360.0 / 256.0
            best, best_d = 0, hue_tolerance_deg
            for cls, centre in centres:
                d = abs((deg - centre + 180.0) % 360.0 - 180.0)
                if d <= best_d:
                    best, best_d = cls, d
            hue_lut[h] = best
        self._hue_lut = hue_lut
        self._white = next((i + 1 for i, c in enumerate(colours) if c.kind == "white"), 0)
        self._black = next((i + 1 for i, c in enumerate(colours) if c.kind == "black"), 0)
        self._by_primary: dict[int, list[tuple[int, str]]] = {}
        #: colour → the primaries of objects whose secondary has that colour
        self._primaries_of: dict[int, list[int]] = {}
        for prim, sec, name in self._pairs:
            self._by_primary.setdefault(prim, []).append((sec, name))
            if prim not in self._primaries_of.setdefault(sec, []):
                self._primaries_of[sec].append(prim)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE,
                                                 (2 * ring_px + 1, 2 * ring_px + 1))

    def classify(self, rgb: np.ndarray) -> np.ndarray:
        """Colour class of every pixel (0: background; else 1 + index into the colours)."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"the detector reads uint8 HxWx3 RGB, got {rgb.dtype} {rgb.shape}")
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV_FULL)
        h, s, v = hsv[..., 0], hsv[..., 1], hsv[..., 2]
        p = self.params
        saturated = (s >= p["min_saturation"] * 255) & (v >= p["min_value"] * 255)
        classes = np.where(saturated, self._hue_lut[h], 0).astype(np.uint8)
        if self._white:
            white = (s <= p["white_max_saturation"] * 255) & (v >= p["white_min_value"] * 255)
            classes[white] = self._white
        if self._black:
            classes[v <= p["black_max_value"] * 255] = self._black
        return classes

    def detect(self, rgb: np.ndarray) -> list[Detection]:
        """Every known object visible in ``rgb``."""
        classes = self.classify(rgb)
        p = self.params
        comps: dict[int, tuple[np.ndarray, np.ndarray]] = {}

        def components(cls: int) -> tuple[np.ndarray, np.ndarray]:
            if cls not in comps:
                _, labels, stats, _ = cv2.connectedComponentsWithStats(
                    (classes == cls).astype(np.uint8), connectivity=8)
                comps[cls] = (labels, stats[:, cv2.CC_STAT_AREA])
            return comps[cls]

        primaries_of = self._primaries_of
        out: list[Detection] = []
        for primary, candidates in self._by_primary.items():
            labels, areas = components(primary)
            big = np.flatnonzero(areas[1:] >= p["min_pixels"]) + 1
            if big.size == 0:
                continue
            n = len(areas)
            # Grow each blob by ring_px so touching pixels of other colours fall inside it.
            grown = cv2.dilate(labels.astype(np.float32), self._kernel).astype(np.int32)
            # Per blob: pixels of each candidate secondary class in its ring.
            touching: dict[int, np.ndarray] = {}
            for sec, _ in candidates:
                if sec not in touching:
                    touching[sec] = np.bincount(grown[classes == sec], minlength=n)[:n]
            counts = np.stack([touching[sec] for sec, _ in candidates])
            for label in big:
                area = int(areas[label])
                k = int(np.argmax(counts[:, label]))
                evidence = int(counts[k, label])
                if evidence < max(p["min_secondary_px"], p["min_secondary"] * area):
                    continue
                ring = grown == label
                sec_cls = candidates[k][0]
                sec_labels, sec_areas = components(sec_cls)
                # A secondary part is smaller than the object's primary part; a large region
                # of that colour next to the blob is another object or the room.
                sec_area = int(sec_areas[np.unique(sec_labels[ring & (classes == sec_cls)])].sum())
                if sec_area > p["max_secondary_ratio"] * area:
                    continue
                # Explained away: a blob of this colour that touches a larger blob of an object
                # whose secondary is this colour is most likely that object's band or cap.
                if p["explain_away"] and self._explained(classes, ring, primary, area,
                                                         primaries_of, components):
                    continue
                x, y, w, h = (int(v) for v in np.asarray(cv2.boundingRect(ring.astype(np.uint8))))
                out.append(Detection(candidates[k][1], area, (x, y, w, h), evidence))
        # One object, one answer: keep its strongest blob.
        best: dict[str, Detection] = {}
        for d in out:
            if d.name not in best or d.pixels > best[d.name].pixels:
                best[d.name] = d
        return sorted(best.values(), key=lambda d: d.name)

    def _explained(self, classes: np.ndarray, ring: np.ndarray, colour: int, area: int,
                   primaries_of: dict[int, list[int]], components: Any) -> bool:
        for other in primaries_of.get(colour, ()):
            labels, areas = components(other)
            touched = np.unique(labels[ring & (classes == other)])
            touched = touched[touched > 0]
            if touched.size and int(areas[touched].max()) > area:
                return True
        return False

    def names(self, rgb: np.ndarray) -> set[str]:
        """Names of the objects visible in ``rgb`` (the localization task's detector)."""
        return {d.name for d in self.detect(rgb)}

    __call__ = names


# --- a detector with a fixed object order (the evaluation's detection matrices) ----------


@dataclass(frozen=True)
class FrameDetector:
    """A pixel detector with the object order of its detection matrices.

    Attributes:
        detect: image (uint8 HxWx3 RGB) → names of the objects found.
        objects: the names, in column order.
        key: identifies the detector's configuration (part of the cache file's name).
    """

    detect: Callable[[np.ndarray], Iterable[str]]
    objects: tuple[str, ...]
    key: str

    @classmethod
    def colour_pairs(cls, models: Sequence[Any], **params: Any) -> FrameDetector:
        """A :class:`~robolethe.eval.detector.ColourPairDetector` of ``models``."""
        det = ColourPairDetector(models, **params)
        config = {"kind": "ColourPairDetector", "params": det.params,
                  "models": [[m.name, list(m.primary_rgb), list(m.secondary_rgb)]
                             for m in det.models]}
        return cls(det.names, tuple(m.name for m in det.models),
                   json.dumps(config, sort_keys=True))

    @property
    def digest(self) -> str:
        text = json.dumps([self.key, list(self.objects)])
        return hashlib.sha1(text.encode()).hexdigest()[:16]

    def row(self, image: NDArray[Any]) -> NDArray[np.bool_]:
        """One frame's detections as a boolean row over :attr:`objects`."""
        found = set(self.detect(image))
        return np.array([name in found for name in self.objects], bool)


@dataclass(frozen=True)
class FrameDetections:
    """What the detector finds in every raw frame.

    Attributes:
        times: the raw frames' times (ns), ascending.
        objects: column names.
        found: ``(n_frames, n_objects)`` booleans.
    """

    times: NDArray[np.int64]
    objects: tuple[str, ...]
    found: NDArray[np.bool_]

    def __post_init__(self) -> None:
        if self.found.shape != (self.times.size, len(self.objects)):
            raise ValueError(f"found must be ({self.times.size}, {len(self.objects)}), "
                             f"got {self.found.shape}")
