"""Polylines with arc-length coordinates: the one geometric primitive of the road network."""

from __future__ import annotations

import numpy as np
from mjdrive.utils.errors import UsageError


def wrap_angle(a):
    """Wrap angles to (-pi, pi]."""
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


class Polyline:
    """A 2-D polyline with cumulative arc length, projection and resampling."""

    def __init__(self, points):
        pts = np.asarray(points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) < 2:
            raise UsageError(f"a polyline needs an (N>=2, 2) array, got shape {pts.shape}")
        keep = np.concatenate([[True], np.linalg.norm(np.diff(pts, axis=0), axis=1) > 1e-9])
        self.points = pts[keep]
        seg = np.diff(self.points, axis=0)
        self.seg_len = np.linalg.norm(seg, axis=1)
        self.seg_dir = seg / self.seg_len[:, None]
        self.s = np.concatenate([[0.0], np.cumsum(self.seg_len)])
        self.headings = np.arctan2(self.seg_dir[:, 1], self.seg_dir[:, 0])

    @property
    def length(self) -> float:
        return float(self.s[-1])

    def local_coordinates(self, position, segments: slice | None = None):
        """Return (s, r, segment index) of the closest point; r > 0 is left of the direction."""
        p = np.asarray(position, dtype=np.float64)[:2]
        lo = 0 if segments is None else (segments.start or 0)
        a = self.points[:-1][segments] if segments is not None else self.points[:-1]
        d = self.seg_dir[segments] if segments is not None else self.seg_dir
        ln = self.seg_len[segments] if segments is not None else self.seg_len
        rel = p - a
        t = np.clip(np.einsum("ij,ij->i", rel, d), 0.0, ln)
        closest = a + d * t[:, None]
        dist2 = np.sum((p - closest) ** 2, axis=1)
        i = int(np.argmin(dist2))
        cross = d[i, 0] * rel[i, 1] - d[i, 1] * rel[i, 0]
        r = float(np.sqrt(dist2[i])) * (1.0 if cross >= 0 else -1.0)
        return float(self.s[lo + i] + t[i]), r, lo + i

    def lateral_offsets(self, points, segments: slice | None = None) -> np.ndarray:
        """Signed distance (left > 0) of each of (K, 2) points to the closest segment."""
        p = np.asarray(points, dtype=np.float64)[:, None, :2]
        seg = slice(None) if segments is None else segments
        a, d, ln = self.points[:-1][seg], self.seg_dir[seg], self.seg_len[seg]
        rel = p - a[None]
        t = np.clip(np.einsum("kij,ij->ki", rel, d), 0.0, ln)
        dist2 = np.sum((rel - d[None] * t[..., None]) ** 2, axis=-1)
        i = np.argmin(dist2, axis=1)
        k = np.arange(len(i))
        cross = d[i, 0] * rel[k, i, 1] - d[i, 1] * rel[k, i, 0]
        return np.sqrt(dist2[k, i]) * np.where(cross >= 0, 1.0, -1.0)

    def segment_window(self, s0: float, s1: float) -> slice:
        """The segments covering arc lengths [s0, s1] (one more each side), never empty: the
        `segments` argument of local_coordinates and lateral_offsets."""
        lo = max(0, int(np.searchsorted(self.s, s0)) - 1)
        hi = min(len(self.s) - 1, int(np.searchsorted(self.s, s1)) + 1)
        return slice(lo, max(hi, lo + 1))

    def heading_at(self, s: float) -> float:
        return float(self.headings_at(s))

    def headings_at(self, s):
        """Headings of the segments at arc lengths s (scalar or array), clamped to the ends."""
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.seg_len) - 1)
        return self.headings[i]

    def point_at(self, s):
        """Points at arc lengths s (scalar or array), clamped to the ends."""
        s = np.clip(np.asarray(s, dtype=np.float64), 0.0, self.length)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, len(self.seg_len) - 1)
        return self.points[i] + self.seg_dir[i] * (s - self.s[i])[..., None]

    def resample(self, n: int):
        """n points evenly spaced in arc length, ends included."""
        return self.point_at(np.linspace(0.0, self.length, n))


def bezier(p0, p1, p2, step: float = 1.0):
    """Quadratic Bezier from p0 to p2 with control point p1, sampled about every `step` metres."""
    p0, p1, p2 = (np.asarray(p, dtype=np.float64) for p in (p0, p1, p2))
    approx = np.linalg.norm(p1 - p0) + np.linalg.norm(p2 - p1)
    n = max(3, int(np.ceil(approx / step)) + 1)
    t = np.linspace(0.0, 1.0, n)[:, None]
    return (1 - t) ** 2 * p0 + 2 * (1 - t) * t * p1 + t**2 * p2
