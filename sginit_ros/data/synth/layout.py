"""What stands along the road: facades, poles, trees, parked and moving cars.

Everything is placed in road coordinates (arc length s along the drive line,
lateral offset u, positive to the left) and stored in world coordinates as
arrays of simple primitives the renderer intersects analytically.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from sginit_ros.data.synth.presets import Preset
from sginit_ros.data.synth.trajectory import DriveLine

# Cross-section of the street, lateral offsets from the drive line (left positive).
LANE_WIDTH = 3.5
ROAD_RIGHT = -4.0  # right road edge (a parking strip lies between -4.0 and -1.9)
ROAD_LEFT = 5.25  # left road edge (the oncoming lane is centred at +3.5)
SIDEWALK = 3.0
CURB = 0.15

# Materials (renderer ids).
SKY, GROUND, FACADE, CAR, POLE, TRUNK, FOLIAGE, VEHICLE = range(8)


@dataclass
class Boxes:
    """Oriented boxes: centre (N,3), half extents (N,3), yaw (N,), colour (N,3)."""

    center: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    half: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    yaw: np.ndarray = field(default_factory=lambda: np.zeros(0))
    color: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    glass: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))  # cabin: windows

    @staticmethod
    def concat(items: list["Boxes"]) -> "Boxes":
        if not items:
            return Boxes()
        return Boxes(*(np.concatenate([getattr(b, k) for b in items]) for k in
                       ("center", "half", "yaw", "color", "glass")))


@dataclass
class Layout:
    line: DriveLine
    # Facade quads: vertical rectangles from p0 to p1, 0..height; normal faces the street.
    quad_p0: np.ndarray
    quad_p1: np.ndarray
    quad_height: np.ndarray
    quad_normal: np.ndarray
    quad_offset: np.ndarray  # texture coordinate along the block at p0
    quad_block: np.ndarray
    block_color: np.ndarray  # (B, 3)
    block_windows: np.ndarray  # (B, 4): spacing x, floor height, window w, window h (0 = none)
    block_seed: np.ndarray  # (B,)
    cyl_center: np.ndarray  # (C, 2)
    cyl_radius: np.ndarray
    cyl_z: np.ndarray  # (C, 2)
    cyl_kind: np.ndarray  # POLE or TRUNK
    sph_center: np.ndarray  # (S, 3)
    sph_radius: np.ndarray
    parked: Boxes
    vehicles: list["MovingVehicle"]
    texture_strength: float
    light: float
    road_grid: "RoadGrid"

    def vehicle_boxes(self, t: float, camera_s: float) -> Boxes:
        return Boxes.concat([v.boxes(self.line, t, camera_s) for v in self.vehicles])


@dataclass
class MovingVehicle:
    u: float  # lane offset
    s0: float  # arc length at t = 0 (or gap to the camera when follow=True)
    speed: float  # m/s along +s (negative: oncoming)
    length: float
    width: float
    height: float
    color: np.ndarray
    follow: bool = False  # keeps a varying gap ahead of the camera
    phase: float = 0.0

    def boxes(self, line: DriveLine, t: float, camera_s: float) -> Boxes:
        if self.follow:
            s = camera_s + self.s0 + 3.0 * np.sin(0.4 * t + self.phase)
        else:
            s = self.s0 + self.speed * t
        xy, heading = line.at(s)
        left = np.array([-np.sin(heading), np.cos(heading)])
        c = xy + self.u * left
        center = np.array([[c[0], c[1], 0.25 + self.height / 2]])
        return Boxes(center, np.array([[self.length / 2, self.width / 2, self.height / 2]]),
                     np.array([float(heading)]), self.color[None], np.array([False]))


class RoadGrid:
    """Road coordinates (s, u) of ground points, via a coarse nearest-sample grid.

    A 1 m grid stores the nearest drive-line sample; a query refines it by
    projecting onto the neighbouring segments, so the result is exact near the road.
    """

    CELL = 1.0
    MAX_DIST = 60.0

    def __init__(self, line: DriveLine):
        self.line = line
        lo = line.xy.min(0) - self.MAX_DIST
        hi = line.xy.max(0) + self.MAX_DIST
        self.origin = lo
        shape = np.ceil((hi - lo) / self.CELL).astype(int) + 1
        gx, gy = np.meshgrid(np.arange(shape[0]), np.arange(shape[1]), indexing="ij")
        centers = np.stack([gx.ravel(), gy.ravel()], 1) * self.CELL + lo
        dist, idx = cKDTree(line.xy).query(centers, distance_upper_bound=self.MAX_DIST, workers=-1)
        idx = np.where(np.isfinite(dist), idx, -1)
        self.nearest = idx.reshape(shape).astype(np.int32)
        seg = np.diff(line.xy, axis=0)
        self.seg_dir = (seg / np.linalg.norm(seg, axis=1, keepdims=True)).astype(np.float32)
        self.xy32 = line.xy.astype(np.float32)
        self.s32 = line.s.astype(np.float32)

    def query(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, u, valid) for ground points; invalid far from any road."""
        ij = np.floor((np.stack([x, y], -1) - self.origin) / self.CELL + 0.5).astype(np.int64)
        ij[..., 0] = np.clip(ij[..., 0], 0, self.nearest.shape[0] - 1)
        ij[..., 1] = np.clip(ij[..., 1], 0, self.nearest.shape[1] - 1)
        near = self.nearest[ij[..., 0], ij[..., 1]]
        valid = near >= 0
        nseg = len(self.seg_dir)
        x, y = x.astype(np.float32), y.astype(np.float32)
        best_d = np.full(x.shape, np.inf, dtype=np.float32)
        best_s = np.zeros(x.shape, dtype=np.float32)
        best_u = np.zeros(x.shape, dtype=np.float32)
        base = np.clip(near, 0, nseg - 1)
        for off in (-2, -1, 0, 1):
            k = np.clip(base + off, 0, nseg - 1)
            px = x - self.xy32[k, 0]
            py = y - self.xy32[k, 1]
            dx, dy = self.seg_dir[k, 0], self.seg_dir[k, 1]
            along = np.clip(px * dx + py * dy, 0.0, self.s32[k + 1] - self.s32[k])
            lat = dx * py - dy * px
            dist = np.hypot(px - along * dx, py - along * dy)
            better = dist < best_d
            best_d = np.where(better, dist, best_d)
            best_s = np.where(better, self.s32[k] + along, best_s)
            best_u = np.where(better, lat, best_u)
        return best_s, best_u, valid


