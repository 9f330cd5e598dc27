"""The household: a room with furniture, a person, and up to 40 household objects.

Everything here is data plus one builder, :func:`build_scene`, that every process (the
kinematics pass and each render worker) calls with the same arguments, so all of them hold
the same bodies under the same pybullet IDs.

Colour rule, for the later pixel-based detector: the room, the furniture, the robot and the
person are muted (HSV saturation at most about 0.25); every object is two-tone in saturated
colours, and no two objects share the same pair of colours (see :func:`object_catalogue`).
"""

from __future__ import annotations

import colorsys
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from robolethe.sim.assets import (
    PERSON_SKIN,
    PERSON_SKIN_LINKS,
    Models,
    connect_headless,
    load_pybullet,
)

RGBA = tuple[float, float, float, float]

# --- room -----------------------------------------------------------------------------------

#: Room interior, metres: x in [-ROOM_X, ROOM_X], y in [-ROOM_Y, ROOM_Y].
ROOM_X = 4.0
ROOM_Y = 3.0
WALL_HEIGHT = 2.6

FLOOR = (0.56, 0.53, 0.49, 1.0)
WALL = (0.80, 0.78, 0.74, 1.0)
CEILING = (0.86, 0.86, 0.84, 1.0)
WOOD_DARK = (0.42, 0.38, 0.34, 1.0)
WOOD = (0.52, 0.47, 0.42, 1.0)
WOOD_LIGHT = (0.62, 0.58, 0.52, 1.0)
CABINET = (0.70, 0.70, 0.68, 1.0)
WORKTOP = (0.36, 0.36, 0.37, 1.0)
FABRIC = (0.46, 0.48, 0.51, 1.0)
RUG = (0.50, 0.52, 0.55, 1.0)
DOCK = (0.32, 0.32, 0.33, 1.0)
WINDOW = (0.72, 0.76, 0.80, 1.0)

#: Height of the person model's pelvis frame: its soles then touch the floor.
PERSON_PELVIS_HEIGHT = 1.02


@dataclass(frozen=True)
class Block:
    """One box of furniture or room structure.

    Attributes:
        centre: world position of the box centre, metres.
        half: half extents, metres.
        rgba: colour.
    """

    centre: tuple[float, float, float]
    half: tuple[float, float, float]
    rgba: RGBA


@dataclass(frozen=True)
class Station:
    """Where the robot's base stands to work at a place.

    Attributes:
        x: base position, metres.
        y: base position, metres.
        yaw: heading, radians (0 faces +x).
    """

    x: float
    y: float
    yaw: float

    def pose(self) -> np.ndarray:
        return np.array([self.x, self.y, self.yaw])


@dataclass(frozen=True)
class Surface:
    """A horizontal area objects can stand on.

    Attributes:
        name: e.g. ``dining_table`` or ``shelf_2``.
        place: the place it belongs to (stations are per place).
        z: height of the top, metres.
        rect: usable area (x0, x1, y0, y1), metres, inset from the edges.
    """

    name: str
    place: str
    z: float
    rect: tuple[float, float, float, float]

    @property
    def area(self) -> float:
        x0, x1, y0, y1 = self.rect
        return (x1 - x0) * (y1 - y0)

    @property
    def centre(self) -> np.ndarray:
        x0, x1, y0, y1 = self.rect
        return np.array([(x0 + x1) / 2, (y0 + y1) / 2, self.z])


@dataclass(frozen=True)
class Place:
    """A named place in the room.

    Attributes:
        name: e.g. ``counter``.
        stations: where the robot may stand there.
        surfaces: names of the surfaces it offers (none for the dock).
        kind: ``table``, ``counter``, ``shelf``, ``handover`` or ``dock``.
    """

    name: str
    stations: tuple[Station, ...]
    surfaces: tuple[str, ...]
    kind: str


@dataclass(frozen=True)
class Layout:
    """The fixed room: furniture blocks, surfaces, places, the person.

    Attributes:
        blocks: every static box (walls, floor, furniture).
        footprints: furniture footprints for path planning (x0, x1, y0, y1).
        surfaces: by name.
        places: by name.
        person_xy_yaw: where the person stands and faces.
    """

    blocks: tuple[Block, ...]
    footprints: tuple[tuple[float, float, float, float], ...]
    surfaces: dict[str, Surface]
    places: dict[str, Place]
    person_xy_yaw: tuple[float, float, float]


