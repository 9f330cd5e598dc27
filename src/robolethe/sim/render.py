"""Rendering head-camera frames with pybullet's TinyRenderer, in worker processes.

Each worker builds the same scene in its own headless pybullet client and draws the frames
it is sent. A frame's inputs are complete (robot, person and object poses, the view
matrix), so the image is the same whichever worker draws it and in whatever order.

The visible pixel count per object comes from the same render's segmentation mask; it is
ground truth and never enters the memory.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.sim.assets import Models, load_pybullet
from robolethe.sim.robot import JOINT_NAMES, Person, Tiago
from robolethe.sim.scene import SceneHandles, build_scene, object_catalogue, room_layout

#: The Xtion's RGB camera: 45° vertical field of view (58° horizontal at 4:3).
VERTICAL_FOV_DEG = 45.0
NEAR_M = 0.05
FAR_M = 15.0
#: Fixed lighting, so that colours do not depend on where the camera looks: mostly ambient,
#: a soft light from above, no shadows (which would also cost render time).
LIGHT = dict(lightDirection=[0.35, 0.25, 1.0], lightColor=[1.0, 1.0, 1.0], lightDistance=8.0,
             shadow=0, lightAmbientCoeff=0.62, lightDiffuseCoeff=0.35, lightSpecularCoeff=0.03)

N_BASE, N_JOINTS, N_PERSON, N_VIEW = 3, len(JOINT_NAMES), 2, 16


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics of the rendered images (pixel centres at integer coordinates).

    Attributes:
        width, height: pixels.
        fx, fy, cx, cy: focal lengths and principal point, pixels.
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def for_resolution(cls, width: int, height: int) -> Camera:
        f = (height / 2) / math.tan(math.radians(VERTICAL_FOV_DEG) / 2)
        return cls(width, height, f, f, width / 2 - 0.5, height / 2 - 0.5)

    def to_json(self) -> dict[str, Any]:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy,
                "cx": self.cx, "cy": self.cy, "vertical_fov_deg": VERTICAL_FOV_DEG,
                "near_m": NEAR_M, "far_m": FAR_M,
                "frame": "optical: z forward, x right, y down; row 0 is the image top"}


def pack_frames(base: np.ndarray, joints: np.ndarray, person: np.ndarray,
                objects: np.ndarray, views: np.ndarray) -> np.ndarray:
    """One row of render inputs per frame: base, joints, person arm, object poses, view."""
    n = len(base)
    return np.concatenate([base, joints, person, objects.reshape(n, -1), views], axis=1)


class FrameRenderer:
    """Draws frames of one scene (one pybullet client).

    Args:
        models: prepared URDFs.
        n_objects: how many catalogue objects the scene holds.
        width, height: image size in pixels.
    """

    def __init__(self, models: Models, n_objects: int, width: int, height: int) -> None:
        pb = load_pybullet()

        self.pb = pb
        self.specs = object_catalogue(n_objects)
        self.scene: SceneHandles = build_scene(models, room_layout(), self.specs)
        c = self.scene.client
        self.tiago = Tiago(pb, c, self.scene.robot)
        self.person = Person(pb, c, self.scene.person)
        self.width, self.height = width, height
        self.projection = pb.computeProjectionMatrixFOV(
            VERTICAL_FOV_DEG, width / height, NEAR_M, FAR_M, physicsClientId=c)
        # Segmentation values are body IDs; map them to object index + 1 (0: not an object).
        ids = np.array(self.scene.objects)
        self.lut = np.zeros(int(max(ids.max(), self.scene.robot, self.scene.person)) + 2,
                            dtype=np.int32)
        self.lut[ids + 1] = np.arange(1, len(ids) + 1)
        self._last_objects: np.ndarray | None = None

    def close(self) -> None:
        self.pb.disconnect(physicsClientId=self.scene.client)

    def render(self, row: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Draw one frame.

        Args:
            row: the frame's inputs, as made by :func:`pack_frames`.

        Returns:
            (rgb [H, W, 3] uint8, visible pixels per object [N] int32,
            bounding boxes [N, 4] int16 as x0, y0, x1, y1 inclusive, -1 where not visible).
        """
        pb, c = self.pb, self.scene.client
        n = len(self.specs)
        i = 0
        base = row[i:i + N_BASE]
        i += N_BASE
        joints = row[i:i + N_JOINTS]
        i += N_JOINTS
        person = row[i:i + N_PERSON]
        i += N_PERSON
        objects = row[i:i + 7 * n].reshape(n, 7)
        i += 7 * n
        view = row[i:i + N_VIEW]
        self.tiago.set_state(base, joints)
        self.person.set_arm(person)
        changed = (np.ones(n, dtype=bool) if self._last_objects is None
                   else (objects != self._last_objects).any(axis=1))
        for k in np.flatnonzero(changed):
            pb.resetBasePositionAndOrientation(self.scene.objects[k], objects[k, :3].tolist(),
                                               objects[k, 3:].tolist(), physicsClientId=c)
        self._last_objects = objects.copy()
        _, _, rgba, _, seg = pb.getCameraImage(
            self.width, self.height, viewMatrix=view.tolist(), projectionMatrix=self.projection,
            renderer=pb.ER_TINY_RENDERER, physicsClientId=c, **LIGHT)
        rgb = np.ascontiguousarray(
            np.asarray(rgba, dtype=np.uint8).reshape(self.height, self.width, 4)[:, :, :3])
        labels = self.lut[np.asarray(seg, dtype=np.int64).reshape(self.height, self.width) + 1]
        pixels = np.bincount(labels.ravel(), minlength=n + 1)[1:].astype(np.int32)
        boxes = np.full((n, 4), -1, dtype=np.int16)
        for k in np.flatnonzero(pixels):
            mask = labels == k + 1
            cols = np.flatnonzero(mask.any(axis=0))
            rows = np.flatnonzero(mask.any(axis=1))
            boxes[k] = (cols[0], rows[0], cols[-1], rows[-1])
        return rgb, pixels, boxes


# --- worker-process plumbing ------------------------------------------------------------

_RENDERER: FrameRenderer | None = None


def init_worker(tiago_urdf: str, person_urdf: str, n_objects: int, width: int,
                height: int) -> None:
    """Process-pool initializer: build this worker's scene."""
    global _RENDERER
    _RENDERER = FrameRenderer(Models(Path(tiago_urdf), Path(person_urdf)), n_objects, width,
                              height)


def render_chunk(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Draw consecutive frames in a worker; returns stacked (rgb, pixels, boxes)."""
    assert _RENDERER is not None, "init_worker was not called"
    out = [_RENDERER.render(row) for row in rows]
    return (np.stack([o[0] for o in out]), np.stack([o[1] for o in out]),
            np.stack([o[2] for o in out]))
