"""Robot and person models from ``example-robot-data``, made ready for TinyRenderer.

The URDFs in ``example-robot-data`` name their meshes ``package://example-robot-data/...``
and carry high-polygon visual meshes (TIAGo's about 100k triangles). pybullet's TinyRenderer
transforms every triangle of every body for every frame, so at full detail the robot alone
costs more per frame than the whole room (benchmarks/RESULTS.md, "Simulator").
:func:`prepare_models` therefore writes, into a working folder, a copy of each URDF that

* points at absolute mesh paths (pybullet does not resolve ``package://``),
* uses visual meshes simplified by vertex clustering (:func:`cluster_decimate`),
* has no collision geometry (robolethe drives everything kinematically), and
* has saturated colours muted (TIAGo's orange base ring, the person's RGB limbs), so that
  only the household objects are strongly coloured and a pixel-based detector cannot
  confuse the robot or the person with an object.

Everything here is a pure function of the installed package files, so every render worker
that calls it builds byte-identical models.
"""

from __future__ import annotations

import contextlib
import ctypes
import hashlib
import importlib.metadata
import os
import struct
import sys
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from robolethe.sim.errors import SimError

#: Edge of the clustering grid, in metres in the model's frame (after the URDF's mesh scale).
#: 8 mm is about 2 px at 1 m in a 320×240 head-camera image: invisible on the arm, which the
#: camera sees up close. The person stands a metre or more away and the base and wheels are
#: at most glimpsed at the image's lower edge, so they get a coarser grid.
CLUSTER_CELL_M = 0.008
COARSE_CELL_M = 0.025
#: TIAGo meshes that get the coarse grid (file stems).
TIAGO_COARSE = ("base", "wheel", "caster_1", "caster_2", "antenna", "base_ring", "torso_fix")

#: Colours replaced in the rendered models (URDF material name → RGBA). Muted greys and a
#: dull skin tone: saturation at most 0.25, below every household object's.
TIAGO_RECOLOUR = {
    "Orange": (0.55, 0.52, 0.50, 1.0),
}
PERSON_COLOURS = {
    "body_color": (0.42, 0.45, 0.50, 1.0),      # shirt, grey-blue
    "body_color_R": (0.30, 0.30, 0.32, 1.0),    # right limbs: dark trousers / sleeve
    "body_color_L": (0.30, 0.30, 0.32, 1.0),
}
PERSON_SKIN = (0.72, 0.64, 0.58, 1.0)
#: Person links that show skin rather than clothes.
PERSON_SKIN_LINKS = ("head", "neck", "hand")