def _table(cx: float, cy: float, sx: float, sy: float, h: float, rgba: RGBA,
           top: float = 0.04) -> list[Block]:
    """A table: a top and four legs."""
    blocks = [Block((cx, cy, h - top / 2), (sx / 2, sy / 2, top / 2), rgba)]
    leg = 0.03
    for dx in (-1, 1):
        for dy in (-1, 1):
            blocks.append(Block((cx + dx * (sx / 2 - 0.06), cy + dy * (sy / 2 - 0.06),
                                 (h - top) / 2), (leg, leg, (h - top) / 2), rgba))
    return blocks


def room_layout() -> Layout:
    """The household room (8 m × 6 m), the same for every seed.

    Returns:
        The layout.
    """
    half_pi = math.pi / 2
    blocks: list[Block] = [
        Block((0, 0, -0.02), (ROOM_X + 0.2, ROOM_Y + 0.2, 0.02), FLOOR),
        Block((0, 0, WALL_HEIGHT + 0.02), (ROOM_X + 0.2, ROOM_Y + 0.2, 0.02), CEILING),
        Block((0, ROOM_Y + 0.05, WALL_HEIGHT / 2), (ROOM_X + 0.1, 0.05, WALL_HEIGHT / 2), WALL),
        Block((0, -ROOM_Y - 0.05, WALL_HEIGHT / 2), (ROOM_X + 0.1, 0.05, WALL_HEIGHT / 2), WALL),
        Block((ROOM_X + 0.05, 0, WALL_HEIGHT / 2), (0.05, ROOM_Y + 0.1, WALL_HEIGHT / 2), WALL),
        Block((-ROOM_X - 0.05, 0, WALL_HEIGHT / 2), (0.05, ROOM_Y + 0.1, WALL_HEIGHT / 2), WALL),
        # A window on the west wall and a rug: large muted features that make views of
        # different parts of the room look different.
        Block((-ROOM_X + 0.005, 1.2, 1.45), (0.01, 0.8, 0.55), WINDOW),
        Block((-1.2, -1.6, 0.003), (1.0, 0.75, 0.003), RUG),
    ]
    footprints: list[tuple[float, float, float, float]] = []
    surfaces: dict[str, Surface] = {}
    places: dict[str, Place] = {}

    # Dining table, 1.6 × 0.9 m, 0.75 m high, in the north-west.
    blocks += _table(-2.0, 1.3, 1.6, 0.9, 0.75, WOOD)
    footprints.append((-2.8, -1.2, 0.85, 1.75))
    surfaces["dining_table"] = Surface("dining_table", "dining_table", 0.75,
                                       (-2.72, -1.28, 0.93, 1.67))
    places["dining_table"] = Place("dining_table", (
        Station(-2.4, 0.30, half_pi), Station(-1.6, 0.30, half_pi),
        Station(-2.0, 2.30, -half_pi)), ("dining_table",), "table")

    # Kitchen counter along the north wall, 2.6 × 0.6 m, 0.9 m high.
    blocks.append(Block((1.5, 2.7, 0.43), (1.3, 0.3, 0.43), CABINET))
    blocks.append(Block((1.5, 2.69, 0.88), (1.32, 0.32, 0.02), WORKTOP))
    footprints.append((0.18, 2.82, 2.37, 3.0))
    surfaces["counter"] = Surface("counter", "counter", 0.90, (0.3, 2.7, 2.45, 2.78))
    places["counter"] = Place("counter", (
        Station(0.9, 1.85, half_pi), Station(2.1, 1.85, half_pi)), ("counter",), "counter")

    # Shelf against the east wall: 1.6 m wide, 0.4 m deep, boards at 0.4, 0.8, 1.2 m.
    sx0, sx1, sy0, sy1 = 3.6, 4.0, -1.2, 0.4
    scx, scy = (sx0 + sx1) / 2, (sy0 + sy1) / 2
    for y in (sy0 + 0.015, sy1 - 0.015):
        blocks.append(Block((scx, y, 0.8), (0.2, 0.015, 0.8), WOOD_LIGHT))
    blocks.append(Block((sx1 - 0.01, scy, 0.8), (0.01, 0.8, 0.8), WOOD_LIGHT))
    for level, z in enumerate((0.4, 0.8, 1.2, 1.6), start=1):
        blocks.append(Block((scx, scy, z - 0.015), (0.2, 0.8, 0.015), WOOD_LIGHT))
        if z < 1.6:
            surfaces[f"shelf_{level}"] = Surface(f"shelf_{level}", "shelf", z,
                                                 (sx0 + 0.07, sx1 - 0.08, sy0 + 0.08, sy1 - 0.08))
    footprints.append((sx0, sx1, sy0, sy1))
    places["shelf"] = Place("shelf", (Station(3.0, -0.4, 0.0),),
                            ("shelf_1", "shelf_2", "shelf_3"), "shelf")

    # Coffee table in front of a sofa, south-west.
    blocks += _table(-1.2, -1.55, 1.0, 0.55, 0.42, WOOD_DARK)
    footprints.append((-1.7, -0.7, -1.83, -1.27))
    surfaces["coffee_table"] = Surface("coffee_table", "coffee_table", 0.42,
                                       (-1.63, -0.77, -1.74, -1.36))
    places["coffee_table"] = Place("coffee_table", (
        Station(-1.2, -0.78, -half_pi), Station(-2.2, -1.55, 0.0)), ("coffee_table",), "table")
    blocks.append(Block((-1.2, -2.6, 0.22), (1.0, 0.4, 0.22), FABRIC))      # sofa seat
    blocks.append(Block((-1.2, -2.9, 0.45), (1.0, 0.1, 0.45), FABRIC))      # sofa back
    footprints.append((-2.2, -0.2, -3.0, -2.2))

    # The hand-over corner in the south-east: a person and a side table beside them.
    blocks += _table(2.45, -2.45, 0.5, 0.5, 0.70, WOOD)
    footprints.append((2.2, 2.7, -2.7, -2.2))
    surfaces["side_table"] = Surface("side_table", "side_table", 0.70,
                                     (2.27, 2.63, -2.63, -2.27))
    places["side_table"] = Place("side_table", (Station(2.45, -1.65, -half_pi),),
                                 ("side_table",), "table")
    person = (1.55, -2.45, half_pi)
    footprints.append((1.25, 1.85, -2.75, -2.15))
    # The hand-over station is where TIAGo's hand meets the person's reaching hand; the
    # planner derives it from both models' kinematics (see tasks.Planner).
    places["handover"] = Place("handover", (), (), "handover")

    # The charging dock on the west wall; the robot idles there looking into the room.
    blocks.append(Block((-ROOM_X + 0.08, -0.6, 0.12), (0.06, 0.2, 0.12), DOCK))
    places["dock"] = Place("dock", (Station(-3.45, -0.6, 0.0),), (), "dock")

    return Layout(
        blocks=tuple(blocks), footprints=tuple(footprints), surfaces=surfaces,
        places=places, person_xy_yaw=person,
    )


