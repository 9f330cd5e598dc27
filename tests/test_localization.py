from __future__ import annotations

import cv2
import numpy as np

from robolethe import Memory
from robolethe.eval.detector import ColourPairDetector, ObjectModel
from robolethe.eval.localization import (
    POSE_ID,
    VISION_ID,
    DetectionCache,
    SearchStats,
    Sighting,
    last_seen,
    score,
)

MODELS = [ObjectModel("red_cup", (230, 23, 23), (23, 23, 230)),
          ObjectModel("red_box", (230, 23, 23), (242, 242, 242)),
          ObjectModel("blue_toy", (23, 23, 230), (230, 230, 23))]


def _scene(objects: list[tuple[str, int, int]]) -> np.ndarray:
    img = np.full((120, 160, 3), (140, 130, 120), np.uint8)
    colours = {m.name: m for m in MODELS}
    for name, x, y in objects:
        m = colours[name]
        cv2.rectangle(img, (x, y), (x + 14, y + 20), m.primary_rgb, -1)
        cv2.rectangle(img, (x, y - 5), (x + 14, y - 1), m.secondary_rgb, -1)
    return img


def test_detector_tells_colour_pairs_apart():
    det = ColourPairDetector(MODELS)
    assert det.names(_scene([("red_cup", 20, 40)])) == {"red_cup"}
    assert det.names(_scene([("red_box", 20, 40)])) == {"red_box"}
    both = _scene([("red_cup", 20, 40), ("blue_toy", 100, 60)])
    assert det.names(both) == {"red_cup", "blue_toy"}
    assert det.names(_scene([])) == set()
    # A lone patch of one colour is no object.
    img = _scene([])
    cv2.rectangle(img, (50, 50), (70, 70), (230, 23, 23), -1)
    assert det.names(img) == set()


def test_last_seen_searches_backward_and_scores(tmp_path):
    det = ColourPairDetector(MODELS)
    with Memory(tmp_path / "m.ltm", capacity=3) as mem:
        for i in range(20):
            t = i * 100_000_000
            objs = [("red_cup", 20, 40)] if i < 12 else [("blue_toy", 100, 60)]
            if i == 5:
                objs.append(("red_box", 60, 40))
            mem.commit(VISION_ID, t, {"image": _scene(objs)})
            mem.commit(POSE_ID, t, {"pose": np.array([i * 0.1, 1.0, 0.0])})
        cache = DetectionCache()
        stats = SearchStats()
        seen = last_seen(mem, det, [m.name for m in MODELS], cache=cache, stats=stats)
        assert seen["blue_toy"].time_ns == 1_900_000_000
        assert seen["red_cup"].time_ns == 1_100_000_000
        assert seen["red_cup"].position == (1.1, 1.0)
        assert seen["red_box"].time_ns == 500_000_000
        assert stats.frames_searched == 15  # stops once all three are found
        again = SearchStats()
        assert last_seen(mem, det, [m.name for m in MODELS], cache=cache, stats=again) == seen
        assert again.cache_hits == 15 and again.frames_detected == 0

    reference = {"a": Sighting(0, (0.0, 0.0)), "b": Sighting(0, (1.0, 1.0)),
                 "c": Sighting(0, (2.0, 2.0)), "d": None}
    answers = {"a": Sighting(5, (0.3, 0.3)), "b": Sighting(5, (3.0, 1.0)), "c": None}
    s = score(answers, reference)
    assert (s.correct, s.incorrect, s.not_found) == (1, 1, 1)
    assert s.unseen_in_reference == ["d"] and not s.all_correct