def _offset_points(line: DriveLine, s: np.ndarray, u: float) -> np.ndarray:
    xy, heading = line.at(s)
    left = np.stack([-np.sin(heading), np.cos(heading)], -1)
    return xy + u * left


def _clear_of_road(tree: cKDTree, pts: np.ndarray, clearance: float) -> np.ndarray:
    """True where points keep `clearance` from every part of the drive line."""
    dist, _ = tree.query(pts)
    return dist >= clearance


def build_layout(line: DriveLine, preset: Preset, seed: int) -> Layout:
    rng = np.random.default_rng(seed + 7919)
    tree = cKDTree(line.xy)
    s_min, s_max = line.s[0], line.s[-1]
    tex = preset.texture_strength

    # ---- facades: blocks of quads along both sides
    q_p0, q_p1, q_h, q_n, q_off, q_blk = [], [], [], [], [], []
    b_col, b_win, b_seed = [], [], []
    for side in (-1.0, 1.0):
        edge = ROAD_RIGHT - SIDEWALK if side < 0 else ROAD_LEFT + SIDEWALK
        s = s_min + rng.uniform(0, 5)
        while s < s_max:
            length = rng.uniform(8.0, 30.0)
            gap = rng.uniform(0.0, 5.0) if rng.random() > 0.15 else rng.uniform(8.0, 20.0)
            u = edge + side * rng.uniform(0.0, 6.0)
            block = len(b_col)
            b_col.append(rng.uniform(0.25, 0.85, 3) * rng.uniform(0.7, 1.0))
            has_windows = rng.random() < (0.9 if tex > 0.5 else 0.25)
            b_win.append([rng.uniform(2.0, 3.5), rng.uniform(2.8, 3.4), rng.uniform(0.9, 1.5),
                          rng.uniform(1.2, 1.8)] if has_windows else [0, 0, 0, 0])
            b_seed.append(rng.integers(1, 2**31))
            height = rng.uniform(6.0, 20.0)
            n_v = max(2, int(np.ceil(length / 4.0)) + 1)
            sv = np.linspace(s, min(s + length, s_max), n_v)
            pts = _offset_points(line, sv, u)
            ok = _clear_of_road(tree, pts, abs(u) - 0.75)
            along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
            for a in range(n_v - 1):
                if not (ok[a] and ok[a + 1]):
                    continue
                p0, p1 = (pts[a], pts[a + 1]) if side < 0 else (pts[a + 1], pts[a])
                e = p1 - p0
                if np.linalg.norm(e) < 0.2:
                    continue
                n = np.array([-e[1], e[0]]) / np.linalg.norm(e)
                mid = 0.5 * (p0 + p1)
                to_road = line.at(sv[a])[0] - mid
                if n @ to_road < 0:
                    n = -n
                q_p0.append(p0)
                q_p1.append(p1)
                q_h.append(height)
                q_n.append(n)
                q_off.append(along[a] if side < 0 else along[-1] - along[a + 1])
                q_blk.append(block)
            s += length + gap

    # ---- poles and trees on the sidewalks
    c_ctr, c_r, c_z, c_kind, sp_c, sp_r = [], [], [], [], [], []
    dens = max(preset.object_density, 1e-3)
    for side in (-1.0, 1.0):
        curb_u = ROAD_RIGHT - 0.4 if side < 0 else ROAD_LEFT + 0.4
        tree_u = ROAD_RIGHT - SIDEWALK + 0.9 if side < 0 else ROAD_LEFT + SIDEWALK - 0.9
        s = s_min + rng.uniform(0, 10)
        while s < s_max:
            p = _offset_points(line, np.array([s]), curb_u)
            if _clear_of_road(tree, p, abs(curb_u) - 0.2)[0]:
                c_ctr.append(p[0]); c_r.append(0.12); c_z.append([0.0, rng.uniform(5.5, 8.0)]); c_kind.append(4)
            s += rng.uniform(20.0, 40.0) / dens
        s = s_min + rng.uniform(0, 10)
        while s < s_max:
            p = _offset_points(line, np.array([s]), tree_u)
            if _clear_of_road(tree, p, abs(tree_u) - 0.5)[0]:
                trunk_h = rng.uniform(2.2, 3.2)
                r = rng.uniform(1.3, 2.2)
                c_ctr.append(p[0]); c_r.append(rng.uniform(0.15, 0.25)); c_z.append([0.0, trunk_h + r * 0.5])
                c_kind.append(5)
                sp_c.append([p[0, 0], p[0, 1], trunk_h + r * 0.8]); sp_r.append(r)
            s += rng.uniform(10.0, 30.0) / dens

    # ---- parked cars in the right parking strip
    cars = []
    s = s_min + rng.uniform(0, 15)
    while s < s_max:
        if rng.random() < 0.6 * min(1.0, dens):
            p = _offset_points(line, np.array([s]), -2.95)
            if _clear_of_road(tree, p, 2.5)[0]:
                cars.extend(_car_boxes(p[0], float(line.at(s)[1]), rng))
        s += rng.uniform(5.0, 9.0)
    parked = Boxes.concat(cars)

    vehicles: list[MovingVehicle] = []
    if preset.moving_vehicles:
        for k in range(int((s_max - s_min) / 35)):
            vehicles.append(MovingVehicle(LANE_WIDTH, s_min + 30 + 35 * k + rng.uniform(-8, 8),
                                          -rng.uniform(8.0, 13.0), rng.uniform(4.2, 9.0), 2.0,
                                          rng.uniform(1.4, 3.0), rng.uniform(0.2, 0.9, 3)))
        # A truck ahead in our own lane that fills much of the view.
        vehicles.append(MovingVehicle(0.0, 17.0, 0.0, 8.0, 2.5, 3.2, np.array([0.8, 0.78, 0.7]),
                                      follow=True, phase=rng.uniform(0, 6.28)))

    def arr(x, shape):
        return np.asarray(x, dtype=np.float64).reshape(shape)

    return Layout(
        line=line,
        quad_p0=arr(q_p0, (-1, 2)), quad_p1=arr(q_p1, (-1, 2)), quad_height=arr(q_h, (-1,)),
        quad_normal=arr(q_n, (-1, 2)), quad_offset=arr(q_off, (-1,)), quad_block=np.asarray(q_blk, int),
        block_color=arr(b_col, (-1, 3)), block_windows=arr(b_win, (-1, 4)),
        block_seed=np.asarray(b_seed, np.int64),
        cyl_center=arr(c_ctr, (-1, 2)), cyl_radius=arr(c_r, (-1,)), cyl_z=arr(c_z, (-1, 2)),
        cyl_kind=np.asarray(c_kind, int), sph_center=arr(sp_c, (-1, 3)), sph_radius=arr(sp_r, (-1,)),
        parked=parked, vehicles=vehicles, texture_strength=tex, light=preset.light,
        road_grid=RoadGrid(line),
    )


def _car_boxes(xy: np.ndarray, heading: float, rng: np.random.Generator) -> list[Boxes]:
    length, width = rng.uniform(3.8, 4.8), rng.uniform(1.7, 1.9)
    color = rng.uniform(0.1, 0.9, 3)
    body = Boxes(np.array([[xy[0], xy[1], 0.65]]), np.array([[length / 2, width / 2, 0.4]]),
                 np.array([heading]), color[None], np.array([False]))
    cabin = Boxes(np.array([[xy[0], xy[1], 1.3]]), np.array([[length * 0.3, width / 2 - 0.08, 0.25]]),
                  np.array([heading]), color[None] * 0.8, np.array([True]))
    return [body, cabin]