# --- objects --------------------------------------------------------------------------------

#: The eight saturated hues (HSV hue in degrees). Listed so that index i and i + 4 are the
#: closest hue pairs (orange/yellow, red/magenta, blue/purple, green/cyan): object colour
#: pairs use offsets 1..3 only, so those four near pairs never form an object.
HUES: tuple[tuple[str, float], ...] = (
    ("orange", 30.0), ("red", 0.0), ("blue", 225.0), ("green", 120.0),
    ("yellow", 57.0), ("magenta", 315.0), ("purple", 272.0), ("cyan", 185.0),
)
NEUTRALS: dict[str, RGBA] = {"white": (0.95, 0.95, 0.95, 1.0), "black": (0.08, 0.08, 0.08, 1.0)}
CATEGORIES = ("cup", "box", "bottle", "fruit", "toy")


def hue_rgba(hue_deg: float) -> RGBA:
    """A saturated colour of the given hue (saturation 0.9, value 0.9)."""
    r, g, b = colorsys.hsv_to_rgb(hue_deg / 360.0, 0.9, 0.9)
    return (round(r, 4), round(g, 4), round(b, 4), 1.0)


@dataclass(frozen=True)
class Part:
    """One primitive of an object, in the object's frame (origin at the bottom centre).

    Attributes:
        shape: ``box`` (dims = half extents), ``cylinder`` (dims = radius, length) or
            ``cap`` (a sphere of radius dims[0] cut to heights dims[1]..dims[2] from its
            centre; sphere centre at ``offset``).
        dims: see ``shape``.
        offset: part centre in the object frame, metres.
        role: ``primary`` or ``secondary`` colour.
    """

    shape: str
    dims: tuple[float, ...]
    offset: tuple[float, float, float]
    role: str


