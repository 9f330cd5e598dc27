"""replay, sweep and fidelity on real camera frames: ViSP's ``mbt/cube`` sequence.

Debian's ``visp-images-data`` ships 218 grey 640×480 frames of a hand-held camera around a
cube; ``make test`` installs it (as root with apt-get; otherwise these tests are skipped with
the reason). The first 60 frames are written as an MCAP bag at 30 Hz, as the README's
real-recording workflow does with all of them.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from robolethe import open_ltm
from robolethe.io import BagWriter
from robolethe.io import convert as C
from robolethe.io import types as T
from robolethe.judge.fidelity import fidelity
from robolethe.judge.replay import replay
from robolethe.judge.sweep import sweep

CUBE = Path("/usr/share/visp-images-data/ViSP-images/mbt/cube")
CAMERA = "Vision/ImageMono/camera/image_raw"
T0 = 1_765_000_000_000_000_000
FRAMES = 60

pytestmark = pytest.mark.skipif(
    not CUBE.is_dir(), reason="needs Debian's visp-images-data (apt-get install "
    "visp-images-data; `make test` installs it as root)")


@pytest.fixture(scope="module")
def frames() -> list[np.ndarray]:
    paths = sorted(CUBE.glob("image*.pgm"))[:FRAMES]
    images = [cv2.imread(str(p), cv2.IMREAD_GRAYSCALE) for p in paths]
    assert len(images) == FRAMES and all(i is not None and i.shape == (480, 640)
                                         for i in images)
    return images


@pytest.fixture(scope="module")
def cube_bag(frames: list[np.ndarray], tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("visp") / "cube.mcap"
    with BagWriter(path) as w:
        cam = w.add_topic("/camera/image_raw", T.IMAGE)
        for i, img in enumerate(frames):
            t = T0 + i * 33_333_333
            w.write_msg(cam, t, C.image_msg(w.typestore, t, "camera", img))
    return path


def eq1_kept(frames: list[np.ndarray], d_min: float, n: int) -> list[int]:
    """Eq. 1 in plain float64 NumPy: keep x if d_min <= mean MSE to the last n kept."""
    kept: list[int] = []
    for i, img in enumerate(frames):
        x = img.astype(np.float64)
        refs = [frames[j].astype(np.float64) for j in kept[-n:]]
        if not refs or d_min <= np.mean([np.mean((x - r) ** 2) for r in refs]):
            kept.append(i)
    return kept


def test_sweep_on_real_frames_matches_an_independent_eq1(frames: list[np.ndarray],
                                                        cube_bag: Path) -> None:
    values = [5, 25, 100]
    result = sweep(cube_bag, [f"similarity.d_min={','.join(map(str, values))}",
                              "similarity.n=1,2"])
    assert result.snapshots == {CAMERA: FRAMES}
    for point in result.points:
        d_min, n = point.settings["similarity.d_min"], point.settings["similarity.n"]
        assert point.entities[CAMERA].kept == len(eq1_kept(frames, d_min, n)), point.settings


def test_replay_and_fidelity_on_real_frames(frames: list[np.ndarray], cube_bag: Path,
                                           tmp_path: Path) -> None:
    d_min = 50.0
    policy = tmp_path / "mse50.toml"
    policy.write_text(f'name = "mse50"\n[[rule]]\nmatch = "Vision"\n'
                      f"[rule.online.similarity]\nd_min = {d_min}\nn = 1\n")
    report = replay(cube_bag, tmp_path / "kept.ltm", policy, fidelity=True)
    expected = eq1_kept(frames, d_min, 1)
    with open_ltm(tmp_path / "kept.ltm") as store:
        kept_times = store.times(CAMERA).tolist()
        # pixels come back byte-identical
        np.testing.assert_array_equal(store.latest(CAMERA)["image"], frames[expected[-1]])
    assert kept_times == [T0 + i * 33_333_333 for i in expected]
    assert report.fidelity is not None
    cam = report.fidelity.entity(CAMERA)
    assert (cam.kept, cam.forgotten, cam.no_standin) == (len(expected),
                                                         FRAMES - len(expected), 0)
    # with n = 1 a frame is forgotten only when it is closer than d_min to the last kept one,
    # which is exactly its stand-in: every stand-in distance is below d_min
    assert cam.standin["mse"].max is not None and cam.standin["mse"].max < d_min
    assert cam.standin["mse"].count == cam.forgotten
    # the same numbers from the two files, as `robolethe fidelity` computes them
    again = fidelity(cube_bag, tmp_path / "kept.ltm")
    assert again.entity(CAMERA).standin == cam.standin
