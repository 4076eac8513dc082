"""Deterministic inline SVG figures, written by hand.

Why not matplotlib: a certificate carries about twenty figures and must render in well under
0.3 s, byte for byte the same on every run. matplotlib needs 30-80 ms per figure, embeds
hash-salted ids and dates unless configured, and its SVG output changes between releases. The
figures here are simple (lines, dots, shaded spans, ticks), so they are written directly: every
data coordinate is rounded to 0.1 px and written as an integer number of tenths under a
``scale(0.1)`` transform, in one vectorised pass (integers format the same on every platform and
library version, unlike floats, and faster); no ids are used, and the text is escaped. A figure costs well under a millisecond per thousand points.

Every function returns :class:`markupsafe.Markup`, safe to insert into an autoescaped template:
every user-visible string that enters a figure is escaped here.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
import polars as pl
from markupsafe import Markup, escape
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "PALETTE",
    "Series",
    "Span",
    "fmt_tenths",
    "nice_ticks",
    "strip_histogram",
    "xy_plot",
]

#: Colour-blind friendly palette (Okabe-Ito), in a fixed order.
PALETTE = ("#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#000000")

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Series:
    """One data series of an :func:`xy_plot`.

    ``style``: ``"line"`` (polyline), ``"points"`` (dots) or ``"band"`` (min/max envelope given
    as ``y`` = lower and ``y2`` = upper bound, drawn as a filled polygon).
    """

    x: ArrayLike
    y: ArrayLike
    label: str = ""
    color: str = PALETTE[0]
    style: Literal["line", "points", "band"] = "line"
    y2: ArrayLike | None = None
    width: float = 1.5


@dataclass(frozen=True)
class Span:
    """A shaded x interval (a segment of a recording), with an optional short label."""

    x0: float
    x1: float
    color: str
    label: str = ""
    title: str = ""
    opacity: float = 0.25


@dataclass(frozen=True)
class _Frame:
    width: int
    height: int
    left: int
    right: int
    top: int
    bottom: int
    x0: float
    x1: float
    y0: float
    y1: float
    xlog: bool
    ylog: bool
    extra: dict[str, float] = field(default_factory=dict)

    @property
    def pw(self) -> float:
        return float(self.width - self.left - self.right)

    @property
    def ph(self) -> float:
        return float(self.height - self.top - self.bottom)

    def px(self, x: Array) -> Array:
        v = np.log10(x) if self.xlog else x
        a, b = (math.log10(self.x0), math.log10(self.x1)) if self.xlog else (self.x0, self.x1)
        return self.left + (v - a) / (b - a) * self.pw

    def py(self, y: Array) -> Array:
        v = np.log10(y) if self.ylog else y
        a, b = (math.log10(self.y0), math.log10(self.y1)) if self.ylog else (self.y0, self.y1)
        return self.top + (1.0 - (v - a) / (b - a)) * self.ph


def fmt_tenths(values: ArrayLike) -> list[str]:
    """Format numbers rounded to 0.1 as strings, vectorised and platform independent.

    >>> fmt_tenths([1.26, -0.04, -12.35, 3.0])
    ['1.3', '0.0', '-12.4', '3.0']
    """
    n = np.rint(np.asarray(values, dtype=np.float64) * 10.0).astype(np.int64).ravel()
    if n.size < 512:  # small arrays: plain Python is faster than building Series
        return [_int_tenths(int(k)) for k in n.tolist()]
    a = np.abs(n)
    s = pl.Series(a // 10).cast(pl.String) + "." + pl.Series(a % 10).cast(pl.String)
    sign = pl.Series(np.where(n < 0, "-", ""))
    return (sign + s).to_list()


def _int_tenths(k: int) -> str:
    a = -k if k < 0 else k
    return f"{'-' if k < 0 else ''}{a // 10}.{a % 10}"


def _tenths(v: Array) -> Array:
    return np.rint(v * 10.0).astype(np.int64)


def _points(x: Array, y: Array) -> str:
    """``x y x y ...`` in integer tenths of a pixel (drawn under ``scale(0.1)``)."""
    xy = np.empty(2 * x.size, dtype=np.int64)
    xy[0::2] = _tenths(x)
    xy[1::2] = _tenths(y)
    return " ".join(map(str, xy.tolist()))


def _dots(x: Array, y: Array) -> str:
    """Path data, in integer tenths, drawing one round-capped dot per point."""
    return "".join(
        f"M{a} {b}h0" for a, b in zip(_tenths(x).tolist(), _tenths(y).tolist(), strict=True)
    )


#: Data layers are written in integer tenths of a pixel and scaled back by the renderer.
_SCALE = 'transform="scale(0.1)"'


def _num(v: float) -> str:
    return _int_tenths(int(np.rint(float(v) * 10.0)))


def _tick_label(v: float, step: float) -> str:
    if v == 0:
        return "0"
    mag = max(abs(v), abs(step))
    if mag >= 1e5 or mag < 1e-3:
        return f"{v:.3g}"
    decimals = max(0, -math.floor(math.log10(abs(step)) + 1e-9))
    return f"{v:.{decimals}f}"


def nice_ticks(lo: float, hi: float, *, n: int = 5) -> tuple[list[float], float]:
    """Ticks at 1, 2 or 5 times a power of ten covering ``[lo, hi]``; returns ``(ticks, step)``.

    >>> nice_ticks(0.0, 1.0)
    ([0.0, 0.2, 0.4, 0.6, 0.8, 1.0], 0.2)
    """
    span = hi - lo
    if not span > 0:
        span = abs(lo) if lo else 1.0
    raw = span / max(n, 1)
    p = 10.0 ** math.floor(math.log10(raw))
    step = p
    for m in (1.0, 2.0, 2.5, 5.0, 10.0):
        step = m * p
        if raw <= step * (1 + 1e-9):
            break
    k0 = math.ceil(lo / step - 1e-9)
    k1 = math.floor(hi / step + 1e-9)
    decimals = max(0, -math.floor(math.log10(step)) + 1)
    ticks = [round(k * step, decimals) for k in range(k0, k1 + 1)]
    return [t + 0.0 for t in ticks], step


def _range(values: Sequence[Array], *, log: bool, pad: float = 0.05) -> tuple[float, float]:
    finite = [v[np.isfinite(v) & ((v > 0) if log else True)] for v in values]
    finite = [v for v in finite if v.size]
    if not finite:
        return (1.0, 10.0) if log else (0.0, 1.0)
    lo = float(min(v.min() for v in finite))
    hi = float(max(v.max() for v in finite))
    if log:
        a, b = math.log10(lo), math.log10(hi)
        if b - a < 1e-9:
            a, b = a - 0.5, b + 0.5
        d = (b - a) * pad
        return 10.0 ** (a - d), 10.0 ** (b + d)
    if hi - lo <= 1e-12 * max(1.0, abs(hi)):
        half = max(abs(hi) * 0.05, 1e-9)
        return lo - half, hi + half
    d = (hi - lo) * pad
    return lo - d, hi + d


def _log_ticks(lo: float, hi: float) -> list[float]:
    a, b = math.floor(math.log10(lo)), math.ceil(math.log10(hi))
    ticks = [10.0**k for k in range(a, b + 1) if lo <= 10.0**k <= hi]
    if len(ticks) < 2:
        ticks = sorted(
            m * 10.0**k for k in range(a, b + 1) for m in (1.0, 2.0, 5.0) if lo <= m * 10.0**k <= hi
        )
    return ticks


def _log_label(v: float) -> str:
    k = math.log10(v)
    if abs(k - round(k)) < 1e-9:
        return f"1e{int(round(k))}" if abs(k) > 2 else f"{v:g}"
    return f"{v:.3g}"


def _axes(
    fr: _Frame, *, xlabel: str, ylabel: str, title: str, xtick_labels: bool = True
) -> list[str]:
    out: list[str] = []
    L, T, R, B = fr.left, fr.top, fr.width - fr.right, fr.height - fr.bottom
    out.append(
        f'<rect x="{L}" y="{T}" width="{R - L}" height="{B - T}" fill="#fff" stroke="#888" '
        'stroke-width="1"/>'
    )
    # x ticks
    if fr.xlog:
        xt = [(v, _log_label(v)) for v in _log_ticks(fr.x0, fr.x1)]
    else:
        ticks, step = nice_ticks(fr.x0, fr.x1, n=6)
        xt = [(v, _tick_label(v, step)) for v in ticks]
    if fr.ylog:
        yt = [(v, _log_label(v)) for v in _log_ticks(fr.y0, fr.y1)]
    else:
        ticks, step = nice_ticks(fr.y0, fr.y1, n=5)
        yt = [(v, _tick_label(v, step)) for v in ticks]
    grid: list[str] = []
    if xt:
        xs = fr.px(np.array([v for v, _ in xt]))
        for xp, (_, lab) in zip(fmt_tenths(xs), xt, strict=True):
            grid.append(f"M{xp} {T}V{B}")
            if xtick_labels:
                out.append(f'<text x="{xp}" y="{B + 14}" text-anchor="middle">{escape(lab)}</text>')
    if yt:
        ys = fr.py(np.array([v for v, _ in yt]))
        for yp, (_, lab) in zip(fmt_tenths(ys), yt, strict=True):
            grid.append(f"M{L} {yp}H{R}")
            out.append(
                f'<text x="{L - 4}" y="{yp}" dy="0.32em" text-anchor="end">{escape(lab)}</text>'
            )
    if grid:
        out.insert(1, f'<path d="{"".join(grid)}" stroke="#e4e4e4" stroke-width="1" fill="none"/>')
    if xlabel:
        out.append(
            f'<text x="{_num((L + R) / 2)}" y="{fr.height - 6}" text-anchor="middle">'
            f"{escape(xlabel)}</text>"
        )
    if ylabel:
        cy = _num((T + B) / 2)
        out.append(
            f'<text transform="translate(12 {cy}) rotate(-90)" text-anchor="middle">'
            f"{escape(ylabel)}</text>"
        )
    if title:
        out.append(f'<text x="{L}" y="14" class="t">{escape(title)}</text>')
    return out


def _legend(fr: _Frame, items: Sequence[tuple[str, str, str]]) -> list[str]:
    out: list[str] = []
    x = float(fr.width - fr.right)
    # right-aligned, laid out from the right edge leftwards
    for label, color, style in reversed([it for it in items if it[0]]):
        w = 7.0 * len(label) + 26.0
        x -= w
        if style == "points":
            mark = f'<path d="M{_num(x + 8)} 12h0" stroke="{color}" stroke-width="6" stroke-linecap="round"/>'
        else:
            mark = f'<path d="M{_num(x)} 12h16" stroke="{color}" stroke-width="3"/>'
        out.append(mark)
        out.append(f'<text x="{_num(x + 20)}" y="12" dy="0.32em">{escape(label)}</text>')
    return out


def xy_plot(
    *,
    series: Sequence[Series],
    xlabel: str = "",
    ylabel: str = "",
    title: str = "",
    width: int = 560,
    height: int = 260,
    xlog: bool = False,
    ylog: bool = False,
    spans: Sequence[Span] = (),
    hlines: Sequence[float] = (),
    xlim: tuple[float, float] | None = None,
    ylim: tuple[float, float] | None = None,
    aria: str = "",
) -> Markup:
    """A line/dot chart with axes, ticks, labels, legend and optional shaded spans.

    Non-finite points (and non-positive ones on log axes) are left out. Axis ranges come from the
    data (``xlim``/``ylim`` override them).
    """
    data = []
    for s in series:
        x = np.asarray(s.x, dtype=np.float64).ravel()
        y = np.asarray(s.y, dtype=np.float64).ravel()
        y2 = None if s.y2 is None else np.asarray(s.y2, dtype=np.float64).ravel()
        ok = np.isfinite(x) & np.isfinite(y)
        if y2 is not None:
            ok &= np.isfinite(y2)
        if xlog:
            ok &= x > 0
        if ylog:
            ok &= y > 0
        data.append((s, x[ok], y[ok], None if y2 is None else y2[ok]))
    xr = xlim or _range(
        [d[1] for d in data] + ([np.array([sp.x0, sp.x1]) for sp in spans]), log=xlog, pad=0.02
    )
    ys = [d[2] for d in data] + [d[3] for d in data if d[3] is not None]
    if hlines:
        ys.append(np.asarray(hlines, dtype=np.float64))
    yr = ylim or _range(ys, log=ylog)
    fr = _Frame(width, height, 70, 12, 26, 38, xr[0], xr[1], yr[0], yr[1], xlog, ylog)
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" '
        f'width="{width}" height="{height}" role="img" aria-label="{escape(aria or title)}">'
    ]
    body = _axes(fr, xlabel=xlabel, ylabel=ylabel, title=title)
    parts.append(body[0])  # frame
    if len(body) > 1 and body[1].startswith("<path"):
        parts.append(body[1])  # grid
        rest = body[2:]
    else:
        rest = body[1:]
    top, bot = fr.top, fr.height - fr.bottom
    if spans:
        lo = fr.px(np.array([max(sp.x0, fr.x0) for sp in spans], dtype=np.float64))
        hi = fr.px(np.array([min(sp.x1, fr.x1) for sp in spans], dtype=np.float64))
        keep = hi > lo
        xs_ = fmt_tenths(lo)
        ws_ = fmt_tenths(np.maximum(hi - lo, 0.5))
        cs_ = fmt_tenths((lo + hi) / 2)
        for i, sp in enumerate(spans):
            if not keep[i]:
                continue
            tip = f"<title>{escape(sp.title)}</title>" if sp.title else ""
            parts.append(
                f'<rect x="{xs_[i]}" y="{top}" width="{ws_[i]}" height="{bot - top}" '
                f'fill="{sp.color}" fill-opacity="{sp.opacity}">{tip}</rect>'
            )
            if sp.label and hi[i] - lo[i] >= 5.0 * len(sp.label) + 2.0:  # only where it fits
                parts.append(
                    f'<text x="{cs_[i]}" y="{top + 10}" text-anchor="middle" class="s">'
                    f"{escape(sp.label)}</text>"
                )
    for h in hlines:
        if fr.y0 <= h <= fr.y1:
            yp = _num(float(fr.py(np.array([h]))[0]))
            parts.append(
                f'<path d="M{fr.left} {yp}H{fr.width - fr.right}" stroke="#555" '
                'stroke-dasharray="4 3" stroke-width="1"/>'
            )
    for s, x, y, y2 in data:
        if x.size == 0:
            continue
        px, py = fr.px(x), fr.py(y)
        if s.style == "band" and y2 is not None:
            pts = _points(np.concatenate([px, px[::-1]]), np.concatenate([py, fr.py(y2)[::-1]]))
            parts.append(
                f'<polygon {_SCALE} points="{pts}" fill="{s.color}" fill-opacity="0.55" '
                f'stroke="{s.color}" stroke-width="6"/>'
            )
        elif s.style == "points":
            parts.append(
                f'<path {_SCALE} d="{_dots(px, py)}" stroke="{s.color}" '
                f'stroke-width="{10 * (s.width + 3.5):g}" stroke-linecap="round" fill="none"/>'
            )
        else:
            parts.append(
                f'<polyline {_SCALE} points="{_points(px, py)}" fill="none" stroke="{s.color}" '
                f'stroke-width="{10 * s.width:g}" stroke-linejoin="round"/>'
            )
    parts.extend(rest)
    parts.extend(_legend(fr, [(s.label, s.color, s.style) for s in series]))
    parts.append("</svg>")
    return Markup("".join(parts))


def strip_histogram(
    *,
    values: ArrayLike,
    flagged: ArrayLike | None = None,
    labels: Sequence[str] = (),
    xlabel: str = "",
    title: str = "",
    width: int = 560,
    height: int = 190,
    bins: int = 30,
) -> Markup:
    """A histogram above a strip of every value; flagged values are red dots named by ``labels``.

    The strip's vertical jitter is the golden-ratio sequence of the value's rank (deterministic).
    """
    v = np.asarray(values, dtype=np.float64).ravel()
    flag = (
        np.zeros(v.size, dtype=bool) if flagged is None else np.asarray(flagged, dtype=bool).ravel()
    )
    ok = np.isfinite(v)
    v, flag = v[ok], flag[ok]
    labs = [lab for lab, keep in zip(labels, ok, strict=False) if keep] if labels else []
    xr = _range([v], log=False, pad=0.04)
    strip_h = 44
    if v.size:
        counts, edges = np.histogram(v, bins=min(bins, max(5, int(math.sqrt(v.size)))), range=xr)
    else:
        counts, edges = np.zeros(1, dtype=np.int64), np.array(xr)
    cmax = max(int(counts.max()), 1)
    fr = _Frame(
        width, height, 70, 12, 26, 38 + strip_h, xr[0], xr[1], 0.0, cmax * 1.08, False, False
    )
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" viewBox="0 0 {width} {height}" '
        f'width="{width}" height="{height}" role="img" aria-label="{escape(title)}">'
    ]
    body = _axes(fr, xlabel="", ylabel="count", title=title, xtick_labels=False)
    parts.extend(body)
    ex = fr.px(edges)
    base = fr.py(np.zeros(1))[0]
    tops = fr.py(counts.astype(np.float64))
    nz = counts > 0
    if np.any(nz):
        xs = fmt_tenths(ex[:-1][nz])
        ws = fmt_tenths(np.maximum(np.diff(ex)[nz] - 1.0, 0.5))
        ts = fmt_tenths(tops[nz])
        hs = fmt_tenths(base - tops[nz])
        d = "".join(f"M{a} {t}h{w}v{h}h-{w}z" for a, t, w, h in zip(xs, ts, ws, hs, strict=True))
        parts.append(f'<path d="{d}" fill="#9ecae1" stroke="#3182bd" stroke-width="0.6"/>')
    # strip below the histogram
    y_top = float(height - 38 - strip_h + 8)
    L, R = fr.left, fr.width - fr.right
    parts.append(
        f'<rect x="{L}" y="{_num(y_top)}" width="{R - L}" height="{strip_h - 12}" fill="#fafafa" '
        'stroke="#ccc" stroke-width="0.6"/>'
    )
    if v.size:
        rank = np.argsort(np.argsort(v, kind="stable"), kind="stable")
        jit = (rank * 0.6180339887498949) % 1.0
        sx = fr.px(v)
        sy = y_top + 4 + jit * (strip_h - 20)
        ok_ = ~flag
        parts.append(
            f'<path {_SCALE} d="{_dots(sx[ok_], sy[ok_])}" stroke="#3182bd" stroke-opacity="0.6" '
            'stroke-width="35" stroke-linecap="round" fill="none"/>'
        )
        for i in np.flatnonzero(flag):
            tip = escape(labs[i]) if labs and i < len(labs) else ""
            parts.append(
                f'<circle cx="{_num(sx[i])}" cy="{_num(sy[i])}" r="3.5" fill="#d62728">'
                f"<title>{tip}</title></circle>"
            )
    ticks, step = nice_ticks(fr.x0, fr.x1, n=6)
    xs_t = fmt_tenths(fr.px(np.array(ticks))) if ticks else []
    yb = height - 38 - strip_h
    for xp, t in zip(xs_t, ticks, strict=True):
        parts.append(
            f'<text x="{xp}" y="{height - 22}" text-anchor="middle">'
            f"{escape(_tick_label(t, step))}</text>"
        )
        parts.append(f'<path d="M{xp} {yb}v4" stroke="#888"/>')
    if xlabel:
        parts.append(
            f'<text x="{_num((L + R) / 2)}" y="{height - 6}" text-anchor="middle">'
            f"{escape(xlabel)}</text>"
        )
    parts.append("</svg>")
    return Markup("".join(parts))
