"""The evaluation plots (curvature vs speed, grouped bars, subscores, speed buckets), OpenCV only.

Images are ``(H, W, 3)`` uint8 BGR arrays, as the BEV drawings (`feax.viz.bev`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import cv2
import numpy as np
from numpy.typing import ArrayLike

from feax.geometry.curvature import A_LAT_MAX, KAPPA_GEO
from feax.viz.bev import _FONT

PALETTE = (
    (200, 120, 40),
    (60, 160, 240),
    (80, 180, 80),
    (60, 60, 220),
    (180, 100, 180),
    (40, 190, 200),
    (140, 140, 140),
)


@dataclass
class _Axes:
    """Linear axes on a white canvas; data -> pixel mapping and the usual furniture."""

    width: int
    height: int
    xlim: tuple[float, float]
    ylim: tuple[float, float]
    margin: tuple[int, int, int, int] = (70, 20, 40, 55)  # left, right, top, bottom
    img: np.ndarray = field(init=False)

    def __post_init__(self) -> None:
        self.img = np.full((self.height, self.width, 3), 255, np.uint8)
        if self.xlim[1] <= self.xlim[0]:
            self.xlim = (self.xlim[0], self.xlim[0] + 1.0)
        if self.ylim[1] <= self.ylim[0]:
            self.ylim = (self.ylim[0], self.ylim[0] + 1.0)

    @property
    def box(self) -> tuple[int, int, int, int]:
        l, r, t, b = self.margin
        return l, t, self.width - r, self.height - b

    def px(self, x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
        x0, y0, x1, y1 = self.box
        u = x0 + (np.asarray(x, np.float64) - self.xlim[0]) / (self.xlim[1] - self.xlim[0]) * (x1 - x0)
        v = y1 - (np.asarray(y, np.float64) - self.ylim[0]) / (self.ylim[1] - self.ylim[0]) * (y1 - y0)
        return np.stack([u, v], -1)

    def frame(
        self,
        title: str,
        xlabel: str,
        ylabel: str,
        xticks: Sequence[float] | None = None,
        yticks: Sequence[float] | None = None,
        xticklabels: Sequence[str] | None = None,
    ) -> None:
        x0, y0, x1, y1 = self.box
        xticks = _nice_ticks(*self.xlim) if xticks is None else xticks
        yticks = _nice_ticks(*self.ylim) if yticks is None else yticks
        for yt in yticks:
            v = int(round(self.px(self.xlim[0], yt)[1]))
            cv2.line(self.img, (x0, v), (x1, v), (230, 230, 230), 1)
            lab = _fmt(yt)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.4, 1)
            cv2.putText(self.img, lab, (x0 - 6 - tw, v + 4), _FONT, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        for i, xt in enumerate(xticks):
            u = int(round(self.px(xt, self.ylim[0])[0]))
            cv2.line(self.img, (u, y1), (u, y1 + 4), (40, 40, 40), 1)
            lab = xticklabels[i] if xticklabels is not None else _fmt(xt)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.4, 1)
            cv2.putText(self.img, lab, (u - tw // 2, y1 + 18), _FONT, 0.4, (40, 40, 40), 1, cv2.LINE_AA)
        cv2.rectangle(self.img, (x0, y0), (x1, y1), (40, 40, 40), 1)
        (tw, _), _ = cv2.getTextSize(title, _FONT, 0.5, 1)
        cv2.putText(self.img, title, ((x0 + x1 - tw) // 2, y0 - 14), _FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
        (tw, _), _ = cv2.getTextSize(xlabel, _FONT, 0.45, 1)
        cv2.putText(self.img, xlabel, ((x0 + x1 - tw) // 2, self.height - 10), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        # vertical y label: draw on a strip and rotate
        (tw, th), _ = cv2.getTextSize(ylabel, _FONT, 0.45, 1)
        strip: np.ndarray = np.full((th + 8, tw + 4, 3), 255, np.uint8)
        cv2.putText(strip, ylabel, (2, th + 2), _FONT, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
        strip = cv2.rotate(strip, cv2.ROTATE_90_COUNTERCLOCKWISE)
        sh, sw = strip.shape[:2]
        top = max(0, (y0 + y1 - sh) // 2)
        sh = min(sh, self.height - top)
        self.img[top : top + sh, 4 : 4 + sw] = strip[:sh]

    def legend(self, items: Sequence[tuple[str, tuple[int, int, int]]], bottom: bool = False) -> None:
        x0, y0, x1, y1 = self.box
        widths = [cv2.getTextSize(n, _FONT, 0.4, 1)[0][0] for n, _ in items]
        left = x1 - 24 - max(widths, default=0) - 8
        # rising curves (learning curves) end top right: their legend goes bottom right
        first = y1 - 8 - 16 * (len(items) - 1) if bottom else y0 + 14
        for k, (name, colour) in enumerate(items):
            y = first + 16 * k
            cv2.rectangle(self.img, (left, y - 8), (left + 12, y + 2), colour, -1)
            cv2.putText(self.img, name, (left + 18, y + 1), _FONT, 0.4, (20, 20, 20), 1, cv2.LINE_AA)


def _nice_ticks(lo: float, hi: float, n: int = 5) -> list[float]:
    span = hi - lo
    raw = span / max(1, n)
    mag = 10 ** math.floor(math.log10(raw)) if raw > 0 else 1.0
    step = min((m * mag for m in (1, 2, 2.5, 5, 10) if m * mag >= raw), default=mag)
    start = math.ceil(lo / step) * step
    return [start + i * step for i in range(int(math.floor((hi - start) / step + 1e-9)) + 1)]


def _fmt(v: float) -> str:
    return f"{v:.0f}" if abs(v - round(v)) < 1e-9 and abs(v) >= 1 else f"{v:.3g}"


def plot_curvature_vs_speed(
    speed: np.ndarray,
    kappa: np.ndarray,
    *,
    kappa_geo: float = KAPPA_GEO,
    a_lat_max: float = A_LAT_MAX,
    title: str = "curvature vs speed (interior plan points)",
    size: tuple[int, int] = (420, 640),
    max_speed: float | None = None,
    max_kappa: float | None = None,
) -> np.ndarray:
    """Scatter of |kappa| against speed at the plans' points, with the adaptive bound.

    Points above the bound min(kappa_geo, a_lat_max / v^2) are red; the bound is the black
    curve. Points off the plotted range are clipped to its edge (default range: up to
    4 kappa_geo).

    Args:
        speed: (M,) per-point speeds, m/s (e.g. `CurvatureProfile.speed` of interior points).
        kappa: (M,) per-point curvatures, 1/m (signed or absolute).
        kappa_geo, a_lat_max: the bound's constants (1/m, m/s^2).
        size: (height, width) in pixels.
        max_speed, max_kappa: axis limits (default from the data).

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    speed = np.asarray(speed, np.float64).ravel()
    kabs = np.abs(np.asarray(kappa, np.float64).ravel())
    if speed.shape != kabs.shape:
        raise ValueError(f"speed {speed.shape} and kappa {kabs.shape} differ in length")
    vmax = (
        max_speed
        if max_speed is not None
        else max(5.0, float(np.percentile(speed, 99.5)) * 1.05 if speed.size else 5.0)
    )
    # curvatures far above the geometric bound (collapsed or zig-zag plans) would squash the
    # plot: the default axis stops at 4 kappa_geo and such points sit on its top edge
    kmax = (
        max_kappa
        if max_kappa is not None
        else min(4.0 * kappa_geo, max(2.0 * kappa_geo, float(np.percentile(kabs, 99.5)) * 1.05 if kabs.size else 0.0))
    )
    ax = _Axes(size[1], size[0], (0.0, vmax), (0.0, kmax))
    ax.frame(title, "speed (m/s)", "|curvature| (1/m)")
    bound = np.minimum(kappa_geo, a_lat_max / (speed * speed + 1e-6))
    above = kabs > bound
    pts = ax.px(np.clip(speed, 0, vmax), np.clip(kabs, 0, kmax))
    for (u, v), bad in sorted(zip(pts.tolist(), above.tolist()), key=lambda t: t[1]):
        cv2.circle(ax.img, (int(round(u)), int(round(v))), 2, (40, 40, 220) if bad else (200, 140, 60), -1, cv2.LINE_AA)
    vs = np.linspace(0, vmax, 400)
    curve = ax.px(vs, np.minimum(np.minimum(kappa_geo, a_lat_max / (vs * vs + 1e-6)), kmax))
    cv2.polylines(ax.img, [np.round(curve).astype(np.int32).reshape(-1, 1, 2)], False, (0, 0, 0), 2, cv2.LINE_AA)
    n = int(above.sum())
    ax.legend([("within bound", (200, 140, 60)), (f"above bound ({n})", (40, 40, 220)), ("adaptive bound", (0, 0, 0))])
    return ax.img


