"""A small, deterministic generated robot stream: camera frames and joint states.

Used by the first demo, the tests and the benchmarks where a rendered episode would be too
slow. A camera looks at a wide generated panorama; the robot alternates between still phases
(it watches the same scene: frames differ only by sensor noise) and pans (frames change every
step), while its joints move during pans and rest during still phases.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator

import cv2
import numpy as np

IMAGE_ID = "Vision/ImageRGB/head_camera/rgb"
JOINTS_ID = "RobotState/Proprioception/robot/joints"


@dataclass(frozen=True)
class StreamConfig:
    """Parameters of the generated stream.

    Attributes:
        duration_s: length of the stream in seconds.
        width, height: camera resolution.
        camera_hz, joints_hz: rates of the two streams.
        n_joints: joint vector length.
        phase_s: mean length of a still or panning phase.
        noise: standard deviation of per-pixel sensor noise (0–255 scale).
        seed: everything is deterministic per seed.
    """

    duration_s: float = 20.0
    width: int = 160
    height: int = 120
    camera_hz: float = 30.0
    joints_hz: float = 100.0
    n_joints: int = 7
    phase_s: float = 2.0
    noise: float = 2.0
    seed: int = 0


def _panorama(cfg: StreamConfig, rng: np.random.Generator) -> np.ndarray:
    h, w = cfg.height, cfg.width * 6
    pano = np.empty((h, w, 3), np.uint8)
    pano[:] = (150, 140, 125)
    pano[int(h * 0.7):] = (110, 100, 90)  # floor
    for _ in range(60):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        x, y = int(rng.integers(0, w)), int(rng.integers(0, h))
        size = int(rng.integers(max(4, h // 20), max(6, h // 5)))
        if rng.random() < 0.5:
            cv2.rectangle(pano, (x, y), (x + size, y + size // 2 + 2), colour, -1)
        else:
            cv2.circle(pano, (x, y), size // 2, colour, -1)
    return cv2.GaussianBlur(pano, (3, 3), 0)


def _camera_path(cfg: StreamConfig, rng: np.random.Generator, times: np.ndarray) -> np.ndarray:
    """Horizontal camera offset (pixels into the panorama) at each time; still or panning."""
    max_x = cfg.width * 5
    edges = [0.0]
    while edges[-1] < cfg.duration_s:
        edges.append(edges[-1] + float(rng.uniform(0.5, 1.5)) * cfg.phase_s)
    targets = [0.0]
    for k in range(1, len(edges)):
        # Even phases are still (the target repeats), odd phases pan somewhere new.
        targets.append(targets[-1] if k % 2 == 1 else float(rng.uniform(0, max_x)))
    return np.interp(times, edges, targets)


def generate(cfg: StreamConfig = StreamConfig()) -> Iterator[tuple[str, int, dict[str, np.ndarray]]]:
    """Yield ``(entity_id, time_ns, fields)`` for both streams, merged in time order."""
    rng = np.random.default_rng(cfg.seed)
    pano = _panorama(cfg, rng)
    cam_t = np.arange(0, cfg.duration_s, 1 / cfg.camera_hz)
    joint_t = np.arange(0, cfg.duration_s, 1 / cfg.joints_hz)
    cam_x = _camera_path(cfg, rng, cam_t)
    joint_x = _camera_path(cfg, np.random.default_rng(cfg.seed), joint_t)
    phases = rng.uniform(0, 2 * np.pi, cfg.n_joints)
    noise_rng = np.random.default_rng(cfg.seed + 1)
    ci = ji = 0
    while ci < len(cam_t) or ji < len(joint_t):
        take_cam = ji >= len(joint_t) or (ci < len(cam_t) and cam_t[ci] <= joint_t[ji])
        if take_cam:
            x = int(round(cam_x[ci]))
            frame = pano[:, x:x + cfg.width].astype(np.int16)
            if cfg.noise > 0:
                frame += noise_rng.normal(0, cfg.noise, frame.shape).astype(np.int16)
            yield IMAGE_ID, int(round(cam_t[ci] * 1e9)), {
                "image": np.clip(frame, 0, 255).astype(np.uint8)}
            ci += 1
        else:
            # Joint angles follow the camera offset, so they rest when the camera does.
            s = joint_x[ji] / (cfg.width * 5)
            q = 0.8 * np.sin(2 * np.pi * s + phases) + noise_rng.normal(0, 1e-4, cfg.n_joints)
            yield JOINTS_ID, int(round(joint_t[ji] * 1e9)), {"positions": q}
            ji += 1