@dataclass(frozen=True)
class ObjectSpec:
    """A household object.

    Attributes:
        name: unique, e.g. ``red_cup``.
        category: one of :data:`CATEGORIES`.
        primary: name of the main colour (most of the visible area).
        secondary: name of the second colour (a band, cap or head).
        primary_rgba: the main colour.
        secondary_rgba: the second colour.
        parts: geometry, first part primary.
        radius: footprint radius for placing (metres).
        height: metres.
    """

    name: str
    category: str
    primary: str
    secondary: str
    primary_rgba: RGBA
    secondary_rgba: RGBA
    parts: tuple[Part, ...]
    radius: float
    height: float

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name, "category": self.category,
            "primary": self.primary, "secondary": self.secondary,
            "primary_rgb": [round(c * 255) for c in self.primary_rgba[:3]],
            "secondary_rgb": [round(c * 255) for c in self.secondary_rgba[:3]],
            "footprint_radius_m": self.radius, "height_m": self.height,
        }


def _parts(category: str) -> tuple[tuple[Part, ...], float, float]:
    """Geometry per category: (parts, footprint radius, height). Household sizes."""
    if category == "cup":
        h, r = 0.11, 0.045
        return ((Part("cylinder", (r, h * 0.62), (0, 0, h * 0.31), "primary"),
                 Part("cylinder", (r, h * 0.38), (0, 0, h * 0.81), "secondary"),
                 Part("box", (0.008, 0.012, 0.035), (r + 0.008, 0, h * 0.55), "primary")),
                0.06, h)
    if category == "box":
        w, d, h = 0.17, 0.07, 0.24
        return ((Part("box", (w / 2, d / 2, h * 0.3), (0, 0, h * 0.3), "primary"),
                 Part("box", (w / 2, d / 2, h * 0.2), (0, 0, h * 0.8), "secondary")),
                0.095, h)
    if category == "bottle":
        r = 0.04
        return ((Part("cylinder", (r, 0.08), (0, 0, 0.04), "primary"),
                 Part("cylinder", (r, 0.07), (0, 0, 0.115), "secondary"),
                 Part("cylinder", (r, 0.05), (0, 0, 0.175), "primary"),
                 Part("cylinder", (0.017, 0.035), (0, 0, 0.2175), "primary"),
                 Part("cylinder", (0.02, 0.025), (0, 0, 0.2475), "secondary")),
                0.05, 0.26)
    if category == "fruit":
        r = 0.05
        return ((Part("cap", (r, -r, 0.35 * r), (0, 0, r), "primary"),
                 Part("cap", (r, 0.35 * r, r), (0, 0, r), "secondary")),
                0.055, 2 * r)
    if category == "toy":
        return ((Part("box", (0.045, 0.035, 0.055), (0, 0, 0.055), "primary"),
                 Part("cap", (0.04, -0.04, 0.04), (0, 0, 0.15), "secondary")),
                0.06, 0.19)
    raise ValueError(f"unknown category {category!r}")


def object_catalogue(n_objects: int = 40) -> list[ObjectSpec]:
    """The household's objects; the first ``n_objects`` of a fixed list of 40.

    Each of the 8 hues is the primary colour of 5 objects, one per category; its secondary
    colours are the hues 1, 2 and 3 places further in :data:`HUES`, white and black. So all
    40 colour pairs differ, even unordered. Objects are ordered so that any prefix (e.g. the
    23 of the real-robot variant) spreads over all hues and categories.

    Args:
        n_objects: 1..40.

    Returns:
        The object specifications.
    """
    if not 1 <= n_objects <= 40:
        raise ValueError(f"n_objects must be in 1..40, got {n_objects}")
    secondaries: list[int | str] = [1, 2, 3, "white", "black"]
    specs: list[ObjectSpec] = []
    for slot, sec in enumerate(secondaries):
        for i, (hue_name, hue) in enumerate(HUES):
            category = CATEGORIES[(slot + i) % len(CATEGORIES)]
            if isinstance(sec, int):
                sec_name, sec_hue = HUES[(i + sec) % len(HUES)]
                sec_rgba = hue_rgba(sec_hue)
            else:
                sec_name, sec_rgba = sec, NEUTRALS[sec]
            parts, radius, height = _parts(category)
            specs.append(ObjectSpec(
                name=f"{hue_name}_{category}", category=category, primary=hue_name,
                secondary=sec_name, primary_rgba=hue_rgba(hue), secondary_rgba=sec_rgba,
                parts=parts, radius=radius, height=height))
    return specs[:n_objects]