def plot_grouped_bars(
    groups: Sequence[str],
    series: Mapping[str, Sequence[float]],
    *,
    title: str,
    ylabel: str,
    size: tuple[int, int] = (420, 640),
    ymax: float | None = None,
    value_format: str = "{:.3g}",
) -> np.ndarray:
    """Grouped bar chart: one group per label in `groups`, one bar per series (e.g. per run).

    Args:
        groups: G group labels along x.
        series: name -> G values (NaN draws no bar).
        size: (height, width) in pixels.
        ymax: y-axis top (default: 1.1 x the largest value).

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    names = list(series)
    vals = np.array([[np.nan if v is None else float(v) for v in series[n]] for n in names], np.float64).reshape(
        len(names), -1
    )
    if vals.shape[1] != len(groups):
        raise ValueError(f"every series needs {len(groups)} values, got {vals.shape[1]}")
    finite = vals[np.isfinite(vals)]
    top = ymax if ymax is not None else (float(finite.max()) * 1.15 if finite.size and finite.max() > 0 else 1.0)
    ax = _Axes(size[1], size[0], (-0.5, len(groups) - 0.5), (0.0, top))
    ax.frame(title, "", ylabel, xticks=list(range(len(groups))), xticklabels=list(groups))
    width = 0.8 / max(1, len(names))
    for s in range(len(names)):
        colour = PALETTE[s % len(PALETTE)]
        for g in range(len(groups)):
            v = vals[s, g]
            if not np.isfinite(v):
                continue
            xc = g - 0.4 + width * (s + 0.5)
            (u0, v0), (u1, v1) = ax.px(np.array([xc - width / 2, xc + width / 2]), np.array([0.0, min(v, top)]))
            cv2.rectangle(ax.img, (int(round(u0)), int(round(v1))), (int(round(u1)) - 1, int(round(v0))), colour, -1)
            lab = value_format.format(v)
            (tw, _), _ = cv2.getTextSize(lab, _FONT, 0.33, 1)
            cv2.putText(
                ax.img,
                lab,
                (int(round((u0 + u1) / 2 - tw / 2)), int(round(v1)) - 3),
                _FONT,
                0.33,
                (30, 30, 30),
                1,
                cv2.LINE_AA,
            )
    if len(names) > 1 or names and names[0]:
        ax.legend([(n, PALETTE[i % len(PALETTE)]) for i, n in enumerate(names)])
    return ax.img


def plot_subscores(
    runs: Mapping[str, Mapping[str, float]], keys: Sequence[str] = ("nc", "dac", "ttc", "comfort", "ep", "pdms")
) -> np.ndarray:
    """PDMS subscore bars per run (values in [0, 1], drawn as percentages).

    Args:
        runs: run name -> {subscore key: mean in [0, 1]}.
        keys: subscores to draw, in order.
    """
    labels = {"nc": "NC", "dac": "DAC", "ddc": "DDC", "ttc": "TTC", "comfort": "C", "ep": "EP", "pdms": "PDMS"}
    series = {name: [100.0 * float(r.get(k, float("nan"))) for k in keys] for name, r in runs.items()}
    return plot_grouped_bars(
        [labels.get(k, k) for k in keys],
        series,
        title="PDMS subscores",
        ylabel="score (%)",
        ymax=110.0,
        value_format="{:.1f}",
    )


def plot_speed_buckets(
    runs: Mapping[str, Mapping[str, float]], title: str = "curvature violations by t0 speed"
) -> np.ndarray:
    """Violation counts per speed bucket, one bar per run.

    Args:
        runs: run name -> {bucket label (e.g. "0-2 m/s"): count}; buckets in the first run's order.
    """
    if not runs:
        raise ValueError("plot_speed_buckets: no runs")
    buckets = list(next(iter(runs.values())))
    series = {name: [float(r.get(b, float("nan"))) for b in buckets] for name, r in runs.items()}
    return plot_grouped_bars(buckets, series, title=title, ylabel="violations (scenes)", value_format="{:.0f}")


def plot_lines(
    series: Mapping[str, tuple[ArrayLike, ArrayLike]],
    *,
    title: str,
    xlabel: str,
    ylabel: str,
    size: tuple[int, int] = (420, 640),
    ylim: tuple[float, float] | None = None,
    legend_bottom: bool = True,
    integer_x: bool = False,
) -> np.ndarray:
    """Line plot with a marker at every point, one line per series (e.g. a learning curve per run).

    Args:
        series: name -> (x (N,), y (N,)); NaN y values are skipped (the line joins the rest).
        size: (height, width) in pixels.
        ylim: y-axis range (default: the data's range padded by 5 %).
        legend_bottom: legend in the bottom-right corner (clear of rising curves), else top right.
        integer_x: x ticks on whole numbers only (epochs).

    Returns:
        (H, W, 3) uint8 BGR image.
    """
    data: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for name, (x, y) in series.items():
        xa, ya = np.asarray(x, np.float64).ravel(), np.asarray(y, np.float64).ravel()
        if xa.shape != ya.shape:
            raise ValueError(f"series {name!r}: x {xa.shape} and y {ya.shape} differ in length")
        keep = np.isfinite(xa) & np.isfinite(ya)
        data[name] = (xa[keep], ya[keep])
    xs = np.concatenate([x for x, _ in data.values()]) if data else np.zeros(0)
    ys = np.concatenate([y for _, y in data.values()]) if data else np.zeros(0)
    lo_x, hi_x = (float(xs.min()), float(xs.max())) if xs.size else (0.0, 1.0)
    # a little room left and right so the end markers are not cut by the frame
    pad_x = 0.03 * (hi_x - lo_x) if hi_x > lo_x else 0.5
    xlim = (lo_x - pad_x, hi_x + pad_x)
    if ylim is None:
        lo, hi = (float(ys.min()), float(ys.max())) if ys.size else (0.0, 1.0)
        pad = 0.05 * (hi - lo) if hi > lo else max(abs(hi) * 0.05, 0.5)
        ylim = (lo - pad, hi + pad)
    ax = _Axes(size[1], size[0], xlim, ylim)
    if integer_x:
        xticks = [t for t in _nice_ticks(lo_x, hi_x, n=min(8, max(1, int(hi_x - lo_x)))) if abs(t - round(t)) < 1e-9]
    ax.frame(title, xlabel, ylabel, xticks=xticks if integer_x else None)
    for k, (x, y) in enumerate(data.values()):
        colour = PALETTE[k % len(PALETTE)]
        pts = np.round(ax.px(x, np.clip(y, *ylim))).astype(np.int32)
        if len(pts) > 1:
            cv2.polylines(ax.img, [pts.reshape(-1, 1, 2)], False, colour, 2, cv2.LINE_AA)
        for u, v in pts.tolist():
            cv2.circle(ax.img, (u, v), 3, colour, -1, cv2.LINE_AA)
    ax.legend([(n, PALETTE[i % len(PALETTE)]) for i, n in enumerate(data)], bottom=legend_bottom)
    return ax.img
