"""Animations of a run folder: an MP4 or GIF of the swarm, rendered headless.

:func:`animate_run` reads a run folder (the recorded ``agents`` and ``interferers`` tables)
and writes a video in which every frame shows:

* a top view (x-y), and for a 3-D group (more than 1 m of altitude spread) a side view (x-z)
  below it, both at the same scale, with a grid and a scale bar;
* the agents coloured by mode (Normal blue, Active orange, Passive black), each with a short
  fading trail; at large N (``style="density"``, the default from :data:`DENSITY_FROM`
  agents) the swarm as a density map (agents per cell, log scale; blue where most of a
  cell's agents are Normal, grey where most are Passive) with the Active agents drawn on
  top, since thousands of overlapping dots are a blob;
* the interferers (red, with a longer trail); an interferer outside the view is a red
  marker at the view's edge labelled with its distance to the nearest agent;
* the simulated time and the number of agents in each mode.

Frames are rasterised with numpy (agents are stamped as discs into an RGB array) and
labelled with Pillow, which keeps a frame to a few milliseconds at thousands of agents; the
MP4 is encoded by the ffmpeg that ``imageio-ffmpeg`` ships (H.264, yuv420p: plays in every
browser), the GIF by Pillow. Both need the ``viz`` extra (``pip install 'shoal[viz]'``).

This module draws what was recorded; it simulates nothing. A run recorded with
``record.every: k`` has a state every k-th control step: a frame shows the last recorded
state at or before its time.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

__all__ = ["DENSITY_FROM", "AnimationInfo", "animate_run", "render_frames", "scenario_facts"]

#: Agents from which ``style="auto"`` draws the swarm as a density map.
DENSITY_FROM = 2000

MODE_RGB = np.array([(31, 119, 180), (255, 127, 14), (20, 20, 20)], dtype=np.uint8)
MODE_NAMES = ("Normal", "Active", "Passive")
INTERFERER_RGB = np.array((214, 39, 40), dtype=np.uint8)
RIM_RGB = np.array((40, 40, 40), dtype=np.uint8)
GRID_RGB = np.array((232, 232, 232), dtype=np.uint8)
OBSTACLE_RGB = (170, 170, 170)  # static obstacles (poles, boxes, walls)
TEXT_RGB = (30, 30, 30)
#: density colours: pale to dark blue (the densest cell of the run) where most agents of a
#: cell are Normal or Active, pale to dark grey where most are Passive
DENSITY_LOW = np.array((210, 225, 243), dtype=float)
DENSITY_HIGH = np.array((8, 48, 107), dtype=float)
PASSIVE_LOW = np.array((215, 215, 215), dtype=float)
PASSIVE_HIGH = np.array((20, 20, 20), dtype=float)

HEADER = 34  #: pixels above the views (title, time, mode counts)
FOOTER = 26  #: pixels below them (scale bar, legend)
MARGIN = 10  #: pixels around each view


@dataclass(frozen=True)
class AnimationInfo:
    """What :func:`animate_run` wrote: the file, its frame count and size, the frame rate,
    the simulated span shown (s) and the style of the swarm (``points`` or ``density``)."""

    path: Path
    frames: int
    width: int
    height: int
    fps: float
    t_from: float
    t_to: float
    style: str


def _nice(length: float) -> float:
    """The largest 1, 2 or 5 times a power of ten not above ``length`` (a scale bar)."""
    if length <= 0:
        return 1.0
    p = 10.0 ** math.floor(math.log10(length))
    for m in (5.0, 2.0, 1.0):
        if m * p <= length:
            return m * p
    return p


def _disc(radius: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    r = max(int(radius), 0)
    dy, dx = np.mgrid[-r : r + 1, -r : r + 1]
    keep = dx * dx + dy * dy <= r * r + r  # a round disc also at 1-2 px
    return dy[keep], dx[keep]


def _font(size: int):
    from PIL import ImageFont

    try:
        return ImageFont.load_default(size=size)
    except TypeError:  # pragma: no cover - Pillow without FreeType sizes
        return ImageFont.load_default()


class _View:
    """One panel: world axes ``a``, ``b`` (0 x, 1 y, 2 z) mapped to a pixel rectangle at
    ``scale`` pixels per metre, ``b`` pointing up."""

    def __init__(self, a: int, b: int, lo, hi, scale: float, left: int, top: int, w: int, h: int):
        self.a, self.b = a, b
        self.lo_a, self.hi_b = float(lo[a]), float(hi[b])
        self.scale = scale
        self.left, self.top, self.w, self.h = left, top, w, h

    def pixels(self, pts: NDArray[np.float64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """Column and row of points (P, 3) m (may lie outside the panel)."""
        col = self.left + (pts[:, self.a] - self.lo_a) * self.scale
        row = self.top + (self.hi_b - pts[:, self.b]) * self.scale
        return np.round(col).astype(np.int64), np.round(row).astype(np.int64)

    def inside(self, col, row) -> NDArray[np.bool_]:
        return (
            (col >= self.left)
            & (col < self.left + self.w)
            & (row >= self.top)
            & (row < self.top + self.h)
        )


class _Renderer:
    """Draws the frames of one run: the static background once, then each frame on a copy."""

    def __init__(
        self,
        times: NDArray[np.float64],
        pos: NDArray[np.float64],
        modes: NDArray[np.int8],
        ipos: NDArray[np.float64],
        span: tuple[int, int],
        title: str,
        width: int,
        style: str,
        trail: float,
        body_radius: float,
        focus: float,
        obstacles=None,
    ) -> None:
        self.times, self.pos, self.modes, self.ipos = times, pos, modes, ipos
        self.obstacles = obstacles  # a shoal.world.obstacles.ObstacleWorld, or None
        self.title, self.trail = title, trail
        k0, k1 = span
        n = pos.shape[1]
        window = pos[k0 : k1 + 1].reshape(-1, 3)
        lo = window.min(axis=0) if n else np.zeros(3)
        hi = window.max(axis=0) if n else np.ones(3)
        # interferers widen the view only where they come near the swarm (focus m), else a
        # run whose interferer starts 60 m away would show the swarm as a speck
        if ipos.shape[1] and n:
            near = []
            step = max(1, (k1 - k0) // 200)
            for k in range(k0, k1 + 1, step):
                for r in range(ipos.shape[1]):
                    d = np.min(np.linalg.norm(pos[k] - ipos[k, r], axis=1))
                    if d < focus:
                        near.append(ipos[k, r])
            if near:
                near_a = np.array(near)
                lo, hi = np.minimum(lo, near_a.min(axis=0)), np.maximum(hi, near_a.max(axis=0))
        span_xy = max(hi[0] - lo[0], hi[1] - lo[1], 1.0)
        pad = max(0.06 * span_xy, 3.0 * body_radius, 1.0)
        lo, hi = lo - pad, hi + pad
        self.solid = bool(n and np.ptp(pos[k0 : k1 + 1, :, 2]) > 1.0)
        inner = width - 2 * MARGIN
        scale = inner / (hi[0] - lo[0])
        top_h = math.ceil((hi[1] - lo[1]) * scale)
        if top_h > 1.4 * inner:  # a tall swarm: fit the height instead
            scale = 1.4 * inner / (hi[1] - lo[1])
            top_h = math.ceil((hi[1] - lo[1]) * scale)
        self.views = [_View(0, 1, lo, hi, scale, MARGIN, HEADER, inner, top_h)]
        height = HEADER + top_h + MARGIN
        if self.solid:
            side_h = max(math.ceil((hi[2] - lo[2]) * scale), 40)
            self.views.append(_View(0, 2, lo, hi, scale, MARGIN, height, inner, side_h))
            height += side_h + MARGIN
        height += FOOTER
        # H.264 wants even sizes; 16 keeps every encoder from resizing
        self.width = width
        self.height = int(math.ceil(height / 16) * 16)
        self.scale = scale
        self.style = style
        radius_px = body_radius * scale
        self.dot = _disc(int(np.clip(round(radius_px), 1, 12)))
        self.rim = _disc(int(np.clip(round(radius_px), 1, 12)) + 1)
        self.idot = _disc(int(np.clip(round(radius_px * 1.6), 4, 16)))
        self.cell = max(4, round(width / 130))  # density cell, pixels
        if style == "density":
            counts = [self._density(k).max() for k in range(k0, k1 + 1, max(1, (k1 - k0) // 20))]
            self.density_top = max(float(np.max(counts)), 1.0)
        self.font = _font(14)
        self.small = _font(12)
        self.background = self._background(lo, hi)

    # --- static parts -------------------------------------------------------------------
    def _background(self, lo, hi) -> NDArray[np.uint8]:
        from PIL import Image, ImageDraw

        img = np.full((self.height, self.width, 3), 255, dtype=np.uint8)
        bar = _nice((self.views[0].w / self.scale) / 5)
        self.bar = bar
        for v in self.views:
            region = img[v.top : v.top + v.h, v.left : v.left + v.w]
            region[:] = 250
            for axis, lo_w, hi_w in ((v.a, lo[v.a], hi[v.a]), (v.b, lo[v.b], hi[v.b])):
                start = math.ceil(lo_w / bar) * bar
                for g in np.arange(start, hi_w, bar):
                    p = np.zeros((1, 3))
                    p[0, axis] = g
                    col, row = v.pixels(p)
                    if axis == v.a and v.left <= col[0] < v.left + v.w:
                        img[v.top : v.top + v.h, col[0]] = GRID_RGB
                    if axis == v.b and v.top <= row[0] < v.top + v.h:
                        img[row[0], v.left : v.left + v.w] = GRID_RGB
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        self._draw_obstacles(draw)
        for v, name in zip(self.views, ("top view (x-y)", "side view (x-z)"), strict=False):
            draw.rectangle(
                (v.left - 1, v.top - 1, v.left + v.w, v.top + v.h), outline=(150, 150, 150)
            )
            draw.text((v.left + 4, v.top + 3), name, fill=(120, 120, 120), font=self.small)
        # scale bar and legend in the footer
        y = self.height - FOOTER + 8
        px = round(bar * self.scale)
        draw.line((MARGIN, y + 6, MARGIN + px, y + 6), fill=TEXT_RGB, width=3)
        draw.text((MARGIN + px + 6, y - 1), f"{bar:g} m", fill=TEXT_RGB, font=self.small)
        x = MARGIN + px + 70
        entries = [(tuple(int(c) for c in MODE_RGB[m]), MODE_NAMES[m]) for m in range(3)]
        if self.style == "density":
            entries = [
                ((8, 48, 107), "agents per cell (log), most Normal"),
                ((20, 20, 20), "most Passive"),
                entries[1],
            ]
        entries.append((tuple(int(c) for c in INTERFERER_RGB), "interferer"))
        if self.obstacles is not None and (
            len(self.obstacles.cylinders) or len(self.obstacles.boxes)
        ):
            entries.append((OBSTACLE_RGB, "obstacle"))
        for rgb, label in entries:
            draw.ellipse((x, y + 1, x + 10, y + 11), fill=rgb)
            draw.text((x + 14, y - 1), label, fill=TEXT_RGB, font=self.small)
            x += 22 + int(draw.textlength(label, font=self.small))
        return np.asarray(pil).copy()

    def _draw_obstacles(self, draw) -> None:
        """The static obstacles in the top view (discs, polygons) and, in the side view,
        their extents (x-z rectangles, clipped to the view), inside the views only."""
        w = self.obstacles
        if w is None:
            return
        top = self.views[0]
        box = (top.left, top.top, top.left + top.w - 1, top.top + top.h - 1)

        def clip(xy):
            return [(min(max(c, box[0]), box[2]), min(max(r, box[1]), box[3])) for c, r in xy]

        for x, y, r, _b, _t in w.cylinders:
            col, row = top.pixels(np.array([[x - r, y + r, 0.0], [x + r, y - r, 0.0]]))
            if col[1] < box[0] or col[0] > box[2] or row[1] < box[1] or row[0] > box[3]:
                continue
            (c0, r0), (c1, r1) = clip(zip(col, row, strict=True))
            draw.ellipse((c0, r0, max(c1, c0 + 1), max(r1, r0 + 1)), fill=OBSTACLE_RGB)
        for corners in w.box_corners():
            pts = np.column_stack([corners, np.zeros(4)])
            col, row = top.pixels(pts)
            if col.max() < box[0] or col.min() > box[2] or row.max() < box[1] or row.min() > box[3]:
                continue
            draw.polygon(clip(zip(col.tolist(), row.tolist(), strict=True)), fill=OBSTACLE_RGB)
        if len(self.views) < 2:
            return
        side = self.views[1]
        sbox = (side.left, side.top, side.left + side.w - 1, side.top + side.h - 1)
        extents = [(x - r, x + r, b, t) for x, _y, r, b, t in w.cylinders]
        extents += [
            (c[:, 0].min(), c[:, 0].max(), b, t)
            for c, b, t in zip(w.box_corners(), w.boxes[:, 5], w.boxes[:, 6], strict=True)
        ]
        for x0, x1, b, t in extents:
            lo_z, hi_z = max(b, side.hi_b - side.h / side.scale), min(t, side.hi_b)
            if hi_z <= lo_z:
                continue
            col, row = side.pixels(np.array([[x0, 0.0, hi_z], [x1, 0.0, lo_z]]))
            c0, c1 = max(col[0], sbox[0]), min(col[1], sbox[2])
            if c1 < c0:
                continue
            draw.rectangle((c0, max(row[0], sbox[1]), max(c1, c0 + 1), min(row[1], sbox[3])),
                           fill=OBSTACLE_RGB)  # fmt: skip

    # --- drawing helpers ----------------------------------------------------------------
    def _stamp(self, img, view: _View, pts, colors, disc) -> None:
        col, row = view.pixels(pts)
        dy, dx = disc
        for oy, ox in zip(dy, dx, strict=True):
            c, r = col + ox, row + oy
            ok = view.inside(c, r)
            img[r[ok], c[ok]] = colors[ok]

    def _blend(self, img, view: _View, pts, rgb, alpha: float) -> None:
        col, row = view.pixels(pts)
        ok = view.inside(col, row)
        col, row = col[ok], row[ok]
        img[row, col] = (img[row, col] * (1 - alpha) + rgb * alpha).astype(np.uint8)

    def _density(self, k: int, view: _View | None = None, mask=None) -> NDArray[np.float64]:
        """Agents (of ``mask``, default all) per cell of ``self.cell`` pixels at step ``k``."""
        v = view or self.views[0]
        col, row = v.pixels(self.pos[k] if mask is None else self.pos[k][mask])
        ok = v.inside(col, row)
        cy = (row[ok] - v.top) // self.cell
        cx = (col[ok] - v.left) // self.cell
        grid = np.zeros((-(-v.h // self.cell), -(-v.w // self.cell)))
        np.add.at(grid, (cy, cx), 1.0)
        return grid

    def _trail_steps(self, k: int) -> NDArray[np.int64]:
        t = self.times
        first = int(np.searchsorted(t, t[k] - self.trail, side="left"))
        steps = np.arange(first, k)
        if len(steps) > 12:
            steps = steps[np.linspace(0, len(steps) - 1, 12).round().astype(int)]
        return steps

    # --- one frame ------------------------------------------------------------------------
    def frame(self, k: int, t: float) -> NDArray[np.uint8]:
        from PIL import Image, ImageDraw

        img = self.background.copy()
        pos, modes, ipos = self.pos[k], self.modes[k], self.ipos
        steps = self._trail_steps(k)
        for v in self.views:
            if self.style == "density":
                grid = self._density(k, v)
                passive = 2 * self._density(k, v, modes == 2) >= grid
                level = np.log1p(grid) / math.log1p(self.density_top)
                level = np.clip(level, 0, 1)[..., None]
                rgb = np.where(
                    passive[..., None],
                    PASSIVE_LOW + (PASSIVE_HIGH - PASSIVE_LOW) * level,
                    DENSITY_LOW + (DENSITY_HIGH - DENSITY_LOW) * level,
                ).astype(np.uint8)
                rgb = np.repeat(np.repeat(rgb, self.cell, axis=0), self.cell, axis=1)
                rgb = rgb[: v.h, : v.w]
                region = img[v.top : v.top + v.h, v.left : v.left + v.w]
                filled = (grid > 0).repeat(self.cell, 0).repeat(self.cell, 1)[: v.h, : v.w]
                region[filled] = rgb[filled]
                active = np.flatnonzero(modes == 1)
                if len(active):
                    self._stamp(img, v, pos[active], np.broadcast_to(RIM_RGB, (len(active), 3)),
                                self.rim)  # fmt: skip
                    self._stamp(img, v, pos[active], MODE_RGB[modes[active]], self.dot)
            else:
                for j, s in enumerate(steps):
                    alpha = 0.15 + 0.35 * (j + 1) / len(steps)
                    self._blend(img, v, self.pos[s], MODE_RGB[0].astype(float), alpha)
                # far side first: lowest z under the top view, largest y behind the side view
                depth = pos[:, 2] if v.b == 1 else -pos[:, 1]
                order = np.argsort(depth, kind="stable")
                rim = np.broadcast_to(RIM_RGB, (len(order), 3))
                self._stamp(img, v, pos[order], rim, self.rim)
                self._stamp(img, v, pos[order], MODE_RGB[modes[order]], self.dot)
            for r in range(ipos.shape[1]):
                first = int(np.searchsorted(self.times, self.times[k] - 3 * self.trail))
                path = ipos[first : k + 1, r]
                if len(path) > 1:
                    self._blend(img, v, _densify(path, 1.0 / self.scale), INTERFERER_RGB, 0.6)
                col, row = v.pixels(ipos[k, r][None])
                if v.inside(col, row)[0]:
                    self._stamp(img, v, ipos[k, r][None], INTERFERER_RGB[None], self.idot)
        pil = Image.fromarray(img)
        draw = ImageDraw.Draw(pil)
        self._edge_markers(draw, k)
        counts = np.bincount(modes.astype(np.int64), minlength=3) if len(modes) else [0, 0, 0]
        draw.text((MARGIN, 8), self.title, fill=TEXT_RGB, font=self.font)
        x = self.width - MARGIN
        parts = [(f"t = {t:6.1f} s", TEXT_RGB)] + [
            (f"{MODE_NAMES[m]} {int(counts[m])}", tuple(int(c) for c in MODE_RGB[m]))
            for m in range(3)
        ]
        for text, rgb in reversed(parts):
            x -= int(draw.textlength(text, font=self.font))
            draw.text((x, 8), text, fill=rgb, font=self.font)
            x -= 14
        return np.asarray(pil)

    def _edge_markers(self, draw, k: int) -> None:
        """An interferer outside a view: a red triangle at the view's edge, pointing at it,
        with its distance to the nearest agent."""
        for v in self.views:
            for r in range(self.ipos.shape[1]):
                p = self.ipos[k, r]
                col, row = v.pixels(p[None])
                if v.inside(col, row)[0]:
                    continue
                cx = float(np.clip(col[0], v.left + 8, v.left + v.w - 9))
                cy = float(np.clip(row[0], v.top + 8, v.top + v.h - 9))
                ang = math.atan2(row[0] - cy, col[0] - cx)
                tip = (cx + 7 * math.cos(ang), cy + 7 * math.sin(ang))
                back = [
                    (cx + 6 * math.cos(ang + s), cy + 6 * math.sin(ang + s)) for s in (2.4, -2.4)
                ]
                draw.polygon([tip, *back], fill=tuple(int(c) for c in INTERFERER_RGB))
                if self.pos.shape[1]:
                    d = float(np.min(np.linalg.norm(self.pos[k] - p, axis=1)))
                    label = f"{d:.0f} m"
                    w = draw.textlength(label, font=self.small)
                    lx = min(max(cx - w / 2, v.left + 2), v.left + v.w - w - 2)
                    ly = cy + 9 if cy < v.top + v.h / 2 else cy - 22
                    draw.text((lx, ly), label, fill=tuple(int(c) for c in INTERFERER_RGB),
                              font=self.small)  # fmt: skip


def _densify(path: NDArray[np.float64], step: float) -> NDArray[np.float64]:
    """Points along a polyline (P, 3) m at most ``step`` m apart (a drawn line)."""
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    out = [path[:1]]
    for i, length in enumerate(seg):
        m = max(math.ceil(length / max(step, 1e-9)), 1)
        if m > 2000:  # a jump across the view: no line
            out.append(path[i + 1 : i + 2])
            continue
        f = np.linspace(0, 1, m + 1)[1:, None]
        out.append(path[i] + f * (path[i + 1] - path[i]))
    return np.concatenate(out)


def scenario_facts(run_dir: Path) -> tuple[str, float, float]:
    """Name, body radius (m) and d_E1 (m) of the run's scenario (defaults if unreadable)."""
    from shoal.inputs import flat, load_yaml_file

    try:
        doc = load_yaml_file(run_dir / "scenario.yaml", "scenario")
        return (
            flat(str(doc.get("name", run_dir.name)), 60),
            float(doc["swarm"]["body_radius"]),
            float(doc["params"]["escape"]["d_e1"]),
        )
    except (ValueError, KeyError, TypeError, AttributeError, OSError):
        return run_dir.name, 0.25, 10.0


