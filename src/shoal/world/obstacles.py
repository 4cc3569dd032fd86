"""Static obstacles of the world: poles, boxes, walls, a generated forest and the ground.

A scenario's ``world.obstacles`` lists the obstacles one by one, each tagged by ``kind``:

* ``cylinder``: a vertical pole or tree trunk, ``center`` (x, y) m, ``radius`` m, from
  ``base`` (m, default 0) up ``height`` m (None: no top);
* ``box``: ``center`` (x, y, z) m, ``size`` (x, y, z) m along its own axes, turned by ``yaw``
  rad about the vertical;
* ``wall``: a vertical slab along the segment ``start`` -> ``end`` (x, y) m, ``thickness`` m
  across it, from ``base`` up ``height`` m (None: no top). It is a box.

``world.forest`` (:class:`ForestConfig`) adds a field of poles drawn in a rectangle from the
forest stream of the scenario's seed (its own stream: adding a forest changes no other draw),
keeping ``min_gap`` between pole surfaces and out of the ``clear`` discs.

:class:`ObstacleWorld` holds every obstacle as arrays (cylinders and boxes; walls are boxes)
and answers, for many points at once, the closest point of every obstacle within a range
(:meth:`ObstacleWorld.closest`): candidate obstacles come from a k-d tree on their horizontal
centres (scipy's ``cKDTree``), so the cost grows with the pairs found, not with N x M. In 3-D
with ``world.ground`` the ground plane is an obstacle too (the point straight below).

This module is world-side: the onboard controller never reads it. What an agent perceives of
the obstacles is :mod:`shoal.world.sensors.obstacles`; what it does with them, the static-obstacle
separation set of :class:`shoal.onboard.controller.ControllerConfig`.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Annotated, Literal, Self

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, model_validator

from shoal.config import MAX_DISTANCE, ConfigModel, Coordinate
from shoal.onboard.params import ParamsError

if TYPE_CHECKING:
    from scipy.spatial import cKDTree

__all__ = [
    "BoxConfig",
    "ClearArea",
    "CylinderConfig",
    "ForestConfig",
    "ObstacleConfig",
    "ObstacleWorld",
    "ReplicaObstacles",
    "WallConfig",
    "forest_poles",
]

Array = NDArray[np.float64]
Point2 = tuple[Coordinate, Coordinate]
Point3 = tuple[Coordinate, Coordinate, Coordinate]
Length = Annotated[float, Field(gt=0, le=MAX_DISTANCE)]


class CylinderConfig(ConfigModel):
    """A vertical cylinder (a pole, a tree trunk)."""

    kind: Literal["cylinder"] = Field(description="obstacle kind [-]")
    center: Point2 = Field(description="centre of the cylinder's axis (x, y) [m]")
    radius: float = Field(gt=0, le=MAX_DISTANCE, description="radius [m], at most 1000 m")
    base: Coordinate = Field(0.0, description="height of its bottom [m]")
    height: float | None = Field(
        None, gt=0, le=1e6, description="height above the base [m]; None: no top"
    )


class BoxConfig(ConfigModel):
    """A box turned by ``yaw`` about the vertical."""

    kind: Literal["box"] = Field(description="obstacle kind [-]")
    center: Point3 = Field(description="centre (x, y, z) [m]")
    size: tuple[Length, Length, Length] = Field(
        description="edge lengths along the box's own x, y and z axes [m], each in (0, 1000]"
    )
    yaw: float = Field(0.0, ge=-2 * math.pi, le=2 * math.pi, description="turn about z [rad]")


class WallConfig(ConfigModel):
    """A vertical wall along a segment (a box of the segment's length)."""

    kind: Literal["wall"] = Field(description="obstacle kind [-]")
    start: Point2 = Field(description="one end of the wall's centre line (x, y) [m]")
    end: Point2 = Field(description="the other end (x, y) [m]; not the start")
    thickness: float = Field(0.2, gt=0, le=MAX_DISTANCE, description="thickness [m]")
    base: Coordinate = Field(0.0, description="height of its bottom [m]")
    height: float | None = Field(
        None, gt=0, le=1e6, description="height above the base [m]; None: no top"
    )

    @model_validator(mode="after")
    def _long(self) -> Self:
        if self.start == self.end:
            raise ValueError(f"end = {list(self.end)}: the wall's end must differ from its start")
        return self


ObstacleConfig = Annotated[CylinderConfig | BoxConfig | WallConfig, Field(discriminator="kind")]


class ClearArea(ConfigModel):
    """A disc the forest leaves free of poles (where the swarm starts, for example)."""

    center: Point2 = Field(description="centre (x, y) [m]")
    radius: float = Field(gt=0, le=1e6, description="radius [m]")


class ForestConfig(ConfigModel):
    """A field of vertical poles drawn at random in a rectangle (the ``forest`` stream).

    Poles are placed one at a time: a candidate centre uniform in ``region``, a radius uniform
    in ``radius``; it is kept when its surface is at least ``min_gap`` from every pole kept so
    far and the pole lies outside every ``clear`` disc. ``count`` poles (or ``density`` per
    square metre of the region) must fit in ``max_tries`` candidates, else the scenario is
    rejected.
    """

    region: tuple[Coordinate, Coordinate, Coordinate, Coordinate] = Field(
        description="the rectangle (x_min, y_min, x_max, y_max) the pole centres lie in [m]"
    )
    count: int | None = Field(None, ge=0, le=100_000, description="number of poles [-]")
    density: float | None = Field(
        None, gt=0, le=10.0, description="poles per square metre of the region [m^-2]"
    )
    radius: tuple[Length, Length] = Field(
        (0.15, 0.3), description="pole radii are uniform in (min, max) [m]"
    )
    min_gap: float = Field(
        2.0, ge=0, le=MAX_DISTANCE, description="least gap between two poles' surfaces [m]"
    )
    height: float | None = Field(
        None, gt=0, le=1e6, description="pole height above the base [m]; None: no top"
    )
    base: Coordinate = Field(0.0, description="height of the poles' bottoms [m]")
    clear: list[ClearArea] = Field(
        default_factory=list, max_length=1000, description="discs kept free of poles"
    )
    max_tries: int = Field(100_000, ge=1, le=10_000_000, description="candidates drawn at most [-]")

    @model_validator(mode="after")
    def _valid(self) -> Self:
        x0, y0, x1, y1 = self.region
        if not (x0 < x1 and y0 < y1):
            raise ValueError(
                f"region = {list(self.region)}: give (x_min, y_min, x_max, y_max) with "
                "x_min < x_max and y_min < y_max"
            )
        if (self.count is None) == (self.density is None):
            raise ValueError("give exactly one of count, density (the number of poles)")
        if self.radius[0] > self.radius[1]:
            raise ValueError(f"radius = {list(self.radius)}: give (min, max) with min <= max")
        return self

    @property
    def pole_count(self) -> int:
        """The number of poles to place."""
        if self.count is not None:
            return self.count
        x0, y0, x1, y1 = self.region
        return round(self.density * (x1 - x0) * (y1 - y0))  # type: ignore[operator]


#: Forest candidates drawn at once (:func:`forest_poles`).
_FOREST_CHUNK = 64


def forest_poles(cfg: ForestConfig, rng: np.random.Generator) -> Array:
    """The poles of a forest, (K, 3): centre x, y m and radius m, in placement order.

    Every draw comes from ``rng`` (three uniforms per candidate: x, y, radius), so the same
    seed gives the same forest. Raises ParamsError (a ValueError) naming ``world.forest``
    when fewer than
    ``cfg.pole_count`` poles fit in ``cfg.max_tries`` candidates.
    """
    want = cfg.pole_count
    x0, y0, x1, y1 = cfg.region
    r0, r1 = cfg.radius
    clear = np.array([[*c.center, c.radius] for c in cfg.clear]).reshape(-1, 3)
    poles = np.empty((want, 3))
    k = tries = 0
    while k < want and tries < cfg.max_tries:
        # the next candidates in one draw (the stream's values in the order of one draw of
        # three per candidate), each tested as if alone against the poles kept before it
        u = rng.random((min(_FOREST_CHUNK, cfg.max_tries - tries), 3))
        tries += len(u)
        x, y, r = x0 + (x1 - x0) * u[:, 0], y0 + (y1 - y0) * u[:, 1], r0 + (r1 - r0) * u[:, 2]
        free = np.ones(len(u), dtype=bool)
        if len(clear):
            free = ~np.any(
                np.hypot(clear[None, :, 0] - x[:, None], clear[None, :, 1] - y[:, None])
                < clear[None, :, 2] + r[:, None],
                axis=1,
            )
        c = 0  # the first candidate not yet decided
        while k < want:
            cand = c + np.flatnonzero(free[c:])
            if k and len(cand):
                kept = poles[:k]
                gaps = (
                    np.hypot(kept[None, :, 0] - x[cand, None], kept[None, :, 1] - y[cand, None])
                    - kept[None, :, 2]
                    - r[cand, None]
                )
                cand = cand[~np.any(gaps < cfg.min_gap, axis=1)]
            if not len(cand):
                break
            c = int(cand[0])
            poles[k] = x[c], y[c], r[c]
            k += 1
            c += 1
    if k < want:
        raise ParamsError(
            f"world.forest: only {k} of {want} poles fit in {cfg.max_tries} tries with "
            f"min_gap = {cfg.min_gap:g} m: lower count / density or min_gap, or widen region"
        )
    return poles


class ObstacleWorld:
    """Every static obstacle of a run, as arrays, and the closest points to many points.

    Parameters
    ----------
    cylinders : array_like, shape (C, 5)
        Per cylinder: centre x, y m, radius m, bottom and top heights m (top may be inf).
    boxes : array_like, shape (B, 7)
        Per box: centre x, y m, yaw rad, half lengths along its own x and y m, bottom and top
        heights m (either may be infinite).
    ground : float or None
        Height of the ground plane, m, sensed as an obstacle (3-D runs); None: not one.

    Obstacle ids: cylinders ``0..C-1``, boxes ``C..C+B-1``, the ground ``C+B``.
    """

    def __init__(self, cylinders: Array, boxes: Array, ground: float | None = None) -> None:
        self.cylinders = np.ascontiguousarray(cylinders, dtype=float).reshape(-1, 5)
        self.boxes = np.ascontiguousarray(boxes, dtype=float).reshape(-1, 7)
        self.ground = None if ground is None else float(ground)
        self._cyl_tree = _tree(self.cylinders[:, :2])
        self._box_tree = _tree(self.boxes[:, :2])
        self._cyl_reach = float(self.cylinders[:, 2].max(initial=0.0))
        self._box_reach = float(np.hypot(self.boxes[:, 3], self.boxes[:, 4]).max(initial=0.0))

    @classmethod
    def build(
        cls,
        obstacles: list,
        forest: ForestConfig | None,
        ground: float | None,
        rng: np.random.Generator,
    ) -> ObstacleWorld:
        """From a scenario's ``world.obstacles`` and ``world.forest`` (poles drawn from
        ``rng``, the forest stream) and the sensed ground height (or None)."""
        cyl, box = [], []
        for o in obstacles:
            if isinstance(o, CylinderConfig):
                top = math.inf if o.height is None else o.base + o.height
                cyl.append((*o.center, o.radius, o.base, top))
            elif isinstance(o, BoxConfig):
                (x, y, z), (sx, sy, sz) = o.center, o.size
                box.append((x, y, o.yaw, sx / 2, sy / 2, z - sz / 2, z + sz / 2))
            else:
                (ax, ay), (bx, by) = o.start, o.end
                top = math.inf if o.height is None else o.base + o.height
                half = math.hypot(bx - ax, by - ay) / 2
                yaw = math.atan2(by - ay, bx - ax)
                box.append(((ax + bx) / 2, (ay + by) / 2, yaw, half, o.thickness / 2, o.base,
                            top))  # fmt: skip
        if forest is not None:
            top = math.inf if forest.height is None else forest.base + forest.height
            for x, y, r in forest_poles(forest, rng):
                cyl.append((x, y, r, forest.base, top))
        return cls(np.array(cyl).reshape(-1, 5), np.array(box).reshape(-1, 7), ground)

    def to_doc(self) -> dict:
        """The obstacles as a JSON document (``obstacles.json`` of a run folder): cylinders
        ``[x, y, radius, bottom, top]`` and boxes ``[x, y, yaw, half_x, half_y, bottom, top]``
        (m, rad; an infinite height as None), and the ground height (m or None)."""

        def rows(a: Array) -> list[list[float | None]]:
            return [[None if math.isinf(v) else float(v) for v in row] for row in a]

        return {"cylinders": rows(self.cylinders), "boxes": rows(self.boxes),
                "ground": self.ground}  # fmt: skip

    @classmethod
    def from_doc(cls, doc: dict) -> ObstacleWorld:
        """Back from :meth:`to_doc` (None heights as infinite: a bottom as -inf, a top as
        +inf)."""

        def arr(rows: list, width: int) -> Array:
            out = np.array(
                [[np.nan if v is None else v for v in row] for row in rows], dtype=float
            ).reshape(-1, width)
            bottom, top = out[:, -2], out[:, -1]
            bottom[np.isnan(bottom)], top[np.isnan(top)] = -math.inf, math.inf
            return out

        return cls(arr(doc["cylinders"], 5), arr(doc["boxes"], 7), doc.get("ground"))

    def box_corners(self) -> Array:
        """The boxes' (and walls') corners in the horizontal plane, (B, 4, 2) m."""
        x, y, yaw, hx, hy = (self.boxes[:, k] for k in range(5))
        c, s = np.cos(yaw), np.sin(yaw)
        local = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], dtype=float)
        lx = local[None, :, 0] * hx[:, None]
        ly = local[None, :, 1] * hy[:, None]
        return np.stack(
            [x[:, None] + c[:, None] * lx - s[:, None] * ly,
             y[:, None] + s[:, None] * lx + c[:, None] * ly],
            axis=-1,
        )  # fmt: skip

    @property
    def count(self) -> int:
        """Number of obstacles, the ground included."""
        return len(self.cylinders) + len(self.boxes) + (self.ground is not None)

    def __len__(self) -> int:
        return self.count

    def closest(
        self, positions: Array, radius: float, inside: str = "zero"
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], Array]:
        """The closest point of every obstacle within ``radius`` of each point.

        Parameters
        ----------
        positions : ndarray, shape (N, 3)
            The points, m (the agents' true positions).
        radius : float
            Range, m: pairs whose closest point is farther are left out.
        inside : {"zero", "out"}
            What a point inside an obstacle gets: ``"zero"``, a zero vector (the closest
            point of a solid is the point itself); ``"out"``, the way out: minus the vector
            to the nearest point of the obstacle's surface (``-depth * n``, ``n`` the outward
            normal there, ``depth`` m how deep the point is), so that a term pushing away from
            the reported point pushes the point out (the ground: the point pushed up). A point
            on the axis of a cylinder goes out along +x.

        Returns
        -------
        owner : ndarray of intp, shape (P,)
            The point of each pair, sorted (then by obstacle id).
        obstacle : ndarray of intp, shape (P,)
            The obstacle id of each pair.
        rel : ndarray, shape (P, 3)
            Closest point of the obstacle minus the point, m (for a point inside it, as
            ``inside`` says).
        """
        out = _way_out(inside)
        pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3)
        kinds = ((self._cyl_tree, self._cyl_reach), (self._box_tree, self._box_reach))
        pairs = [
            _candidates(pos, tree, radius + reach) if tree is not None and len(pos) else None
            for tree, reach in kinds
        ]
        (ci, cj, crel), (bi, bj, brel), (gi, grel) = self.closest_of(pos, pairs, radius, out)
        c = len(self.cylinders)
        ground = np.full(len(gi), c + len(self.boxes), dtype=np.intp)
        return _sorted([ci, bi, gi], [cj, bj + c, ground], [crel, brel, grel])

    def closest_of(
        self, pos: Array, pairs: list, radius: float, out: bool
    ) -> tuple[tuple, tuple, tuple]:
        """The closest points of candidate pairs: ``pairs`` holds the (point, cylinder) and
        the (point, box) candidates (each a pair of index arrays, or None for none). Returns
        the kept (point, cylinder, rel), (point, box, rel) and (point, rel) of the ground, as
        :meth:`closest` computes them (``out``: its ``inside == "out"``)."""
        found = []
        for cand, fn, ways in (
            (pairs[0], self._cylinder_points, self._cylinder_ways),
            (pairs[1], self._box_points, self._box_ways),
        ):
            if cand is None:
                found.append((np.zeros(0, np.intp), np.zeros(0, np.intp), np.zeros((0, 3))))
                continue
            i, j = cand
            rel = fn(pos[i], j) - pos[i]
            keep = np.einsum("ij,ij->i", rel, rel) <= radius * radius
            if out:  # kept however deep the point is
                deep = ~np.any(rel, axis=1)  # inside (or on the surface)
                rel[deep] = ways(pos[i[deep]], j[deep])
            found.append((i[keep], j[keep], rel[keep]))
        if self.ground is not None and len(pos):
            below = self.ground - pos[:, 2]
            i = np.flatnonzero(np.abs(below) <= radius)
            rel = np.zeros((len(i), 3))
            rel[:, 2] = below[i]
            if out:  # under the ground: the way out is up
                rel[:, 2] = np.where(below[i] > 0.0, -below[i], below[i])
            found.append((i, rel))
        else:
            found.append((np.zeros(0, np.intp), np.zeros((0, 3))))
        return found[0], found[1], found[2]

    def clearance(
        self, positions: Array, radius: float
    ) -> tuple[Array, NDArray[np.intp], NDArray[np.intp], Array]:
        """Distance of each point to its closest obstacle (inf beyond ``radius`` m), (N,) m,
        with the pairs within ``radius``: owner, obstacle id, distance (m) of each."""
        owner, obstacle, rel = self.closest(positions, radius)
        dist = np.sqrt(np.einsum("ij,ij->i", rel, rel))
        near = np.full(len(positions), np.inf)
        np.minimum.at(near, owner, dist)
        return near, owner, obstacle, dist

    # -- the closest points of each kind -----------------------------------------------------
    def _cylinder_points(self, p: Array, j: NDArray[np.intp]) -> Array:
        cy = self.cylinders[j]
        dx, dy = p[:, 0] - cy[:, 0], p[:, 1] - cy[:, 1]
        h = np.hypot(dx, dy)
        with np.errstate(invalid="ignore", divide="ignore"):
            scale = np.where(h > cy[:, 2], cy[:, 2] / h, 1.0)
        out = np.empty_like(p)
        out[:, 0] = cy[:, 0] + dx * scale
        out[:, 1] = cy[:, 1] + dy * scale
        out[:, 2] = np.clip(p[:, 2], cy[:, 3], cy[:, 4])
        return out

    def _cylinder_ways(self, p: Array, j: NDArray[np.intp]) -> Array:
        """Points inside cylinders ``j``: minus the vector to the nearest surface point
        (through the side, the top or the bottom), m."""
        cy = self.cylinders[j]
        dx, dy = p[:, 0] - cy[:, 0], p[:, 1] - cy[:, 1]
        h = np.hypot(dx, dy)
        with np.errstate(invalid="ignore", divide="ignore"):
            nx = np.where(h > 0, dx / h, 1.0)
            ny = np.where(h > 0, dy / h, 0.0)
        depths = np.stack([cy[:, 2] - h, cy[:, 4] - p[:, 2], p[:, 2] - cy[:, 3]], axis=1)
        face = np.argmin(depths, axis=1)
        depth = depths[np.arange(len(p)), face]
        normal = np.zeros_like(p)
        side = face == 0
        normal[side, 0], normal[side, 1] = nx[side], ny[side]
        normal[face == 1, 2] = 1.0
        normal[face == 2, 2] = -1.0
        return -depth[:, None] * normal

    def _box_ways(self, p: Array, j: NDArray[np.intp]) -> Array:
        """Points inside boxes ``j``: minus the vector to the nearest surface point (its
        nearest face), m."""
        bx = self.boxes[j]
        cos, sin = np.cos(bx[:, 2]), np.sin(bx[:, 2])
        tx, ty = p[:, 0] - bx[:, 0], p[:, 1] - bx[:, 1]
        lx, ly = cos * tx + sin * ty, -sin * tx + cos * ty
        depths = np.stack([bx[:, 3] - lx, bx[:, 3] + lx, bx[:, 4] - ly, bx[:, 4] + ly,
                           bx[:, 6] - p[:, 2], p[:, 2] - bx[:, 5]], axis=1)  # fmt: skip
        face = np.argmin(depths, axis=1)
        depth = depths[np.arange(len(p)), face]
        local = np.array([[1.0, 0, 0], [-1.0, 0, 0], [0, 1.0, 0], [0, -1.0, 0], [0, 0, 1.0],
                          [0, 0, -1.0]])[face]  # fmt: skip
        normal = np.stack([cos * local[:, 0] - sin * local[:, 1],
                           sin * local[:, 0] + cos * local[:, 1], local[:, 2]], axis=1)  # fmt: skip
        return -depth[:, None] * normal

    def _box_points(self, p: Array, j: NDArray[np.intp]) -> Array:
        bx = self.boxes[j]
        cos, sin = np.cos(bx[:, 2]), np.sin(bx[:, 2])
        tx, ty = p[:, 0] - bx[:, 0], p[:, 1] - bx[:, 1]
        lx = np.clip(cos * tx + sin * ty, -bx[:, 3], bx[:, 3])
        ly = np.clip(-sin * tx + cos * ty, -bx[:, 4], bx[:, 4])
        out = np.empty_like(p)
        out[:, 0] = bx[:, 0] + (cos * lx - sin * ly)
        out[:, 1] = bx[:, 1] + (sin * lx + cos * ly)
        out[:, 2] = np.clip(p[:, 2], bx[:, 5], bx[:, 6])
        return out


