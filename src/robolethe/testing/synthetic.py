"""A small, deterministic generated robot stream: camera frames and joint states.

The one stand-in for recorded episodes where the simulator would be too slow: the online
demo, the tests, the benchmarks, encoder training and the crash trials all draw from it.

A head camera looks around a panoramic "room" (muted walls over a floor band, holding
distinctly coloured discs, boxes and triangles). The robot alternates between still phases
(it watches the same view: frames differ only by sensor noise) and pans (the view moves a
little every frame, so consecutive frames are near-duplicates as they are at 30 Hz). Its
joints move while the camera pans and rest while it is still. Deterministic per seed.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from robolethe.episode import VISION_ID

__all__ = ["IMAGE_ID", "JOINTS_ID", "StreamConfig", "generate", "stream_times",
           "synthetic_frames", "synthetic_room"]

#: The camera entity (the simulator's head camera ID).
IMAGE_ID = VISION_ID
JOINTS_ID = "RobotState/Proprioception/robot/joints"

#: Frame rate :func:`synthetic_frames` samples its camera at.
FRAMES_HZ = 30.0


@dataclass(frozen=True)
class StreamConfig:
    """Parameters of the generated stream.

    Attributes:
        duration_s: length of the stream in seconds.
        width, height: camera resolution in pixels (at least 8 each).
        camera_hz, joints_hz: rates of the two streams.
        n_joints: joint vector length.
        phase_s: mean length of a still or panning phase, in seconds.
        noise: standard deviation of per-pixel sensor noise (0–255 scale); 0 for none.
        n_objects: coloured objects in the room.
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
    n_objects: int = 40
    seed: int = 0


