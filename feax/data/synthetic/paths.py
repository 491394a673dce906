"""Dense planar paths for the synthetic maps: curvature-profile integration, offsets, sampling.

A `Path` is a polyline sampled every `ds` metres of arc length with (x, y, heading, kappa) at each
sample. Roads, lanes, connectors and every vehicle's route are Paths; polygons are built from
lateral offsets of a Path. All lengths in metres, angles in radians, curvature in 1/m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import Sequence

import numpy as np

DS = 0.2  # m between path samples: fine enough that linear interpolation error is < 1 mm


@dataclass
class Path:
    """Arc-length sampled path.

    Attributes:
        xy: (M, 2) positions, metres.
        heading: (M,) unwrapped headings, radians.
        kappa: (M,) signed curvature, 1/m (positive turns left).
        ds: sample spacing, metres.
    """

    xy: np.ndarray
    heading: np.ndarray
    kappa: np.ndarray
    ds: float = DS

    @property
    def length(self) -> float:
        return (len(self.xy) - 1) * self.ds

    @cached_property
    def s(self) -> np.ndarray:
        return np.arange(len(self.xy)) * self.ds

    @classmethod
    def from_curvature(
        cls,
        start: Sequence[float],
        segments: Sequence[tuple[float, float]],
        ds: float = DS,
        smooth_m: float = 0.0,
    ) -> "Path":
        """Integrate a piecewise-constant curvature profile from a start pose.

        Segment boundaries are honoured exactly (the end pose is exact to < 1 mm); the output
        spacing is total_length / round(total_length / ds), i.e. within a hair of `ds`.

        Args:
            start: (x, y, heading) of the first sample.
            segments: (length m, curvature 1/m) pieces, driven in order.
            smooth_m: moving-average window on the curvature, metres (0: none). Smoothing keeps
                the total heading change (when the ends are straight) and turns curvature steps
                into linear ramps that a steering-rate-limited vehicle can follow.
        """
        lengths = np.array([max(0.0, float(l)) for l, _ in segments], np.float64)
        kaps = np.array([float(k) for _, k in segments], np.float64)
        total = float(lengths.sum())
        n = max(1, int(round(total / ds)))
        sub = 4
        h = total / (n * sub) if total > 0 else ds / sub
        # exact mean curvature per fine cell from the cumulative heading K(s) (piecewise linear)
        bounds = np.concatenate([[0.0], np.cumsum(lengths)])
        kcum = np.concatenate([[0.0], np.cumsum(lengths * kaps)])
        grid = np.arange(n * sub + 1) * h
        K = np.interp(grid, bounds, kcum)
        kc = np.diff(K) / h
        if smooth_m > 0 and len(kc) > 1:
            w = max(1, int(round(smooth_m / h)))
            pad = np.concatenate([np.full(w, kc[0]), kc, np.full(w, kc[-1])])
            c = np.cumsum(np.concatenate([[0.0], pad]))
            half = w // 2
            idx = np.arange(len(kc)) + w
            kc = (c[idx + half + 1] - c[idx + half + 1 - w]) / w
        x0, y0, h0 = map(float, start)
        heading = h0 + np.concatenate([[0.0], np.cumsum(kc * h)])
        mid = heading[:-1] + 0.5 * kc * h
        steps = np.stack([np.cos(mid), np.sin(mid)], -1) * h
        xy = np.concatenate([[[x0, y0]], np.array([x0, y0]) + np.cumsum(steps, 0)], 0)
        knode = np.concatenate([[kc[0]], 0.5 * (kc[1:] + kc[:-1]), [kc[-1]]])
        return cls(
            xy=xy[::sub].copy(),
            heading=heading[::sub].copy(),
            kappa=knode[::sub].copy(),
            ds=total / n if total > 0 else ds,
        )

    # ---------------------------------------------------------------------------- sampling
    def at(self, s: np.ndarray | float) -> np.ndarray:
        """(..., 3) (x, y, heading) at arc lengths `s` (clipped to the path), linear interpolation."""
        s = np.clip(np.asarray(s, np.float64), 0.0, self.length)
        f = s / self.ds
        i = np.minimum(f.astype(np.int64), len(self.xy) - 2)
        a = (f - i)[..., None]
        xy = self.xy[i] * (1 - a) + self.xy[i + 1] * a
        h = self.heading[i] * (1 - a[..., 0]) + self.heading[i + 1] * a[..., 0]
        return np.concatenate([xy, h[..., None]], -1)

    def kappa_at(self, s: np.ndarray | float) -> np.ndarray:
        s = np.clip(np.asarray(s, np.float64), 0.0, self.length)
        i = np.minimum((s / self.ds).astype(np.int64), len(self.xy) - 1)
        return self.kappa[i]

    def normal(self) -> np.ndarray:
        """(M, 2) left unit normals."""
        return self._normal

    @cached_property
    def _normal(self) -> np.ndarray:
        return np.stack([-np.sin(self.heading), np.cos(self.heading)], -1)

    def offset_points(self, d: np.ndarray | float, idx: np.ndarray | None = None) -> np.ndarray:
        """Points at lateral offset `d` (positive left) at sample indices `idx` (all when None)."""
        idx = np.arange(len(self.xy)) if idx is None else idx
        d = np.asarray(d, np.float64)
        d = d[idx] if d.ndim else d
        return self.xy[idx] + self._normal[idx] * (d[:, None] if d.ndim else d)

    def offset(self, d: float) -> "Path":
        """The parallel path at constant lateral offset `d` (positive left), resampled by arc length."""
        pts = self.offset_points(d)
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
        kap = self.kappa / np.maximum(1.0 - self.kappa * d, 1e-3)  # parallel curve: same heading
        n = max(1, int(round(cum[-1] / DS)))
        s = np.linspace(0.0, cum[-1], n + 1)
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)
        return Path(xy, np.interp(s, cum, self.heading), np.interp(s, cum, kap), cum[-1] / n)

    def sub(self, s0: float, s1: float) -> "Path":
        """The piece between arc lengths s0 and s1 (sample aligned)."""
        i0 = int(round(max(0.0, s0) / self.ds))
        i1 = int(round(min(self.length, s1) / self.ds))
        return Path(
            self.xy[i0 : i1 + 1].copy(), self.heading[i0 : i1 + 1].copy(), self.kappa[i0 : i1 + 1].copy(), self.ds
        )

    @classmethod
    def from_points(cls, pts: np.ndarray, ds: float = DS) -> "Path":
        """Resample a dense polyline uniformly by arc length (headings and curvature from chords)."""
        seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        keep = np.concatenate([[True], seg > 1e-9])
        pts, cum = pts[keep], np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
        n = max(1, int(round(cum[-1] / ds)))
        s = np.linspace(0.0, cum[-1], n + 1)
        xy = np.stack([np.interp(s, cum, pts[:, 0]), np.interp(s, cum, pts[:, 1])], -1)
        d = np.gradient(xy, axis=0)
        heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        step = cum[-1] / n
        kappa = np.gradient(heading) / step
        return cls(xy, heading, kappa, step)

    def concat(self, other: "Path", ds: float = DS) -> "Path":
        """This path followed by `other` (which starts where this one ends), resampled uniformly."""
        h = other.heading - other.heading[0] + self.heading[-1]  # keep the heading unwrapped
        s_all = np.concatenate([self.s, self.length + other.s[1:]])
        xy = np.concatenate([self.xy, other.xy[1:]])
        hh = np.concatenate([self.heading, h[1:]])
        kk = np.concatenate([self.kappa, other.kappa[1:]])
        total = s_all[-1]
        n = max(1, int(round(total / ds)))
        s = np.linspace(0.0, total, n + 1)
        return Path(
            np.stack([np.interp(s, s_all, xy[:, 0]), np.interp(s, s_all, xy[:, 1])], -1),
            np.interp(s, s_all, hh),
            np.interp(s, s_all, kk),
            total / n,
        )

    def project(self, xy: np.ndarray) -> np.ndarray:
        """Arc length of the nearest sample to each point (..., 2) -> (...)."""
        d = ((xy[..., None, :] - self.xy) ** 2).sum(-1)
        return d.argmin(-1) * self.ds


def boundary_indices(path: Path, s0: float, s1: float, sagitta_m: float = 0.02, max_chord_m: float = 8.0) -> np.ndarray:
    """Sample indices between s0 and s1 for a polygon boundary: chords short enough on curves
    that the polygon departs from the true curve by at most `sagitta_m` (c^2 / 8R)."""
    i0 = int(round(max(0.0, s0) / path.ds))
    i1 = int(round(min(path.length, s1) / path.ds))
    out = [i0]
    i = i0
    while i < i1:
        k = abs(float(path.kappa[i])) + 1e-9
        chord = min(max_chord_m, math.sqrt(8.0 * sagitta_m / k))
        step = max(1, int(chord / path.ds))
        i = min(i1, i + step)
        out.append(i)
    return np.asarray(out, np.int64)


def strip_polygon(path: Path, idx: np.ndarray, d_right: np.ndarray | float, d_left: np.ndarray | float) -> np.ndarray:
    """Ring (V, 2) of the strip between lateral offsets d_right < d_left over the samples `idx`.

    Offsets may vary along the path (arrays over all samples) for tapers. The ring runs along the
    right edge forwards and back along the left edge (counter-clockwise).
    """
    right = path.offset_points(d_right, idx)
    left = path.offset_points(d_left, idx)
    return np.concatenate([right, left[::-1]], 0)


def turn_segments(a: float, dtheta: float, radius: float, b: float) -> list[tuple[float, float]]:
    """Straight `a`, an arc turning by `dtheta` (left positive) at `radius`, straight `b`."""
    segs = []
    if a > 1e-6:
        segs.append((a, 0.0))
    if abs(dtheta) > 1e-9:
        segs.append((radius * abs(dtheta), math.copysign(1.0 / radius, dtheta)))
    if b > 1e-6:
        segs.append((b, 0.0))
    return segs
