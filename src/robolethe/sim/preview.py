"""Contact sheets: what the robot saw, as a grid of sampled head-camera frames."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from robolethe.sim.errors import SimError

LABEL_PX = 16
BACKGROUND = (24, 24, 24)


def _task_at(tasks: list[dict[str, Any]], t_s: float) -> str:
    for task in tasks:
        if task["start_s"] <= t_s < task["end_s"] or t_s == task["end_s"] == tasks[-1]["end_s"]:
            what = task.get("object") or task.get("place") or ""
            return f"{task['kind']} {what}".strip()
    return ""


def contact_sheet(images: list[np.ndarray], labels: list[str], columns: int = 6,
                  title: str = "") -> np.ndarray:
    """Tile frames into one RGB image with a label strip under each.

    Args:
        images: RGB uint8 frames, all the same size.
        labels: one text per frame.
        columns: tiles per row.
        title: a line across the top.

    Returns:
        The sheet, RGB uint8.
    """
    import cv2

    if not images:
        raise SimError("a contact sheet needs at least one frame")
    h, w = images[0].shape[:2]
    rows = -(-len(images) // columns)
    top = 22 if title else 0
    sheet = np.full((top + rows * (h + LABEL_PX), columns * w, 3), BACKGROUND, dtype=np.uint8)
    scale = 0.36 if w >= 240 else 0.3
    for k, (image, label) in enumerate(zip(images, labels, strict=False)):
        r, c = divmod(k, columns)
        y = top + r * (h + LABEL_PX)
        sheet[y:y + h, c * w:(c + 1) * w] = image
        cv2.putText(sheet, label[: max(8, w // 6)], (c * w + 3, y + h + LABEL_PX - 4),
                    cv2.FONT_HERSHEY_SIMPLEX, scale, (235, 235, 235), 1, cv2.LINE_AA)
    if title:
        cv2.putText(sheet, title, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255), 1,
                    cv2.LINE_AA)
    return sheet


def write_contact_sheet(episode_dir: str | Path, n_frames: int = 24, columns: int = 6,
                        out: str | Path | None = None) -> Path:
    """Write a contact sheet of ``n_frames`` evenly spaced frames of an episode.

    Args:
        episode_dir: the episode directory.
        n_frames: how many frames to show.
        columns: tiles per row.
        out: the PNG to write (default: ``contact_sheet.png`` in the episode directory).

    Returns:
        The PNG's path.

    Raises:
        SimError: if the directory holds no episode or the PNG cannot be written.
    """
    import cv2

    from robolethe.sim.episode import VISION_ID, load_episode_meta
    from robolethe.sim.layout import CONTACT_SHEET, RAW_LTM
    from robolethe.store import open_ltm

    if n_frames < 1 or columns < 1:
        raise SimError("n_frames and columns must be at least 1")
    episode_dir = Path(episode_dir)
    meta = load_episode_meta(episode_dir)
    images, labels = [], []
    with open_ltm(episode_dir / RAW_LTM) as ltm:
        times = ltm.times(VISION_ID)
        if len(times) == 0:
            raise SimError(f"{episode_dir} has no camera frames")
        picks = np.unique(np.linspace(0, len(times) - 1, min(n_frames, len(times))).round()
                          .astype(int))
        for i in picks:
            snap = ltm.at_or_after(VISION_ID, int(times[i]))
            if snap is None:  # a time the LTM itself listed a moment ago
                raise SimError(f"{episode_dir}: frame at {int(times[i])} ns vanished")
            images.append(snap["image"])
            t_s = snap.time_ns / 1e9
            labels.append(f"{t_s:6.1f}s {_task_at(meta.get('tasks', []), t_s)}")
    title = (f"seed {meta['seed']}  {meta['duration_s']:g} s  {meta['n_objects']} objects  "
             f"{meta['resolution'][0]}x{meta['resolution'][1]}  ({len(times)} frames)")
    sheet = contact_sheet(images, labels, columns, title)
    path = Path(out) if out is not None else episode_dir / CONTACT_SHEET
    if not cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR)):
        raise SimError(f"cannot write {path}")
    return path