def synthetic_room(height: int = 240, width: int = 320, n_objects: int = 40,
                   seed: int = 0) -> np.ndarray:
    """Render one panorama of a room, four frames wide and 1.25 frames high.

    Args:
        height, width: size of one camera frame in pixels (at least 8 each).
        n_objects: coloured objects placed in the room.
        seed: seeds layout and colours.

    Returns:
        uint8 array ``(round(1.25·height), 4·width, 3)`` RGB.

    Raises:
        ValueError: a size below 8 or a negative object count.
    """
    import cv2

    if height < 8 or width < 8 or n_objects < 0:
        raise ValueError(f"bad room size {height}×{width} or object count {n_objects}")
    rng = np.random.default_rng(seed)
    ph, pw = round(1.25 * height), 4 * width
    rows = np.linspace(0.0, 1.0, ph, dtype=np.float32)[:, None]
    cols = np.linspace(0.0, 1.0, pw, dtype=np.float32)[None, :]
    wall = np.array([150, 145, 135], np.float32)
    floor = np.array([110, 100, 90], np.float32)
    horizon = 0.6
    # Soft vertical shading and a faint horizontal wave keep the background from being flat,
    # which a real room never is.
    shade = (0.85 + 0.15 * np.cos(2 * np.pi * cols * 3)) * (0.9 + 0.1 * rows)
    is_floor = (rows > horizon).astype(np.float32)
    base = (wall * (1 - is_floor[..., None]) + floor * is_floor[..., None])
    room = np.ascontiguousarray(np.clip(base * shade[..., None], 0, 255).astype(np.uint8))
    # Distinct, saturated hues so objects stand out from the muted room.
    hues = (np.arange(n_objects) * 180 / max(1, n_objects) + rng.uniform(0, 4)) % 180
    for i in range(n_objects):
        hsv = np.array([[[hues[i], rng.integers(170, 256), rng.integers(150, 256)]]], np.uint8)
        color = tuple(int(c) for c in cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)[0, 0])
        r = int(rng.uniform(0.04, 0.1) * height)
        cx = int(rng.uniform(0.02, 0.98) * pw)
        cy = int(rng.uniform(horizon - 0.15, 0.95) * ph)
        kind = i % 3
        if kind == 0:
            cv2.circle(room, (cx, cy), r, color, -1, lineType=cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(room, (cx - r, cy - r), (cx + r, cy + int(0.6 * r)), color, -1)
        else:
            pts = np.array([[cx, cy - r], [cx - r, cy + r], [cx + r, cy + r]], np.int32)
            cv2.fillConvexPoly(room, pts, color, lineType=cv2.LINE_AA)
    return room


def stream_times(cfg: StreamConfig) -> tuple[np.ndarray, np.ndarray]:
    """The snapshot times of the stream, without generating it.

    Returns:
        (camera frame times, joint state times), int64 nanoseconds from 0.
    """
    return _times_ns(cfg.duration_s, cfg.camera_hz), _times_ns(cfg.duration_s, cfg.joints_hz)


def generate(cfg: StreamConfig = StreamConfig()
             ) -> Iterator[tuple[str, int, dict[str, np.ndarray]]]:
    """Yield ``(entity_id, time_ns, fields)`` for both streams, merged in time order.

    A frame and a joint state at the same time come frame first. Fields: ``image`` (uint8
    ``height×width×3`` RGB) for :data:`IMAGE_ID`, ``positions`` (float64 ``n_joints``,
    radians) for :data:`JOINTS_ID`.
    """
    cam_ns, joint_ns = stream_times(cfg)
    frames = _frames(cfg, cam_ns)
    edges, targets = _camera_plan(cfg)
    pan = np.interp(joint_ns / 1e9, edges, targets[:, 0]) / (3 * cfg.width)
    rng = np.random.default_rng(cfg.seed + 2)
    phases = rng.uniform(0, 2 * np.pi, cfg.n_joints)
    ci = ji = 0
    while ci < len(cam_ns) or ji < len(joint_ns):
        if ji >= len(joint_ns) or (ci < len(cam_ns) and cam_ns[ci] <= joint_ns[ji]):
            yield IMAGE_ID, int(cam_ns[ci]), {"image": next(frames)}
            ci += 1
        else:
            # Joint angles follow the camera's pan, so they rest when the camera does.
            q = 0.8 * np.sin(2 * np.pi * pan[ji] + phases) + rng.normal(0, 1e-4, cfg.n_joints)
            yield JOINTS_ID, int(joint_ns[ji]), {"positions": q}
            ji += 1


def synthetic_frames(n: int, height: int = 240, width: int = 320, seed: int = 0,
                     n_objects: int = 40, speed: float = 1.0) -> np.ndarray:
    """The camera frames alone, noise-free, as one array (for encoder training).

    Args:
        n: number of frames (the stream's camera at 30 Hz).
        height, width: frame size in pixels.
        seed: seeds the room and the camera path.
        n_objects: coloured objects in the room.
        speed: pan speed; 1.0 moves about one frame width in a pan of 120 frames.

    Returns:
        uint8 array ``(n, height, width, 3)`` RGB.
    """
    cfg = StreamConfig(duration_s=n / FRAMES_HZ, width=width, height=height,
                       camera_hz=FRAMES_HZ, phase_s=4.0 / speed, noise=0.0,
                       n_objects=n_objects, seed=seed)
    out = np.empty((n, height, width, 3), np.uint8)
    for i, frame in zip(range(n), _frames(cfg, stream_times(cfg)[0]), strict=False):
        out[i] = frame
    return out


def _times_ns(duration_s: float, rate_hz: float) -> np.ndarray:
    return np.round(np.arange(0, duration_s, 1 / rate_hz) * 1e9).astype(np.int64)


def _camera_plan(cfg: StreamConfig) -> tuple[np.ndarray, np.ndarray]:
    """Phase edges (s) and the camera's (x, y) offset into the room at each edge (pixels).

    Odd phases are still (the target repeats), even ones pan and tilt somewhere new; the
    offset moves linearly within a phase.
    """
    rng = np.random.default_rng(cfg.seed + 1)
    max_x, max_y = 3 * cfg.width, round(1.25 * cfg.height) - cfg.height
    edges = [0.0]
    while edges[-1] < cfg.duration_s:
        edges.append(edges[-1] + float(rng.uniform(0.5, 1.5)) * cfg.phase_s)
    targets = [(0.0, max_y / 2)]
    for k in range(1, len(edges)):
        targets.append(targets[-1] if k % 2 == 1
                       else (float(rng.uniform(0, max_x)), float(rng.uniform(0, max_y))))
    return np.array(edges), np.array(targets)


def _frames(cfg: StreamConfig, times_ns: np.ndarray) -> Iterator[np.ndarray]:
    """The camera's view of the room at each time, with sensor noise."""
    room = synthetic_room(cfg.height, cfg.width, cfg.n_objects, cfg.seed)
    edges, targets = _camera_plan(cfg)
    t = times_ns / 1e9
    xs = np.round(np.interp(t, edges, targets[:, 0])).astype(int)
    ys = np.round(np.interp(t, edges, targets[:, 1])).astype(int)
    noise = np.random.default_rng(cfg.seed + 3)
    for x, y in zip(xs, ys, strict=True):
        view = room[y:y + cfg.height, x:x + cfg.width]
        if cfg.noise <= 0:
            yield view.copy()
            continue
        frame = view.astype(np.int16) + noise.normal(0, cfg.noise, view.shape).astype(np.int16)
        yield np.clip(frame, 0, 255).astype(np.uint8)

