"""The TF tree kept whole (issue 32): every transform per parent → child pair, static ones
once, and any two frames composed at any time (robolethe.io.tf.TfTree, transforms3d)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from robolethe import open_ltm
from robolethe.geometry import compose, invert, transform_point
from robolethe.io import ingest
from robolethe.io.tf import TfError, TfTree
from test_export_whole import PERIOD, STEPS, T0, make_multi_bag


def matrix(t: tuple[float, ...], q: tuple[float, ...]) -> np.ndarray:
    """4 × 4 homogeneous matrix of a transform (the reference the library is checked against:
    the textbook rotation matrix of a unit quaternion x, y, z, w)."""
    x, y, z, w = np.asarray(q) / np.linalg.norm(q)
    r = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                  [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                  [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = r, t
    return m


def random_transform(rng: np.random.Generator) -> tuple[tuple[float, ...], tuple[float, ...]]:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    return tuple(rng.uniform(-3, 3, 3)), tuple(q)


def test_compose_and_invert_agree_with_matrices() -> None:
    rng = np.random.default_rng(1)
    for _ in range(50):
        a, b = random_transform(rng), random_transform(rng)
        t, q = compose(a, b)
        np.testing.assert_allclose(matrix(t, q), matrix(*a) @ matrix(*b), atol=1e-12)
        ti, qi = invert(a)
        np.testing.assert_allclose(matrix(ti, qi), np.linalg.inv(matrix(*a)), atol=1e-12)
        p = rng.uniform(-1, 1, 3)
        np.testing.assert_allclose(transform_point(a, p), (matrix(*a) @ [*p, 1.0])[:3],
                                   atol=1e-12)


def test_any_two_frames_of_a_tree_at_any_time() -> None:
    # map → odom → base_link → {laser, arm → hand}; odom → dock (another branch)
    rng = np.random.default_rng(2)
    edges = [("map", "odom"), ("odom", "base_link"), ("base_link", "laser"),
             ("base_link", "arm"), ("arm", "hand"), ("odom", "dock")]
    tree = TfTree()
    values: dict[tuple[str, str], list[tuple[int, tuple]]] = {}
    for k in range(4):  # four times, each edge a new transform
        for parent, child in edges:
            tf = random_transform(rng)
            tree.add(parent, child, 1000 * k, *tf, static=child == "laser")
            values.setdefault((parent, child), []).append((1000 * k, tf))
    parent_of = {c: p for p, c in edges}

    def root_to(frame: str, at: int) -> np.ndarray:
        m = np.eye(4)
        while frame in parent_of:
            series = values[(parent_of[frame], frame)]
            if frame == "laser":  # static: the newest
                tf = series[-1][1]
            else:
                tf = [v for t, v in series if t <= at][-1]
            m = matrix(*tf) @ m
            frame = parent_of[frame]
        return m

    frames = ["map", "odom", "base_link", "laser", "arm", "hand", "dock"]
    for at in (0, 1500, 3000, 99999):
        for target in frames:
            for source in frames:
                t, q = tree.lookup(target, source, at)
                want = np.linalg.inv(root_to(target, at)) @ root_to(source, at)
                np.testing.assert_allclose(matrix(t, q), want, atol=1e-9)
    with pytest.raises(TfError, match="no TF frame 'nowhere'"):
        tree.lookup("map", "nowhere")
    with pytest.raises(TfError, match="no transform kept at or before"):
        tree.lookup("map", "hand", -1)
    tree.add("world", "satellite", 0, (0, 0, 1), (0, 0, 0, 1))
    with pytest.raises(TfError, match="not connected"):
        tree.lookup("map", "satellite")


@pytest.fixture(scope="module")
def tree_ltm(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("tf")
    make_multi_bag(root / "robot.mcap")
    ingest([root / "robot.mcap"], root / "robot.ltm")
    return root / "robot.ltm"


def test_the_kept_tree_matches_the_composed_frame_pair(tree_ltm: Path) -> None:
    tree = TfTree.from_ltm(tree_ltm)
    assert sorted(tree.edges()) == [("base_link", "cam_optical", True),
                                    ("base_link", "laser", True),
                                    ("map", "odom", False), ("odom", "base_link", False)]
    with open_ltm(tree_ltm) as store:
        pair = list(store.iter_forward("RobotState/Localization/tf/base_link_in_map",
                                       with_data=True))
    assert len(pair) == STEPS
    for snap in pair:
        fields = tree.pose_fields("map", "base_link", snap.time_ns)
        np.testing.assert_allclose(fields["position"], snap["position"], atol=1e-12)
        np.testing.assert_allclose(fields["orientation"], snap["orientation"], atol=1e-12)
    # the static laser → camera, through base_link, at any time
    t, q = tree.lookup("laser", "cam_optical", T0)
    np.testing.assert_allclose(t, (-0.1, 0.0, 0.9), atol=1e-12)
    np.testing.assert_allclose(2 * math.atan2(q[2], q[3]), -1.57, atol=1e-12)
    # map → base_link at step 5: map → odom (1, 0.05, 0) yaw 0.5, then (0.5, 0, 0) yaw 0.25
    t, q = tree.lookup("map", "base_link", T0 + PERIOD * 6)
    np.testing.assert_allclose(t, (1 + 0.5 * math.cos(0.5), 0.05 + 0.5 * math.sin(0.5), 0),
                               atol=1e-12)
    np.testing.assert_allclose(2 * math.atan2(q[2], q[3]), 0.75, atol=1e-12)
    # between two kept transforms: the one at or before
    assert tree.lookup("map", "base_link", T0 + PERIOD * 6 + 5) == \
        tree.lookup("map", "base_link", T0 + PERIOD * 6)
