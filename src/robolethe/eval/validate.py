"""Validate the pixel detector against the simulator's segmentation (ground truth).

The segmentation never feeds the detector; here it only tells how often the detector is
right: per frame and object, a ground-truth visibility (visible pixel count) against the
detector's verdict, grouped by the object's size in the image.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.episode import VISION_ID
from robolethe.eval.detector import ColourPairDetector
from robolethe.recall import open_ltm

#: Size bins (visible pixels of the object in the frame).
BINS = (1, 10, 30, 100, 300, 1000, 10**9)


@dataclass
class Validation:
    """Detector precision and recall by object size."""

    frames: int = 0
    by_bin: dict[str, dict[str, int]] = field(default_factory=dict)
    false_positives: int = 0
    detections: int = 0
    confusions: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        rows = {}
        for name, c in self.by_bin.items():
            rows[name] = {**c, "recall": c["hit"] / c["visible"] if c["visible"] else None}
        precision = ((self.detections - self.false_positives) / self.detections
                     if self.detections else None)
        return {"frames": self.frames, "precision": precision, "detections": self.detections,
                "false_positives": self.false_positives, "recall_by_size": rows,
                "top_confusions": dict(sorted(self.confusions.items(), key=lambda kv: -kv[1])[:10])}


def validate_detector(episode_dir: Path, detector: ColourPairDetector | None = None,
                      every: int = 1) -> Validation:
    """Run the detector on every ``every``-th recorded frame and compare with ground truth.

    A detection counts as a false positive if the object is not visible at all in the
    segmentation; recall is per size bin of visible pixels.
    """
    from robolethe.episode import load_ground_truth
    from robolethe.eval.experiment import load_episode

    ep = load_episode(episode_dir)
    det = detector or ColourPairDetector(ep.models)
    gt = load_ground_truth(episode_dir)
    names = [str(n) for n in gt["object_names"]]
    index = {int(t): i for i, t in enumerate(gt["frame_times_ns"])}
    v = Validation()
    labels = [f"{lo}-{hi - 1}" if hi < 10**9 else f"{lo}+"
              for lo, hi in zip(BINS, BINS[1:], strict=False)]  # consecutive bin edges
    v.by_bin = {label: {"visible": 0, "hit": 0} for label in labels}
    with open_ltm(ep.raw_ltm) as ltm:
        for k, snap in enumerate(ltm.iter_forward(VISION_ID)):
            if k % every:
                continue
            i = index.get(snap.time_ns)
            if i is None:
                continue
            v.frames += 1
            found = det.names(snap["image"])
            pixels = gt["visible_pixels"][i]
            for j, name in enumerate(names):
                px = int(pixels[j])
                if px >= 1:
                    b = int(np.searchsorted(BINS, px, side="right")) - 1
                    v.by_bin[labels[b]]["visible"] += 1
                    v.by_bin[labels[b]]["hit"] += name in found
            for name in found:
                v.detections += 1
                if pixels[names.index(name)] < 1:
                    v.false_positives += 1
                    # Which visible object was it most likely mistaken for? (same primary)
                    primary = name.split("_")[0]
                    seen = [n for j, n in enumerate(names)
                            if pixels[j] >= 1 and n.startswith(primary)]
                    key = f"{name} <- {seen[0] if seen else 'background'}"
                    v.confusions[key] = v.confusions.get(key, 0) + 1
    return v
