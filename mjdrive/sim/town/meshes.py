"""Merging static geometry into a few meshes: draw calls, not buildings, decide frame cost."""

from __future__ import annotations

import numpy as np


def _fmt(values) -> str:
    # Fixed formatting keeps the generated MJCF byte-identical for the same spec.
    return " ".join(f"{v:.3f}" for v in np.asarray(values, dtype=np.float64).ravel())


class MeshBuilder:
    """Accumulates textured quads and boxes into one MJCF mesh."""

    def __init__(self, uv_scale: float = 1.0):
        self.uv_scale = uv_scale
        self.vertices: list[np.ndarray] = []
        self.uvs: list[np.ndarray] = []
        self.faces: list[tuple[int, int, int]] = []
        self._n = 0

    def __len__(self):
        return len(self.faces)

    def quad(self, corners, uv=None):
        """A planar quad; corners (4, 3) counter-clockwise seen from the side it faces."""
        c = np.asarray(corners, dtype=np.float64)
        if uv is None:  # planar projection in world units: tiles textures seamlessly
            uv = c[:, :2] / self.uv_scale
        self.vertices.extend(c)
        self.uvs.extend(np.asarray(uv, dtype=np.float64))
        n = self._n
        self.faces += [(n, n + 1, n + 2), (n, n + 2, n + 3)]
        self._n += 4

    def flat_rect(self, x0, y0, x1, y1, z):
        self.quad([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]])

    def oriented_rect(self, center, direction, length, width, z):
        """A flat rectangle of `length` along unit `direction` and `width` across it."""
        c, d = np.asarray(center, dtype=np.float64), np.asarray(direction, dtype=np.float64)
        n = np.array([-d[1], d[0]])
        hl, hw = d * length / 2, n * width / 2
        pts = [c - hl - hw, c + hl - hw, c + hl + hw, c - hl + hw]
        self.quad([[p[0], p[1], z] for p in pts])

    def box(self, lo, hi, uv_scale=None, bottom: bool = False):
        """An axis-aligned box with outward faces; side textures wrap around horizontally."""
        (x0, y0, z0), (x1, y1, z1) = lo, hi
        s = uv_scale or self.uv_scale
        sides = [  # (corners ccw from outside), horizontal extent for uv
            ([[x0, y0, z0], [x1, y0, z0], [x1, y0, z1], [x0, y0, z1]], x1 - x0),  # south
            ([[x1, y0, z0], [x1, y1, z0], [x1, y1, z1], [x1, y0, z1]], y1 - y0),  # east
            ([[x1, y1, z0], [x0, y1, z0], [x0, y1, z1], [x1, y1, z1]], x1 - x0),  # north
            ([[x0, y1, z0], [x0, y0, z0], [x0, y0, z1], [x0, y1, z1]], y1 - y0),  # west
        ]
        h = z1 - z0
        for corners, span in sides:
            self.quad(corners, uv=[[0, 0], [span / s, 0], [span / s, h / s], [0, h / s]])
        self.quad([[x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])  # top
        if bottom:
            self.quad([[x0, y0, z0], [x0, y1, z0], [x1, y1, z0], [x1, y0, z0]])

    def invert(self):
        """Flip every face, so a closed mesh is seen from inside."""
        self.faces = [(a, c, b) for a, b, c in self.faces]

    def to_xml(self, name: str, flat: bool) -> str:
        v = np.array(self.vertices)
        uv = np.array(self.uvs)
        inertia = ' inertia="shell"' if flat else ""
        return (
            f'<mesh name="{name}"{inertia} vertex="{_fmt(v)}" texcoord="{_fmt(uv)}" '
            f'face="{" ".join(f"{a} {b} {c}" for a, b, c in self.faces)}"/>'
        )