def render_frames(
    run: dict,
    *,
    fps: float,
    speed: float = 1.0,
    t_from: float | None = None,
    t_to: float | None = None,
    width: int = 800,
    style: str = "auto",
    trail: float = 2.0,
    title: str = "",
    body_radius: float = 0.25,
    focus: float = 20.0,
):
    """The frames of a loaded run (:func:`shoal.view.plots.load_run`), lazily.

    Parameters
    ----------
    run : dict
        ``times`` (K,) s, ``positions`` (K, N, 3) m, ``modes`` (K, N), ``interferers``
        (K, M, 3) m.
    fps : float
        Frames per second of the video.
    speed : float
        Simulated seconds per second of video.
    t_from, t_to : float, optional
        The simulated span shown [s] (default: the whole run).
    width : int
        Frame width [px]; the height follows from the swarm's extent.
    style : str
        ``points`` (a disc per agent), ``density`` or ``auto`` (density from
        :data:`DENSITY_FROM` agents).
    trail : float
        Length of the agents' trails [s] (the interferers': three times that).
    body_radius : float
        Drawn radius of an agent [m] (at least 1 px).
    focus : float
        An interferer widens the view only where it is closer than this to an agent [m].

    Returns
    -------
    (renderer, frame_times, frame_steps)
        ``renderer.frame(k, t)`` draws one (H, W, 3) uint8 frame; ``frame_times`` (F,) s and
        ``frame_steps`` (F,) the recorded index each frame shows.
    """
    times = np.asarray(run["times"], dtype=float)
    if not len(times):
        raise ValueError("the run recorded no step: nothing to animate")
    t0 = float(times[0]) if t_from is None else float(t_from)
    t1 = float(times[-1]) if t_to is None else float(t_to)
    if t0 > times[-1] or t1 < times[0]:
        raise ValueError(
            f"the span {t0:g} s to {t1:g} s is outside the run ({times[0]:g} s to {times[-1]:g} s)"
        )
    if t1 < t0:
        raise ValueError(f"--to = {t1:g} s is before --from = {t0:g} s")
    n = run["positions"].shape[1]
    if style == "auto":
        style = "density" if n >= DENSITY_FROM else "points"
    if style not in ("points", "density"):
        raise ValueError(f"style = {style!r}: must be auto, points or density")
    frame_times = np.arange(t0, t1 + 1e-9, speed / fps)
    steps = np.clip(np.searchsorted(times, frame_times + 1e-9, side="right") - 1, 0, len(times) - 1)
    span = (int(steps[0]), int(steps[-1]))
    renderer = _Renderer(
        times, run["positions"], run["modes"], run["interferers"], span, title, width, style,
        trail, body_radius, focus, run.get("obstacles"),
    )  # fmt: skip
    return renderer, frame_times, steps