@contextlib.contextmanager
def _c_output_silenced() -> Iterator[None]:
    """Send what C code writes on stdout and stderr to /dev/null meanwhile."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        os.dup2(devnull, 2)
        yield
        # C's stdio may buffer what it printed; flush it into /dev/null before restoring.
        ctypes.CDLL(None).fflush(None)
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in (*saved, devnull):
            os.close(fd)


def load_pybullet() -> Any:
    """Import pybullet without the build-date banner it prints on stdout (it would
    clutter the CLI's output).

    Returns:
        The ``pybullet`` module.
    """
    if "pybullet" not in sys.modules:
        with _c_output_silenced():
            import pybullet  # noqa: F401
    return sys.modules["pybullet"]


def connect_headless() -> int:
    """A new headless (DIRECT) pybullet client.

    Returns:
        The physics client ID.
    """
    pb = load_pybullet()
    return int(pb.connect(pb.DIRECT))


@dataclass(frozen=True)
class Models:
    """Paths of the prepared URDFs.

    Attributes:
        tiago: TIAGo (PAL Robotics) with simplified visuals.
        person: the Gepetto human model, in muted colours.
    """

    tiago: Path
    person: Path


def robots_dir() -> Path:
    """The ``robots`` folder of the installed ``example-robot-data`` package.

    Raises:
        SimError: if the package is not installed or lacks the folder.
    """
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError as err:
        raise SimError(
            "the simulator needs the 'example-robot-data' package (pip install "
            "example-robot-data)"
        ) from err
    path = Path(str(dist.locate_file("cmeel.prefix/share/example-robot-data/robots")))
    if not (path / "tiago_description" / "robots" / "tiago.urdf").is_file():
        raise SimError(f"example-robot-data at {path} has no tiago_description/robots/tiago.urdf")
    return path


def read_stl(path: Path) -> np.ndarray:
    """Read an STL file (binary or ASCII).

    Args:
        path: the file.

    Returns:
        float64 array [n_triangles, 3 vertices, 3 coordinates].
    """
    data = path.read_bytes()
    if len(data) >= 84:
        (n,) = struct.unpack_from("<I", data, 80)
        if 84 + 50 * n == len(data):
            records = np.frombuffer(data, dtype=np.uint8, count=50 * n, offset=84)
            # Each record: normal (3 float32), 3 vertices (9 float32), 2 attribute bytes.
            floats = records.reshape(n, 50)[:, 12:48].copy().view("<f4")
            return floats.reshape(n, 3, 3).astype(np.float64)
    words = data.decode("ascii", errors="replace").split()
    coords: list[float] = []
    for i, word in enumerate(words):
        if word == "vertex":
            coords.extend(float(w) for w in words[i + 1:i + 4])
    if not coords or len(coords) % 9:
        raise SimError(f"cannot read STL mesh {path}")
    return np.asarray(coords, dtype=np.float64).reshape(-1, 3, 3)


def cluster_decimate(triangles: np.ndarray, cell: float) -> tuple[np.ndarray, np.ndarray]:
    """Simplify a triangle soup by vertex clustering (Rossignac & Borrel 1993).

    Vertices falling into one cubic grid cell merge into their mean; triangles whose corners
    merged collapse and are dropped, as are duplicates. Winding is kept, so outward normals
    stay outward.

    Args:
        triangles: float array [n, 3, 3].
        cell: grid edge, in the mesh's units.

    Returns:
        (vertices [m, 3] float64, faces [k, 3] int64 indices into vertices).
    """
    corners = triangles.reshape(-1, 3)
    keys = np.floor(corners / cell).astype(np.int64)
    _, cluster, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    cluster = cluster.reshape(-1)
    sums = np.zeros((counts.size, 3))
    np.add.at(sums, cluster, corners)
    vertices = sums / counts[:, None]
    faces = cluster.reshape(-1, 3)
    keep = ((faces[:, 0] != faces[:, 1]) & (faces[:, 1] != faces[:, 2])
            & (faces[:, 0] != faces[:, 2]))
    faces = faces[keep]
    # The same triangle with either winding is a duplicate; keep the first.
    _, first = np.unique(np.sort(faces, axis=1), axis=0, return_index=True)
    faces = faces[np.sort(first)]
    used, remap = np.unique(faces.reshape(-1), return_inverse=True)
    return vertices[used], remap.reshape(-1, 3)


def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a Wavefront OBJ with one flat normal per face.

    Args:
        path: output file.
        vertices: [m, 3].
        faces: [k, 3] zero-based indices.
    """
    a, b, c = (vertices[faces[:, i]] for i in range(3))
    normals = np.cross(b - a, c - a)
    lengths = np.linalg.norm(normals, axis=1, keepdims=True)
    normals = np.divide(normals, lengths, out=np.zeros_like(normals), where=lengths > 0)
    lines = ["# simplified by robolethe.sim.assets.cluster_decimate"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in vertices]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in normals]
    lines += [f"f {i + 1}//{n + 1} {j + 1}//{n + 1} {k + 1}//{n + 1}"
              for n, (i, j, k) in enumerate(faces)]
    path.write_text("\n".join(lines) + "\n")


def _mesh_scale(mesh: ET.Element) -> float:
    scale = [float(s) for s in mesh.get("scale", "1 1 1").split()]
    return float(min(scale))


