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

    from robolethe.episode import CONTACT_SHEET, RAW_LTM, VISION_ID, load_episode_meta
    from robolethe.store import open_ltm

    if n_frames < 1 or columns < 1:
        raise SimError("n_frames and columns must be at least 1")
    episode_dir = Path(episode_dir)
    _check_image_name(Path(out) if out is not None else episode_dir / CONTACT_SHEET)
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
    _write_image(path, sheet)
    return path


def _check_image_name(path: Path) -> None:
    """Refuse, before any work, an output whose suffix OpenCV writes no image for.

    Raises:
        SimError: naming the path.
    """
    import cv2

    if not cv2.haveImageWriter(str(path)):
        raise SimError(f"cannot write {path}: not an image file name (use .png)")


def _write_image(path: Path, sheet: np.ndarray) -> None:
    """Write an RGB sheet as the image file ``path`` names (PNG, JPEG, ...).

    Raises:
        SimError: OpenCV has no writer for its suffix, or the file cannot be written.
    """
    import cv2

    _check_image_name(path)
    try:
        ok = cv2.imwrite(str(path), cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
    except cv2.error as err:
        raise SimError(f"cannot write {path}: {str(err).strip()}") from err
    if not ok:
        raise SimError(f"cannot write {path}")


#: Widest tile of an LTM's contact sheet: 640×480 camera frames are halved.
MAX_TILE_WIDTH = 320


def image_entities(ltm: Any) -> dict[str, str]:
    """Image entities of an open LTM with stored snapshots: entity text → its image field
    (the first, by name, of an entity with several)."""
    out = {}
    for e in ltm.entities():
        fields = sorted(name for name, spec in ltm.schema(e).items()
                        if spec.is_pixels and min(spec.shape[:2]) >= 4)
        if fields and ltm.count(e):
            out[str(e)] = fields[0]
    return out


def displayable(image: np.ndarray) -> np.ndarray:
    """Any stored image as RGB uint8 for a sheet: grey repeated, alpha dropped, depth (16-bit
    or float) scaled from its 1st to 99th percentile of valid (> 0) pixels, 0 staying black.
    """
    img = image[:, :, 0] if image.ndim == 3 and image.shape[2] == 1 else image
    if img.dtype != np.uint8:
        depth = np.nan_to_num(img.astype(np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        valid = depth[depth > 0]
        if valid.size:
            lo, hi = np.percentile(valid, [1, 99])
            scaled = (depth - lo) / max(float(hi - lo), 1e-9) * 254.0 + 1.0
            img = np.where(depth > 0, np.clip(scaled, 1, 255), 0).astype(np.uint8)
        else:
            img = np.zeros(depth.shape, np.uint8)
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    return np.ascontiguousarray(img[:, :, :3])


def write_ltm_contact_sheet(ltm_path: str | Path, n_frames: int = 24, columns: int = 6,
                            out: str | Path | None = None, entity: str | None = None) -> Path:
    """Write a contact sheet of any LTM with images (an ingested bag, a served memory's file).

    Args:
        ltm_path: the LTM file.
        n_frames: how many evenly spaced frames to show.
        columns: tiles per row.
        out: the PNG to write (default: ``LTM.contact_sheet.png`` beside the LTM).
        entity: the image entity; default: the LTM's one image entity.

    Returns:
        The PNG's path.

    Raises:
        SimError: no image entity, several (listed; choose one), or the PNG cannot be written.
        RoboletheError: the file is not an LTM (from the store).
    """
    import cv2

    from robolethe.recall import open_ltm  # with the decoder: images kept as latents are shown

    if n_frames < 1 or columns < 1:
        raise SimError("n_frames and columns must be at least 1")
    ltm_path = Path(ltm_path)
    if out is not None:
        _check_image_name(Path(out))
    with open_ltm(ltm_path) as ltm:
        found = image_entities(ltm)
        if entity is None:
            if not found:
                raise SimError(f"{ltm_path} holds no images")
            if len(found) > 1:
                raise SimError(f"{ltm_path} holds {len(found)} image entities: "
                               f"{', '.join(sorted(found))}; choose one with --entity")
            entity = next(iter(found))
        elif entity not in found:
            raise SimError(f"{ltm_path} has no image entity {entity} (its image entities: "
                           f"{', '.join(sorted(found)) or 'none'})")
        field = found[entity]
        times = ltm.times(entity)
        picks = np.unique(np.linspace(0, len(times) - 1, min(n_frames, len(times))).round()
                          .astype(int))
        start = int(times[0])
        images, labels = [], []
        for i in picks:
            snap = ltm.at_or_after(entity, int(times[i]))
            if snap is None:  # a time the LTM itself listed a moment ago
                raise SimError(f"{ltm_path}: {entity}@{int(times[i])} vanished")
            img = displayable(snap[field])
            if img.shape[1] > MAX_TILE_WIDTH:
                h = max(1, round(img.shape[0] * MAX_TILE_WIDTH / img.shape[1]))
                img = cv2.resize(img, (MAX_TILE_WIDTH, h), interpolation=cv2.INTER_AREA)
            images.append(img)
            rebuilt = " (decoded)" if field in snap.reconstructed else ""
            labels.append(f"+{(snap.time_ns - start) / 1e9:.1f}s{rebuilt}")
        shape = ltm.schema(entity)[field].shape
    title = (f"{entity}  {shape[1]}x{shape[0]}  ({len(times)} frames, times from the first)")
    sheet = contact_sheet(images, labels, columns, title)
    path = Path(out) if out is not None else ltm_path.with_name(ltm_path.name +
                                                                ".contact_sheet.png")
    _write_image(path, sheet)
    return path