def check_available(fmt: str) -> None:
    """Raise ``ImportError`` naming the extra when the writer of ``fmt`` (mp4, gif) is
    missing."""
    missing = []
    for mod in ("PIL",) + (("imageio_ffmpeg",) if fmt == "mp4" else ()):
        try:
            __import__(mod)
        except ImportError:
            missing.append({"PIL": "pillow", "imageio_ffmpeg": "imageio-ffmpeg"}[mod])
    if missing:
        raise ImportError(
            f"shoal animate needs the viz extra ({', '.join(missing)} missing): "
            "pip install 'shoal[viz]'"
        )


def animate_run(
    run_dir: str | Path,
    out: str | Path | None = None,
    *,
    fps: float | None = None,
    speed: float = 1.0,
    t_from: float | None = None,
    t_to: float | None = None,
    width: int | None = None,
    style: str = "auto",
    trail: float = 2.0,
    log: Callable[[str], None] | None = None,
) -> AnimationInfo:
    """Write the animation of ``run_dir`` to ``out`` (``.mp4`` or ``.gif``; default
    ``RUN_DIR/animation.mp4``).

    ``fps`` defaults to 20 for MP4 and 10 for GIF, ``width`` to 800 px (MP4) and 560 px (GIF);
    ``speed`` is simulated seconds per second of video; ``t_from`` / ``t_to`` [s] cut the
    span; ``style`` and ``trail`` as in :func:`render_frames`. ``log`` gets a line now and
    then (reading, progress). Returns what was written.
    """
    from shoal.sim.recording import staged_output
    from shoal.view.plots import load_run

    run_dir = Path(run_dir)
    path = Path(out) if out is not None else run_dir / "animation.mp4"
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in ("mp4", "gif"):
        raise ValueError(f"--out {path}: the file must end in .mp4 or .gif")
    if speed <= 0:
        raise ValueError(f"--speed = {speed:g}: must be > 0")
    check_available(fmt)
    fps = float(fps if fps is not None else (20 if fmt == "mp4" else 10))
    if not 0 < fps <= 120:
        raise ValueError(f"--fps = {fps:g}: must be in (0, 120]")
    width = int(width if width is not None else (800 if fmt == "mp4" else 560))
    width = int(math.ceil(width / 16) * 16)
    run = load_run(run_dir, log=log)
    name, body, d_e1 = scenario_facts(run_dir)
    renderer, frame_times, steps = render_frames(
        run, fps=fps, speed=speed, t_from=t_from, t_to=t_to, width=width, style=style,
        trail=trail, title=name, body_radius=body, focus=2 * d_e1,
    )  # fmt: skip
    path.parent.mkdir(parents=True, exist_ok=True)
    total = len(frame_times)
    say = log or (lambda _s: None)
    say(
        f"rendering {total} frames ({renderer.width}x{renderer.height} px, {fps:g} fps, "
        f"{renderer.style}) to {path}"
    )

    def frames():
        for i, (t, k) in enumerate(zip(frame_times, steps, strict=True)):
            if i and i % 200 == 0:
                say(f"  frame {i}/{total}")
            yield renderer.frame(int(k), float(t))

    # under a name of this process's own, renamed into place when whole: two animations of
    # one file at once never write into each other's
    with staged_output(path) as tmp:
        with open(tmp, "wb"):  # an unwritable place is named here, not in ffmpeg's broken pipe
            pass
        if fmt == "mp4":
            _write_mp4(tmp, frames(), renderer.width, renderer.height, fps)
        else:
            _write_gif(tmp, frames(), fps)
    return AnimationInfo(
        path, total, renderer.width, renderer.height, fps, float(frame_times[0]),
        float(frame_times[-1]), renderer.style,
    )  # fmt: skip