def _simplify_urdf(source: Path, robots: Path, out_dir: Path, stem: str,
                   recolour: dict[str, tuple[float, float, float, float]],
                   coarse: tuple[str, ...] | None) -> Path:
    """Rewrite one URDF as described in the module docstring; return the new file."""
    tree = ET.parse(source)
    root = tree.getroot()
    mesh_dir = out_dir / f"{stem}_meshes"
    mesh_dir.mkdir(parents=True, exist_ok=True)
    for tag in ("gazebo", "transmission"):
        for element in root.findall(tag):
            root.remove(element)
    for material in root.iter("material"):
        colour = material.find("color")
        name = material.get("name")
        if colour is not None and name is not None and name in recolour:
            colour.set("rgba", " ".join(f"{v:g}" for v in recolour[name]))
    for link in root.findall("link"):
        if link.find("inertial") is None:
            # pybullet warns on stdout for every link without one; the mass is never used.
            inertial = ET.SubElement(link, "inertial")
            ET.SubElement(inertial, "mass", value="0.01")
            ET.SubElement(inertial, "inertia", ixx="1e-5", ixy="0", ixz="0", iyy="1e-5",
                          iyz="0", izz="1e-5")
        for collision in link.findall("collision"):
            link.remove(collision)
        for visual in link.findall("visual"):
            mesh = visual.find("geometry/mesh")
            if mesh is None:
                continue
            name = mesh.get("filename", "")
            rel = name.removeprefix("package://example-robot-data/robots/")
            path = robots / rel
            if path.suffix.lower() != ".stl":
                # Only the Xtion's housing is a COLLADA visual; it sits behind the camera's
                # near plane and is never seen.
                link.remove(visual)
                continue
            target = mesh_dir / (path.stem + f"_{hashlib.sha1(rel.encode()).hexdigest()[:6]}.obj")
            if not target.exists():
                cell = COARSE_CELL_M if coarse is None or path.stem in coarse else CLUSTER_CELL_M
                vertices, faces = cluster_decimate(read_stl(path), cell / _mesh_scale(mesh))
                write_obj(target, vertices, faces)
            mesh.set("filename", str(target))
    out = out_dir / f"{stem}.urdf"
    tree.write(out, encoding="unicode")
    return out


def prepare_models(work_dir: Path) -> Models:
    """Write the render-ready robot and person URDFs into ``work_dir``.

    Args:
        work_dir: an existing folder (a temporary one per simulation run).

    Returns:
        The paths of the prepared models.

    Raises:
        SimError: if ``example-robot-data`` is missing or a mesh cannot be read.
    """
    robots = robots_dir()
    work_dir.mkdir(parents=True, exist_ok=True)
    tiago = _simplify_urdf(robots / "tiago_description/robots/tiago.urdf", robots, work_dir,
                           "tiago", TIAGO_RECOLOUR, TIAGO_COARSE)
    person = _simplify_urdf(robots / "human_description/robots/human.urdf", robots, work_dir,
                            "person", PERSON_COLOURS, None)
    return Models(tiago=tiago, person=person)


def finger_coupling() -> dict[str, tuple[str, float]]:
    """TIAGo's underactuated Hey5 fingers: virtual joint → (actuated joint, factor).

    The URDF's Gazebo plugins couple each passive finger joint to one actuated joint by a
    scale factor; the passive joint follows ``actuated / scale_factor``. Read from the
    installed URDF so the hand closes the way PAL's simulation closes it.

    Returns:
        Mapping from passive joint name to (actuated joint name, 1 / scale factor).
    """
    root = ET.parse(robots_dir() / "tiago_description/robots/tiago.urdf").getroot()
    coupling: dict[str, tuple[str, float]] = {}
    for plugin in root.iter("plugin"):
        if "underactuated_finger" not in plugin.get("filename", ""):
            continue
        actuated = (plugin.findtext("actuatedJoint") or "").strip()
        for virtual in plugin.findall("virtualJoint"):
            name = (virtual.findtext("name") or "").strip()
            scale = float(virtual.findtext("scale_factor") or 1.0)
            coupling[name] = (actuated, 1.0 / scale)
    return coupling
