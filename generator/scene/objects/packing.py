"""Spheres packed into a closed mesh: starting spots for the pieces dropped into a vessel
(contents.py) and air bubbles in a liquid (liquids.py). Candidate centres are drawn in the mesh,
each with its room (distance to the mesh's surface); a placed sphere takes room from the rest."""

from __future__ import annotations

import numpy as np
import trimesh


class Packing:
    """Candidate centres inside `mesh` and the room each has left (metres to the surface or to the
    nearest placed sphere)."""

    def __init__(self, mesh: trimesh.Trimesh, rng: np.random.Generator, candidates: int):
        lo, hi = mesh.bounds
        points = lo + rng.uniform(size=(candidates, 3)) * (hi - lo)
        self.points = points[mesh.contains(points)]
        # inside already: the unsigned distance (signed_distance would run the ray test again)
        self.room = trimesh.proximity.closest_point(mesh, self.points)[1] if len(self.points) else np.zeros(0)

    def sorted_by_height(self) -> Packing:
        order = np.argsort(self.points[:, 2], kind="stable")
        self.points, self.room = self.points[order], self.room[order]
        return self

    def fits(self, radius: float) -> np.ndarray:
        """Indices (in candidate order) where a sphere of `radius` fits."""
        return np.flatnonzero(self.room >= radius)

    def place(self, centre: np.ndarray, radius: float) -> None:
        self.room = np.minimum(self.room, np.linalg.norm(self.points - centre, axis=1) - radius)