def _write_mp4(path: Path, frames, width: int, height: int, fps: float) -> None:
    import imageio_ffmpeg

    writer = imageio_ffmpeg.write_frames(
        str(path), (width, height), fps=fps, codec="libx264", pix_fmt_out="yuv420p",
        quality=7, macro_block_size=16, output_params=["-movflags", "+faststart"],
        ffmpeg_log_level="error",
    )  # fmt: skip
    writer.send(None)
    try:
        for f in frames:
            writer.send(np.ascontiguousarray(f).tobytes())
    finally:
        writer.close()


def _gif_palette(first: NDArray[np.uint8]):
    """A palette for every frame: the first frame's colours and every colour a later frame
    may bring (the modes, the interferer, the density ramp, trails blended into the
    background), so that an agent turning Active stays orange."""
    from PIL import Image

    keys = [MODE_RGB, INTERFERER_RGB[None], RIM_RGB[None]]
    f = np.linspace(0, 1, 24)[:, None]
    keys.append((DENSITY_LOW + (DENSITY_HIGH - DENSITY_LOW) * f).astype(np.uint8))
    keys.append((PASSIVE_LOW + (PASSIVE_HIGH - PASSIVE_LOW) * f).astype(np.uint8))
    for rgb in (*MODE_RGB, INTERFERER_RGB):
        keys.append((250 + (rgb.astype(float) - 250) * f[::3]).astype(np.uint8))
    strip = np.concatenate(keys)
    reps = max(1, first.shape[0] * first.shape[1] // (20 * len(strip)))
    sample = np.concatenate([first.reshape(-1, 3), np.repeat(strip, reps, axis=0)])
    img = Image.fromarray(sample[None, :, :])
    return img.quantize(colors=255, method=Image.Quantize.MEDIANCUT)


def _write_gif(path: Path, frames, fps: float) -> None:
    from PIL import Image

    images = []
    palette = None
    for f in frames:
        img = Image.fromarray(f)
        if palette is None:  # one palette for the whole GIF: stable colours, fast frames
            palette = _gif_palette(f)
        images.append(img.quantize(palette=palette, dither=Image.Dither.NONE))
    if not images:
        raise ValueError("no frame to write")
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=round(1000 / fps), loop=0,
        optimize=False, disposal=1,
    )  # fmt: skip
