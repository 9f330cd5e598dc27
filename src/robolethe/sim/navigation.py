"""Path planning for the mobile base on an occupancy grid of the room.

The base is a disc (PMB2, radius 0.27 m), so it may turn on the spot anywhere and the
planner only needs positions: A* on a 5 cm grid, then shortcuts by line of sight. Cells near
furniture cost more, so paths keep a comfortable distance where there is room to.
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from robolethe.sim.scene import ROOM_X, ROOM_Y, Layout

BASE_RADIUS = 0.27
CELL = 0.05
#: Cells within this distance of furniture or walls are forbidden (base radius + 2 cm).
HARD_CLEARANCE = BASE_RADIUS + 0.02
#: Cells within this distance cost extra, so paths keep away from furniture where they can.
SOFT_CLEARANCE = 0.50
#: Straight moves keep at least this clearance unless an end point stands closer.
PREFERRED_CLEARANCE = 0.35


class NavGrid:
    """Occupancy grid of the room with clearance costs.

    Args:
        layout: the room; its furniture footprints are the obstacles.
    """

    def __init__(self, layout: Layout) -> None:
        self.nx = int(round(2 * ROOM_X / CELL))
        self.ny = int(round(2 * ROOM_Y / CELL))
        xs = -ROOM_X + (np.arange(self.nx) + 0.5) * CELL
        ys = -ROOM_Y + (np.arange(self.ny) + 0.5) * CELL
        gx, gy = np.meshgrid(xs, ys, indexing="ij")
        # Distance from each cell centre to the nearest wall or furniture footprint.
        dist = np.minimum.reduce([gx + ROOM_X, ROOM_X - gx, gy + ROOM_Y, ROOM_Y - gy])
        for x0, x1, y0, y1 in layout.footprints:
            dx = np.maximum.reduce([x0 - gx, np.zeros_like(gx), gx - x1])
            dy = np.maximum.reduce([y0 - gy, np.zeros_like(gy), gy - y1])
            dist = np.minimum(dist, np.hypot(dx, dy))
        self.clearance = dist
        self.free = dist >= HARD_CLEARANCE
        self.cost = 1.0 + 3.0 * np.clip((SOFT_CLEARANCE - dist) / SOFT_CLEARANCE, 0.0, 1.0)

    def cell(self, xy: np.ndarray) -> tuple[int, int]:
        i = int(np.clip((xy[0] + ROOM_X) // CELL, 0, self.nx - 1))
        j = int(np.clip((xy[1] + ROOM_Y) // CELL, 0, self.ny - 1))
        return i, j

    def centre(self, cell: tuple[int, int]) -> np.ndarray:
        return np.array([-ROOM_X + (cell[0] + 0.5) * CELL, -ROOM_Y + (cell[1] + 0.5) * CELL])

    def clearance_at(self, xy: np.ndarray) -> float:
        """Distance from ``xy`` (metres) to the nearest obstacle, at grid resolution."""
        return float(self.clearance[self.cell(xy)])

    def is_free(self, xy: np.ndarray) -> bool:
        """Whether the base may stand at ``xy``."""
        return bool(self.free[self.cell(xy)])

    def _line_free(self, a: np.ndarray, b: np.ndarray, min_clearance: float) -> bool:
        n = max(2, int(math.ceil(np.linalg.norm(b - a) / (CELL / 2))) + 1)
        pts = a[None, :] + np.linspace(0.0, 1.0, n)[:, None] * (b - a)[None, :]
        i = np.clip(((pts[:, 0] + ROOM_X) // CELL).astype(int), 0, self.nx - 1)
        j = np.clip(((pts[:, 1] + ROOM_Y) // CELL).astype(int), 0, self.ny - 1)
        return bool((self.clearance[i, j] >= min_clearance).all())

    def plan(self, start: np.ndarray, goal: np.ndarray) -> list[np.ndarray]:
        """A collision-free polyline from ``start`` to ``goal`` (both [x, y], metres).

        Start and goal may lie closer to furniture than the grid allows (stations at a
        table): the path then leaves and enters along a straight line.

        Returns:
            Waypoints, first ``start``, last ``goal``.

        Raises:
            RuntimeError: if no path exists (a layout error).
        """
        start, goal = np.asarray(start, float)[:2], np.asarray(goal, float)[:2]
        if np.linalg.norm(goal - start) < 1e-6:
            return [start, goal]
        if self._line_free(start, goal, self._needed(start, goal)):
            return [start, goal]
        s, g = self._nearest_free(self.cell(start)), self._nearest_free(self.cell(goal))
        cells = self._astar(s, g)
        points = [start] + [self.centre(c) for c in cells] + [goal]
        return self._shortcut(points)

    def _nearest_free(self, cell: tuple[int, int]) -> tuple[int, int]:
        if self.free[cell]:
            return cell
        idx = np.argwhere(self.free)
        d = np.abs(idx - np.array(cell)).sum(axis=1)
        best = idx[int(np.argmin(d))]
        return int(best[0]), int(best[1])

    def _astar(self, start: tuple[int, int], goal: tuple[int, int]) -> list[tuple[int, int]]:
        steps = [(-1, 0, 1.0), (1, 0, 1.0), (0, -1, 1.0), (0, 1, 1.0),
                 (-1, -1, math.sqrt(2)), (-1, 1, math.sqrt(2)), (1, -1, math.sqrt(2)),
                 (1, 1, math.sqrt(2))]
        gx, gy = goal
        best = {start: 0.0}
        parent: dict[tuple[int, int], tuple[int, int]] = {}
        queue = [(math.hypot(start[0] - gx, start[1] - gy), 0.0, start)]
        while queue:
            _, g, node = heapq.heappop(queue)
            if node == goal:
                break
            if g > best.get(node, math.inf):
                continue
            for di, dj, length in steps:
                nxt = (node[0] + di, node[1] + dj)
                if not (0 <= nxt[0] < self.nx and 0 <= nxt[1] < self.ny) or not self.free[nxt]:
                    continue
                ng = g + length * float(self.cost[nxt])
                if ng < best.get(nxt, math.inf):
                    best[nxt] = ng
                    parent[nxt] = node
                    heapq.heappush(queue, (ng + math.hypot(nxt[0] - gx, nxt[1] - gy), ng, nxt))
        else:
            raise RuntimeError(f"no path from cell {start} to {goal}")
        path = [goal]
        while path[-1] != start:
            path.append(parent[path[-1]])
        return path[::-1]

    def _needed(self, a: np.ndarray, b: np.ndarray) -> float:
        """Clearance a straight move from a to b must keep: the comfortable distance, or
        what the ends themselves have if they stand closer (a station at a table)."""
        return min(PREFERRED_CLEARANCE, self.clearance_at(a), self.clearance_at(b)) - 0.005

    def _shortcut(self, points: list[np.ndarray]) -> list[np.ndarray]:
        """Greedy line-of-sight shortcuts of a grid path."""
        out = [points[0]]
        i = 0
        while i < len(points) - 1:
            j = len(points) - 1
            while j > i + 1 and not self._line_free(points[i], points[j],
                                                     self._needed(points[i], points[j])):
                j -= 1
            out.append(points[j])
            i = j
        return out
