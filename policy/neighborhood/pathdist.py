"""Distance to the goal along free paths at the flight altitude, for reward shaping.

Seed 003 rewards each step with ``-1 + delta d_goal``, the straight-line distance gained. In
the neighbourhood the straight line to the goal runs through the central houses, so that
shaping pulls the learner against the first house's wall, where it hovers (a local optimum the
paper's 48 h of training could explore out of, a 30 min budget cannot). ``shaping="path"``
(:class:`~policy.neighborhood.env.EnvConfig`) measures ``d_goal`` along the free space instead:
the shortest 8-connected path on a ``cell_m`` grid of the fenced area, through cells at least
``clearance_m`` from every static obstacle. The state keeps the straight-line distance and
angles; only the shaping term changes.
"""
from __future__ import annotations

import heapq
import math

import numpy as np

from sitl.referee import StaticGeometry


class PathDistance:
    """``d(p)``: path distance (m) from a horizontal position to the goal."""

    def __init__(self, static: StaticGeometry, limits: np.ndarray, goal_ned_m: np.ndarray,
                 altitude_down_m: float, clearance_m: float, cell_m: float = 0.5):
        self.n0, self.e0, self.cell = float(limits[0]), float(limits[2]), float(cell_m)
        nn_ = int(math.ceil((limits[1] - limits[0]) / cell_m)) + 1
        ne = int(math.ceil((limits[3] - limits[2]) / cell_m)) + 1
        free = np.zeros((nn_, ne), bool)
        for i in range(nn_):
            for j in range(ne):
                p = np.array([self.n0 + i * cell_m, self.e0 + j * cell_m, altitude_down_m])
                free[i, j] = static.distances(p).min(initial=math.inf) >= clearance_m
        dist = self.dist = np.full((nn_, ne), math.inf)
        gi, gj = self._cell(goal_ned_m)
        dist[gi, gj] = 0.0
        heap = [(0.0, gi, gj)]
        steps = [(di, dj, cell_m * math.hypot(di, dj)) for di in (-1, 0, 1) for dj in (-1, 0, 1)
                 if di or dj]
        while heap:  # Dijkstra on the free cells
            d, i, j = heapq.heappop(heap)
            if d > dist[i, j]:
                continue
            for di, dj, w in steps:
                a, b = i + di, j + dj
                if 0 <= a < nn_ and 0 <= b < ne and free[a, b] and d + w < dist[a, b]:
                    dist[a, b] = d + w
                    heapq.heappush(heap, (d + w, a, b))
        for _ in range(4):  # cells next to obstacles take their free neighbours' distance
            pad = np.pad(dist, 1, constant_values=math.inf)
            near = np.min([pad[1 + di:1 + di + nn_, 1 + dj:1 + dj + ne] + cell_m
                           for di in (-1, 0, 1) for dj in (-1, 0, 1)], axis=0)
            dist = np.where(np.isfinite(dist), dist, near)
        self.dist = dist

    def _cell(self, p) -> tuple[int, int]:
        i = int(round((float(p[0]) - self.n0) / self.cell))
        j = int(round((float(p[1]) - self.e0) / self.cell))
        return (min(max(i, 0), self.dist.shape[0] - 1), min(max(j, 0), self.dist.shape[1] - 1))

    def __call__(self, p_ned_m) -> float:
        """Path distance at the nearest grid cell (the straight line within the goal's cell)."""
        d = float(self.dist[self._cell(p_ned_m)])
        return d if math.isfinite(d) else 200.0