class ReplicaObstacles:
    """The static obstacles of R replicas (one :class:`ObstacleWorld` each), answering for the
    points of every replica at once, each point seeing only its own replica's obstacles.

    The points are R groups of ``group`` rows (replica r owns rows ``r * group`` to
    ``r * group + group - 1``). :meth:`closest` gives each replica's rows what its own world's
    :meth:`ObstacleWorld.closest` gives them, bit for bit: the candidate pairs of all replicas
    come from one k-d tree, each replica's obstacle centres and points shifted apart along x
    (no candidate joins two replicas), kept with the horizontal test the world's own tree
    applies (``dx * dx + dy * dy <= reach * reach`` on the true coordinates), and the closest
    points are computed by :meth:`ObstacleWorld.closest_of` on the true coordinates.

    Parameters
    ----------
    worlds : list of ObstacleWorld
        One per replica, in replica order (all with the ground or all without).
    group : int
        Rows per replica of the points asked about.
    """

    def __init__(self, worlds: list[ObstacleWorld], group: int) -> None:
        self.worlds = worlds
        self.group = int(group)
        self.replicas = len(worlds)
        self.ground = worlds[0].ground
        #: all replicas' obstacles in one world (ids replica by replica)
        self.all = ObstacleWorld(
            np.concatenate([w.cylinders for w in worlds]),
            np.concatenate([w.boxes for w in worlds]), self.ground,
        )  # fmt: skip
        self._first = [
            np.cumsum([0] + [len(getattr(w, kind)) for w in worlds])
            for kind in ("cylinders", "boxes")
        ]
        #: each replica's reach of a cylinder and of a box (their largest horizontal extent)
        self._reaches = [
            np.array([w._cyl_reach for w in worlds]), np.array([w._box_reach for w in worlds])
        ]
        self._trees: dict[tuple[int, float], tuple] = {}
        #: the most obstacles of a replica (the ground included)
        self.count = max(w.count for w in worlds)

    def __getitem__(self, r: int) -> ObstacleWorld:
        return self.worlds[r]

    def _tree(self, kind: int, reach: float) -> tuple | None:
        """The k-d tree of kind ``kind``'s centres, replica r shifted by ``r * span`` along x,
        for candidates within ``reach`` m: (tree, span, x_min, x_max, replica of each)."""
        key = (kind, reach)
        if key not in self._trees:
            first = self._first[kind]
            rows = self.all.cylinders if kind == 0 else self.all.boxes
            if not len(rows):
                self._trees[key] = None
                return None
            x0, x1 = float(rows[:, 0].min()), float(rows[:, 0].max())
            span = (x1 - x0) + 2.0 * reach + 2.0
            owner = np.repeat(np.arange(self.replicas), np.diff(first))
            centres = rows[:, :2].copy()
            centres[:, 0] += owner * span
            self._trees[key] = (_tree(centres), span, x0, x1, owner)
        return self._trees[key]

    def _candidates(self, pos: Array, kind: int, radius: float) -> tuple | None:
        reaches = radius + self._reaches[kind]  # each replica's own, as its tree's search
        reach = float(reaches.max())
        got = self._tree(kind, reach)
        if got is None or not len(pos):
            return None
        tree, span, x0, x1, owner = got
        rows = self.all.cylinders if kind == 0 else self.all.boxes
        near = np.flatnonzero((pos[:, 0] >= x0 - reach - 1.0) & (pos[:, 0] <= x1 + reach + 1.0))
        shifted = pos[near, :2].copy()
        shifted[:, 0] += (near // self.group) * span
        i, j = _candidates(shifted, tree, reach + 1e-6)
        i = near[i]
        dx, dy = pos[i, 0] - rows[j, 0], pos[i, 1] - rows[j, 1]
        own = reaches[owner[j]]
        keep = (dx * dx + dy * dy <= own * own) & (i // self.group == owner[j])
        return i[keep], j[keep]

    def closest(
        self, positions: Array, radius: float, inside: str = "zero"
    ) -> tuple[NDArray[np.intp], NDArray[np.intp], Array]:
        """:meth:`ObstacleWorld.closest` of every replica's rows with its own obstacles:
        owner (the row over all replicas, sorted), obstacle (its id in its replica's world)
        and rel (m)."""
        out = _way_out(inside)
        pos = np.ascontiguousarray(positions, dtype=float).reshape(-1, 3)
        pairs = [self._candidates(pos, kind, radius) for kind in (0, 1)]
        (ci, cj, crel), (bi, bj, brel), (gi, grel) = self.all.closest_of(pos, pairs, radius, out)
        (cf, bf), g = self._first, self.group
        rc, rb, rg = ci // g, bi // g, gi // g
        boxes_at = np.diff(cf)  # a replica's boxes follow its cylinders
        ground = boxes_at[rg] + np.diff(bf)[rg]
        return _sorted(
            [ci, bi, gi], [cj - cf[rc], bj - bf[rb] + boxes_at[rb], ground], [crel, brel, grel]
        )

    def clearance(
        self, positions: Array, radius: float
    ) -> tuple[Array, NDArray[np.intp], NDArray[np.intp], Array]:
        """:meth:`ObstacleWorld.clearance` of every replica's rows with its own obstacles."""
        return ObstacleWorld.clearance(self, positions, radius)  # type: ignore[arg-type]


def _way_out(inside: str) -> bool:
    """Whether ``inside`` asks for the way out (``"out"``), else the zero vector (``"zero"``)."""
    if inside not in ("zero", "out"):
        raise ValueError(f"inside = {inside!r}: give 'zero' or 'out'")
    return inside == "out"


def _sorted(
    owners: list, ids: list, rels: list
) -> tuple[NDArray[np.intp], NDArray[np.intp], Array]:
    """The pairs joined and sorted by owner, then obstacle id."""
    owner = np.concatenate(owners).astype(np.intp)
    obstacle = np.concatenate(ids).astype(np.intp)
    order = np.lexsort((obstacle, owner))
    return owner[order], obstacle[order], np.concatenate(rels)[order]


def _tree(centres: Array) -> cKDTree | None:
    """A k-d tree of ``centres`` (M, 2), None for none. scipy.spatial is imported here, at the
    first tree, not with this module: it takes a noticeable part of a small run's start-up, and
    a run without obstacles builds no tree."""
    if not len(centres):
        return None
    from scipy.spatial import cKDTree

    return cKDTree(centres)


def _candidates(
    pos: Array, tree: cKDTree, radius: float
) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
    """Pairs (point, obstacle) whose horizontal centre distance is at most ``radius`` m."""
    from scipy.spatial import cKDTree

    found = cKDTree(pos[:, :2]).sparse_distance_matrix(tree, radius, output_type="ndarray")
    i = np.asarray(found["i"], dtype=np.intp)
    j = np.asarray(found["j"], dtype=np.intp)
    return i, j
