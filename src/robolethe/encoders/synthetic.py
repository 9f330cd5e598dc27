"""Synthetic ego-centric frames for tests and benchmarks of the image encoder.

A stand-in for head-camera episodes when the simulator is not at hand: a panoramic "room"
(muted walls with a floor band) holding distinctly coloured objects (discs, boxes,
triangles), seen through a camera that pans and bobs smoothly, so consecutive frames are
near-duplicates as they are at 30 Hz. Deterministic per seed.
"""

from __future__ import annotations

import cv2
import numpy as np

__all__ = ["synthetic_frames", "synthetic_room"]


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
    room = np.clip(base * shade[..., None], 0, 255).astype(np.uint8)
    room = np.ascontiguousarray(room)
    # Distinct, saturated hues so objects stand out from the muted room.
    hues = (np.arange(n_objects) * 180 / max(1, n_objects) + rng.uniform(0, 4)) % 180
    for i in range(n_objects):
        hsv = np.uint8([[[hues[i], rng.integers(170, 256), rng.integers(150, 256)]]])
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


def synthetic_frames(n: int, height: int = 240, width: int = 320, seed: int = 0,
                     n_objects: int = 40, speed: float = 1.0) -> np.ndarray:
    """Frames from a camera panning smoothly through a :func:`synthetic_room`.

    Args:
        n: number of frames.
        height, width: frame size in pixels.
        seed: seeds the room and the camera path.
        n_objects: coloured objects in the room.
        speed: pan speed; 1.0 crosses one frame width in about 120 frames.

    Returns:
        uint8 array ``(n, height, width, 3)`` RGB.
    """
    room = synthetic_room(height, width, n_objects, seed)
    rng = np.random.default_rng(seed + 1)
    ph, pw = room.shape[:2]
    t = np.arange(n, dtype=np.float64)
    # Sum of slow sinusoids: a camera that sweeps, pauses and turns back, never jumps.
    freqs = rng.uniform(0.5, 2.0, 3) / 1000 * speed
    phases = rng.uniform(0, 2 * np.pi, 3)
    pan = sum(np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs, phases)) / 3
    bob = np.sin(2 * np.pi * t * speed / 300 + phases[0])
    x0 = ((pan + 1) / 2 * (pw - width)).round().astype(int)
    y0 = ((bob + 1) / 2 * (ph - height)).round().astype(int)
    out = np.empty((n, height, width, 3), np.uint8)
    for i in range(n):
        out[i] = room[y0[i]:y0[i] + height, x0[i]:x0[i] + width]
    return out