def initial_placement(specs: list[ObjectSpec], layout: Layout,
                      rng: np.random.Generator) -> dict[str, tuple[str, np.ndarray]]:
    """Put each object on a surface, at random but without overlaps.

    Args:
        specs: the objects.
        layout: the room.
        rng: the episode's random generator (seeded).

    Returns:
        name → (surface name, pose [x, y, z, qx, qy, qz, qw] of the object's bottom centre).
    """
    placed: dict[str, tuple[str, np.ndarray]] = {}
    surfaces = [s for s in layout.surfaces.values() if s.place != "side_table"]
    weights = np.array([s.area for s in surfaces])
    weights /= weights.sum()
    for spec in specs:
        for _ in range(200):
            surface = surfaces[int(rng.choice(len(surfaces), p=weights))]
            spot = free_spot(surface, spec.radius, placed_on(placed, surface.name, specs), rng)
            if spot is not None:
                yaw = rng.uniform(-math.pi, math.pi)
                placed[spec.name] = (surface.name, upright_pose(spot, yaw))
                break
        else:  # pragma: no cover - the room has room for far more than 40 objects
            raise RuntimeError(f"no free spot for {spec.name}")
    return placed


def placed_on(placed: dict[str, tuple[str, np.ndarray]], surface: str,
              specs: list[ObjectSpec]) -> list[tuple[np.ndarray, float]]:
    """(xy, radius) of the objects standing on ``surface``."""
    radius = {s.name: s.radius for s in specs}
    return [(pose[:2], radius[name]) for name, (where, pose) in placed.items() if where == surface]


def free_spot(surface: Surface, radius: float, occupied: list[tuple[np.ndarray, float]],
              rng: np.random.Generator, tries: int = 60) -> np.ndarray | None:
    """A random position on ``surface`` at least 2 cm clear of ``occupied``, or None."""
    x0, x1, y0, y1 = surface.rect
    for _ in range(tries):
        xy = np.array([rng.uniform(x0 + radius, x1 - radius),
                       rng.uniform(y0 + radius, y1 - radius)])
        if all(np.hypot(*(xy - other)) >= radius + r + 0.02 for other, r in occupied):
            return np.array([xy[0], xy[1], surface.z])
    return None


def upright_pose(position: np.ndarray, yaw: float) -> np.ndarray:
    """[x, y, z, qx, qy, qz, qw] of an object standing upright, turned by ``yaw``."""
    return np.array([position[0], position[1], position[2], 0.0, 0.0,
                     math.sin(yaw / 2), math.cos(yaw / 2)])


# --- building the pybullet scene -----------------------------------------------------------


@dataclass
class SceneHandles:
    """pybullet IDs of one built scene (identical in every process).

    Attributes:
        client: the physics client.
        robot: TIAGo's body ID.
        person: the person's body ID.
        objects: body ID per object, in catalogue order.
        static: IDs of the room's boxes.
    """

    client: int
    robot: int
    person: int
    objects: list[int]
    static: list[int] = field(default_factory=list)


def _cap_mesh(radius: float, z0: float, z1: float, segments: int = 20,
              rings: int = 8) -> tuple[list[list[float]], list[int]]:
    """A sphere zone between heights z0 < z1 (from the centre), closed by flat discs."""
    theta = np.linspace(0.0, 2 * np.pi, segments, endpoint=False)
    heights = np.linspace(z0, z1, rings + 1)
    ring_r = np.sqrt(np.clip(radius ** 2 - heights ** 2, 0.0, None))
    vertices = np.concatenate([
        np.stack([r * np.cos(theta), r * np.sin(theta), np.full(segments, z)], axis=1)
        for r, z in zip(ring_r, heights, strict=False)])
    j = np.arange(segments)
    jn = (j + 1) % segments
    faces = []
    for i in range(rings):
        a, b = i * segments + j, i * segments + jn
        c, d = (i + 1) * segments + j, (i + 1) * segments + jn
        faces += [np.stack([a, b, d], 1), np.stack([a, d, c], 1)]
    # Caps: a fan around a centre vertex at each end (needed where the zone is cut).
    bottom, top = len(vertices), len(vertices) + 1
    vertices = np.concatenate([vertices, [[0, 0, z0], [0, 0, z1]]])
    faces.append(np.stack([np.full(segments, bottom), jn, j], 1))
    last = rings * segments
    faces.append(np.stack([np.full(segments, top), last + j, last + jn], 1))
    return vertices.round(6).tolist(), np.concatenate(faces).astype(int).ravel().tolist()


def _visual(pb: Any, client: int, part: Part, rgba: RGBA,
            frame: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> int:
    kw = dict(rgbaColor=rgba, visualFramePosition=list(frame), physicsClientId=client)
    # pybullet is untyped: its shape ids are ints.
    if part.shape == "box":
        return int(pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(part.dims), **kw))
    if part.shape == "cylinder":
        return int(pb.createVisualShape(pb.GEOM_CYLINDER, radius=part.dims[0],
                                        length=part.dims[1], **kw))
    if part.shape == "cap":
        radius, z0, z1 = part.dims[:3]
        vertices, indices = _cap_mesh(radius, z0, z1)
        return int(pb.createVisualShape(pb.GEOM_MESH, vertices=vertices, indices=indices, **kw))
    raise ValueError(f"unknown part shape {part.shape!r}")


def _object_body(pb: Any, client: int, spec: ObjectSpec) -> int:
    def colour(part: Part) -> RGBA:
        return spec.primary_rgba if part.role == "primary" else spec.secondary_rgba

    first, rest = spec.parts[0], spec.parts[1:]
    # The body frame is the object's bottom centre, which is what its ground-truth pose
    # describes: the base visual is shifted up to its place, the other parts hang on fixed
    # joints at their offsets.
    base = _visual(pb, client, first, colour(first), first.offset)
    links = [_visual(pb, client, part, colour(part)) for part in rest]
    n = len(links)
    return int(pb.createMultiBody(
        baseMass=0, baseCollisionShapeIndex=-1, baseVisualShapeIndex=base,
        basePosition=[0, 0, -10],
        linkMasses=[0] * n, linkCollisionShapeIndices=[-1] * n, linkVisualShapeIndices=links,
        linkPositions=[list(p.offset) for p in rest],
        linkOrientations=[[0, 0, 0, 1]] * n, linkInertialFramePositions=[[0, 0, 0]] * n,
        linkInertialFrameOrientations=[[0, 0, 0, 1]] * n, linkParentIndices=[0] * n,
        linkJointTypes=[pb.JOINT_FIXED] * n, linkJointAxis=[[0, 0, 1]] * n,
        physicsClientId=client))


def build_scene(models: Models, layout: Layout, specs: list[ObjectSpec]) -> SceneHandles:
    """Connect a headless pybullet client and build the room, robot, person and objects.

    Args:
        models: prepared URDFs.
        layout: the room.
        specs: the objects, in catalogue order.

    Returns:
        The handles; objects start hidden below the floor until posed.
    """
    pb = load_pybullet()

    client = connect_headless()
    static = []
    for block in layout.blocks:
        shape = pb.createVisualShape(pb.GEOM_BOX, halfExtents=list(block.half),
                                     rgbaColor=block.rgba, physicsClientId=client)
        static.append(pb.createMultiBody(0, -1, shape, basePosition=list(block.centre),
                                         physicsClientId=client))
    robot = pb.loadURDF(str(models.tiago), useFixedBase=True, physicsClientId=client)
    px, py, pyaw = layout.person_xy_yaw
    # The Gepetto human is modelled y-up, facing +x; turn it upright and towards pyaw.
    orientation = pb.getQuaternionFromEuler([math.pi / 2, 0.0, pyaw])
    person = pb.loadURDF(str(models.person), basePosition=[px, py, PERSON_PELVIS_HEIGHT],
                         baseOrientation=orientation, useFixedBase=True,
                         physicsClientId=client)
    for joint in range(-1, pb.getNumJoints(person, physicsClientId=client)):
        name = (pb.getJointInfo(person, joint, physicsClientId=client)[12].decode()
                if joint >= 0 else "pelvis")
        if any(key in name for key in PERSON_SKIN_LINKS):
            pb.changeVisualShape(person, joint, rgbaColor=PERSON_SKIN, physicsClientId=client)
    objects = [_object_body(pb, client, spec) for spec in specs]
    return SceneHandles(client=client, robot=robot, person=person, objects=objects,
                        static=static)
