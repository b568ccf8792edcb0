"""Ray caster for the synthetic world.

Each pixel is supersampled ss x ss; rays are built with a camera-frame z of 1,
so the ray parameter of a hit *is* its z-depth. Primitives are intersected
analytically, each only inside its projected screen box.
"""
from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from sginit_ros.data.synth import textures as tx
from sginit_ros.data.synth.layout import (CAR, CURB, FACADE, FOLIAGE, GROUND, LANE_WIDTH, POLE, ROAD_LEFT,
                                          ROAD_RIGHT, SIDEWALK, SKY, TRUNK, VEHICLE, Boxes, Layout)

MAX_RANGE = 250.0  # metres; the KITTI depth format stores at most 255.99 m
NEAR = 0.05
SUN = np.array([0.5, 0.35, 0.8]) / np.linalg.norm([0.5, 0.35, 0.8])
AMBIENT, DIFFUSE = 0.55, 0.5
_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool() -> ThreadPoolExecutor:
    # Created lazily so that importing never starts threads (and forked children get their own).
    import os

    pid = os.getpid()
    if pid not in _POOLS:
        _POOLS[pid] = ThreadPoolExecutor(max_workers=2, thread_name_prefix="synth-render")
    return _POOLS[pid]


@dataclass
class RenderOutput:
    rgb: np.ndarray  # HxWx3 float32, linear radiance before exposure, ~[0, 1]
    depth: np.ndarray  # HxW float32 z-depth in metres, 0 = none (sky, beyond range)
    moving: np.ndarray  # HxW bool, pixels on moving vehicles


class Renderer:
    def __init__(self, layout: Layout, K: np.ndarray, size: tuple[int, int], supersample: int = 2,
                 threads: int = 2):
        self.layout = layout
        self.threads = max(1, int(threads))
        self.K = np.asarray(K, dtype=np.float64)
        self.h, self.w = size
        self.ss = int(supersample)
        hs, ws = self.h * self.ss, self.w * self.ss
        offs = (np.arange(self.ss) + 0.5) / self.ss - 0.5
        u = (np.arange(self.w)[:, None] + offs[None]).ravel()
        v = (np.arange(self.h)[:, None] + offs[None]).ravel()
        uu, vv = np.meshgrid(u, v)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        self.rays_cam = np.stack([(uu - cx) / fx, (vv - cy) / fy, np.ones_like(uu)], -1).astype(np.float32)
        self.hs, self.ws = hs, ws
        self.focal = 0.5 * (fx + fy)

    # ------------------------------------------------------------------ culling
    def _screen_box(self, corners: np.ndarray, R: np.ndarray, o: np.ndarray, band: tuple[int, int]):
        """Sub-pixel box (r0, r1, c0, c1) of world points within the row band
        (first row, row count), in band coordinates; None if unseen."""
        pc = (corners - o) @ R  # world -> camera, row vectors
        z = pc[:, 2]
        if np.all(z < NEAR) or np.min(np.linalg.norm(pc, axis=1)) > MAX_RANGE:
            return None
        if np.any(z < NEAR):
            # Clip the convex hull of the corners to z >= NEAR: its vertices are the corners
            # in front plus the crossings of corner-to-corner segments with the near plane.
            front, behind = pc[z >= NEAR], pc[z < NEAR]
            za, zb = front[:, None, 2], behind[None, :, 2]
            w = (za - NEAR) / (za - zb)
            cross = front[:, None, :] + w[..., None] * (behind[None, :, :] - front[:, None, :])
            pc = np.concatenate([front, cross.reshape(-1, 3)])
            z = np.maximum(pc[:, 2], NEAR)
        fx, fy, cx, cy = self.K[0, 0], self.K[1, 1], self.K[0, 2], self.K[1, 2]
        u = (fx * pc[:, 0] / z + cx + 0.5) * self.ss - 0.5
        v = (fy * pc[:, 1] / z + cy + 0.5) * self.ss - 0.5
        c0, c1 = max(int(np.floor(u.min())) - 1, 0), min(int(np.ceil(u.max())) + 2, self.ws)
        r0 = max(int(np.floor(v.min())) - 1 - band[0], 0)
        r1 = min(int(np.ceil(v.max())) + 2 - band[0], band[1])
        if c0 >= c1 or r0 >= r1:
            return None
        return r0, r1, c0, c1

    # ------------------------------------------------------------------ render
    def render(self, T_world_cam: np.ndarray, t: float = 0.0, camera_s: float = 0.0) -> RenderOutput:
        """Render in two row bands on two threads (numpy releases the GIL in array math)."""
        R = T_world_cam[:3, :3].astype(np.float32)
        o = T_world_cam[:3, 3].astype(np.float64)
        boxes = [(self.layout.parked, CAR), (self.layout.vehicle_boxes(t, camera_s), VEHICLE)]
        ss = self.ss
        edges = [(self.h * k // self.threads) * ss for k in range(self.threads + 1)]
        bands = [(a, b - a) for a, b in zip(edges[:-1], edges[1:])]
        if len(bands) == 1:
            parts = [self._render_band(bands[0], R, o, boxes)]
        else:
            parts = list(_pool().map(lambda b: self._render_band(b, R, o, boxes), bands))
        rgb = np.concatenate([p[0] for p in parts])
        tbuf = np.concatenate([p[1] for p in parts])
        mat = np.concatenate([p[2] for p in parts])
        # Box-filter the sub-samples; depth keeps the nearest one (foreground at edges).
        subs = [(i, j) for i in range(ss) for j in range(ss)]
        rgb_px = sum(rgb[i::ss, j::ss] for i, j in subs) * np.float32(1.0 / len(subs))
        tmin = tbuf[0::ss, 0::ss].copy()
        moving = mat[0::ss, 0::ss] == VEHICLE
        for i, j in subs[1:]:
            np.minimum(tmin, tbuf[i::ss, j::ss], out=tmin)
            moving |= mat[i::ss, j::ss] == VEHICLE
        depth = np.where(tmin < MAX_RANGE, tmin, 0.0).astype(np.float32)
        return RenderOutput(rgb_px, depth, moving)

    def _render_band(self, band, R, o, boxes):
        r_off, rows = band
        D = self.rays_cam[r_off:r_off + rows] @ R.T  # world directions, camera-z = 1
        shape = (rows, self.ws)
        tbuf = np.full(shape, np.inf, dtype=np.float32)
        mat = np.zeros(shape, dtype=np.uint8)
        prim = np.full(shape, -1, dtype=np.int32)
        nrm = np.zeros(shape + (3,), dtype=np.float32)
        uv = np.zeros(shape + (2,), dtype=np.float32)  # surface texture coordinates
        local = np.zeros(shape + (3,), dtype=np.float32)  # box-local hit points

        dz = D[..., 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            tg = np.where(dz < -1e-6, -float(o[2]) / dz, np.inf).astype(np.float32)
        ground = tg < MAX_RANGE
        tbuf[ground] = tg[ground]
        mat[ground] = GROUND
        nrm[ground] = (0.0, 0.0, 1.0)

        self._cast_quads(D, o, R, band, tbuf, mat, prim, nrm, uv)
        self._cast_cylinders(D, o, R, band, tbuf, mat, prim, nrm, uv)
        self._cast_spheres(D, o, R, band, tbuf, mat, prim, nrm)
        for box_set, kind in boxes:
            self._cast_boxes(box_set, kind, D, o, R, band, tbuf, mat, prim, nrm, local)
        rgb = self._shade(D, o, tbuf, mat, prim, nrm, uv, local, boxes)
        return rgb, tbuf, mat

    def _update(self, box, t_hit, tbuf, mat, prim, kind, index):
        r0, r1, c0, c1 = box
        tb = tbuf[r0:r1, c0:c1]
        closer = t_hit < tb
        tb[closer] = t_hit[closer]
        mat[r0:r1, c0:c1][closer] = kind
        prim[r0:r1, c0:c1][closer] = index
        return closer

    def _cast_quads(self, D, o, R, band, tbuf, mat, prim, nrm, uv):
        L = self.layout
        if not len(L.quad_p0):
            return
        mid = 0.5 * (L.quad_p0 + L.quad_p1)
        near = np.hypot(mid[:, 0] - o[0], mid[:, 1] - o[1]) < MAX_RANGE + 20
        for q in np.flatnonzero(near):
            p0, p1, h = L.quad_p0[q], L.quad_p1[q], L.quad_height[q]
            corners = np.array([[p0[0], p0[1], 0], [p1[0], p1[1], 0], [p0[0], p0[1], h], [p1[0], p1[1], h]])
            box = self._screen_box(corners, R, o, band)
            if box is None:
                continue
            r0, r1, c0, c1 = box
            d = D[r0:r1, c0:c1]
            # Python floats: numpy float64 scalars would promote the float32 arrays.
            nx, ny = (float(v) for v in L.quad_normal[q])
            ex, ey = float(p1[0] - p0[0]), float(p1[1] - p0[1])
            rx, ry = float(o[0] - p0[0]), float(o[1] - p0[1])
            denom = d[..., 0] * nx + d[..., 1] * ny
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -(rx * nx + ry * ny) / denom
            e2 = ex * ex + ey * ey
            a = ((rx + t * d[..., 0]) * ex + (ry + t * d[..., 1]) * ey) / e2
            z = float(o[2]) + t * d[..., 2]
            t = np.where((t > NEAR) & (a >= 0) & (a <= 1) & (z >= 0) & (z <= float(h)), t, np.inf)
            closer = self._update(box, t, tbuf, mat, prim, FACADE, q)
            if closer.any():
                nrm[r0:r1, c0:c1][closer] = (nx, ny, 0.0)
                uv[r0:r1, c0:c1][closer] = np.stack([float(L.quad_offset[q]) + a[closer] * np.sqrt(e2),
                                                     z[closer]], -1)

    def _cast_cylinders(self, D, o, R, band, tbuf, mat, prim, nrm, uv):
        L = self.layout
        for c in range(len(L.cyl_center)):
            cx, cy = (float(v) for v in L.cyl_center[c])
            r = float(L.cyl_radius[c])
            z0, z1 = (float(v) for v in L.cyl_z[c])
            corners = np.array([[cx + dx, cy + dy, z] for dx in (-r, r) for dy in (-r, r) for z in (z0, z1)])
            box = self._screen_box(corners, R, o, band)
            if box is None:
                continue
            r0, r1, c0, c1 = box
            d = D[r0:r1, c0:c1]
            ox, oy = float(o[0]) - cx, float(o[1]) - cy
            a = d[..., 0] ** 2 + d[..., 1] ** 2
            b = 2 * (ox * d[..., 0] + oy * d[..., 1])
            cc = ox * ox + oy * oy - r * r
            disc = b * b - 4 * a * cc
            with np.errstate(invalid="ignore", divide="ignore"):
                t = ((-b - np.sqrt(disc)) / (2 * a)).astype(np.float32)
            z = float(o[2]) + t * d[..., 2]
            t = np.where((disc > 0) & (t > NEAR) & (z >= z0) & (z <= z1), t, np.inf)
            closer = self._update(box, t, tbuf, mat, prim, L.cyl_kind[c], c)
            if closer.any():
                hx = (ox + t * d[..., 0])[closer] / r
                hy = (oy + t * d[..., 1])[closer] / r
                nrm[r0:r1, c0:c1][closer] = np.stack([hx, hy, np.zeros_like(hx)], -1)
                uv[r0:r1, c0:c1][closer] = np.stack([np.arctan2(hy, hx) * r, z[closer]], -1)

    def _cast_spheres(self, D, o, R, band, tbuf, mat, prim, nrm):
        L = self.layout
        for k in range(len(L.sph_center)):
            c = L.sph_center[k]
            r = L.sph_radius[k]
            corners = c + r * np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            box = self._screen_box(corners, R, o, band)
            if box is None:
                continue
            r0, r1, c0, c1 = box
            d = D[r0:r1, c0:c1]
            oc = (o - c).astype(np.float32)
            a = np.einsum("...i,...i->...", d, d)
            b = 2 * (d @ oc)
            cc = float(oc @ oc - r * r)
            disc = b * b - 4 * a * cc
            with np.errstate(invalid="ignore", divide="ignore"):
                t = ((-b - np.sqrt(disc)) / (2 * a)).astype(np.float32)
            t = np.where((disc > 0) & (t > NEAR), t, np.inf)
            closer = self._update(box, t, tbuf, mat, prim, FOLIAGE, k)
            if closer.any():
                p = oc + t[closer, None] * d[closer]
                nrm[r0:r1, c0:c1][closer] = p / r

    def _cast_boxes(self, boxes: Boxes, kind, D, o, R, band, tbuf, mat, prim, nrm, local):
        for k in range(len(boxes.center)):
            c, hlf, yaw = boxes.center[k], boxes.half[k], boxes.yaw[k]
            cy_, sy_ = np.cos(yaw), np.sin(yaw)
            Rb = np.array([[cy_, -sy_, 0], [sy_, cy_, 0], [0, 0, 1]])  # box -> world
            signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
            corners = c + (signs * hlf) @ Rb.T
            box = self._screen_box(corners, R, o, band)
            if box is None:
                continue
            r0, r1, c0, c1 = box
            d = D[r0:r1, c0:c1] @ Rb.astype(np.float32)  # world -> box frame
            d = np.where(np.abs(d) < 1e-9, np.float32(1e-9), d)  # no 0/0 in the slab test
            ol = ((o - c) @ Rb).astype(np.float32)
            hl = hlf.astype(np.float32)
            inv = 1.0 / d
            t1 = (-hl - ol) * inv
            t2 = (hl - ol) * inv
            tnear = np.minimum(t1, t2)
            tfar = np.maximum(t1, t2)
            t_enter = np.maximum(np.maximum(tnear[..., 0], tnear[..., 1]), tnear[..., 2])
            t_exit = np.minimum(np.minimum(tfar[..., 0], tfar[..., 1]), tfar[..., 2])
            t = np.where((t_enter <= t_exit) & (t_enter > NEAR), t_enter, np.inf)
            closer = self._update(box, t, tbuf, mat, prim, kind, k)
            if closer.any():
                axis = tnear[closer].argmax(-1)
                p = ol + t[closer, None] * d[closer]
                n_local = np.zeros_like(p)
                n_local[np.arange(len(axis)), axis] = np.sign(p[np.arange(len(axis)), axis])
                nrm[r0:r1, c0:c1][closer] = n_local @ Rb.T.astype(np.float32)
                local[r0:r1, c0:c1][closer] = p

    # ------------------------------------------------------------------ shading
    def _shade(self, D, o, tbuf, mat, prim, nrm, uv, local, boxes):
        """Colour every sub-pixel; works on flat index sets, one material at a time."""
        L = self.layout
        tex = L.texture_strength
        hs, ws = tbuf.shape
        n_all = hs * ws
        D, tbuf, mat = D.reshape(n_all, 3), tbuf.reshape(n_all), mat.reshape(n_all)
        prim, nrm = prim.reshape(n_all), nrm.reshape(n_all, 3)
        uv, local = uv.reshape(n_all, 2), local.reshape(n_all, 3)
        rgb = np.empty((n_all, 3), dtype=np.float32)
        o32 = o.astype(np.float32)
        sun = SUN.astype(np.float32)

        idx = np.flatnonzero(mat == SKY)
        d = D[idx]
        k = np.clip(d[:, 2] / np.linalg.norm(d, axis=1) * 2.5, 0, 1)[:, None]
        rgb[idx] = (1 - k) * np.array([0.85, 0.88, 0.92], np.float32) + k * np.array([0.35, 0.55, 0.85],
                                                                                     np.float32)
        for kind in (GROUND, FACADE, POLE, TRUNK, FOLIAGE, CAR, VEHICLE):
            idx = np.flatnonzero(mat == kind)
            if not len(idx):
                continue
            d, t, n = D[idx], tbuf[idx], nrm[idx]
            dn = np.linalg.norm(d, axis=1)
            cosang = np.abs(np.einsum("ij,ij->i", n, d)) / dn
            fp = t * dn / self.focal / np.maximum(cosang, 0.05)  # metres per pixel on the surface
            if kind == GROUND:
                col = self._ground(o32 + t[:, None] * d, fp, tex)
            elif kind == FACADE:
                col = self._facade(prim[idx], uv[idx], fp, tex)
            elif kind in (POLE, TRUNK):
                q = uv[idx]
                base = (0.45, 0.46, 0.48) if kind == POLE else (0.33, 0.23, 0.14)
                noise = tx.fbm2(q[:, 0] * 3.0, q[:, 1] * 0.6, 1.0, 4, 17 + kind, fp)
                col = np.array(base, np.float32) * (1 + (0.3 + 0.5 * tex) * noise)[:, None]
            elif kind == FOLIAGE:
                p = o32 + t[:, None] * d
                noise = tx.fbm3(p[:, 0], p[:, 1], p[:, 2], 2.0, 4, 23, fp)
                col = np.array([0.18, 0.42, 0.14], np.float32) * (1 + (0.5 + 0.9 * tex) * noise)[:, None]
            else:
                box_set = boxes[0][0] if kind == CAR else boxes[1][0]
                col = self._car(box_set, prim[idx], local[idx], fp, tex, kind == VEHICLE)
            lit = AMBIENT + DIFFUSE * np.clip(n @ sun, 0, 1)
            rgb[idx] = col * lit[:, None]
        return (rgb * L.light).reshape(hs, ws, 3)

    def _ground(self, p, fp, tex):
        """Road with lane markings, curbs, paved sidewalks, then dirt and grass."""
        s, u, valid = self.layout.road_grid.query(p[:, 0], p[:, 1])
        x, y = p[:, 0], p[:, 1]
        gray = np.empty(len(p), dtype=np.float32)
        road = valid & (u > ROAD_RIGHT) & (u < ROAD_LEFT)
        walk = valid & ~road & (u >= ROAD_RIGHT - SIDEWALK) & (u <= ROAD_LEFT + SIDEWALK)
        dirt = ~(road | walk)

        i = road
        si, ui, fi = s[i], u[i], fp[i]
        asphalt = 0.30 + (0.06 + 0.14 * tex) * tx.fbm2(x[i], y[i], 1.3, 6, 5, fi)
        dash = tx.band(ui, LANE_WIDTH / 2, 0.075, fi) * tx.periodic_box(si, 9.0, 1 / 3, fi)
        edge = np.maximum(tx.band(ui, -LANE_WIDTH / 2 - 0.15, 0.06, fi), tx.band(ui, ROAD_LEFT - 0.15, 0.06, fi))
        paint = np.maximum(dash, edge)
        gray[i] = asphalt * (1 - paint) + 0.85 * paint

        i = walk
        si, ui, fi = s[i], u[i], fp[i]
        joints = tx.periodic_box(si, 0.6, 0.92, fi) * tx.periodic_box(ui, 0.6, 0.92, fi)
        paving = (0.52 + (0.04 + 0.1 * tex) * tx.fbm2(x[i], y[i], 2.0, 4, 9, fi)) * (0.75 + 0.25 * joints)
        gray[i] = paving

        near_curb = road | walk
        curb = np.maximum(tx.band(u[near_curb], ROAD_RIGHT - CURB / 2, CURB / 2, fp[near_curb]),
                          tx.band(u[near_curb], ROAD_LEFT + CURB / 2, CURB / 2, fp[near_curb]))
        gray[near_curb] = gray[near_curb] * (1 - curb) + 0.65 * curb

        out = np.repeat(gray[:, None], 3, axis=1)
        if dirt.any():
            g = 0.5 + (0.1 + 0.3 * tex) * tx.fbm2(x[dirt], y[dirt], 0.4, 7, 13, fp[dirt])
            out[dirt] = g[:, None] * np.array([0.55, 0.6, 0.35], np.float32)
        return out

    def _facade(self, q, uv, fp, tex):
        L = self.layout
        b = L.quad_block[q]
        a, z = uv[:, 0], uv[:, 1]
        wall = L.block_color[b].astype(np.float32)
        seed = int(L.block_seed[0]) if len(L.block_seed) else 0
        noise = tx.fbm2(a + 97.0 * b, z, 0.8, 6, seed % 100000, fp)
        out = wall * (1 + (0.08 + 0.45 * tex) * noise)[:, None]
        win = L.block_windows[b]
        has = win[:, 0] > 0
        if has.any():
            sx, fh, ww, wh = (win[has, i] for i in range(4))
            aa, zz, f = a[has], z[has], fp[has]
            inside = (tx.periodic_box(aa, sx, ww / sx, f) * tx.periodic_box(zz - 0.9, fh, wh / fh, f)
                      * (zz > 1.5))
            cell = tx._hash(np.floor(aa / sx).astype(np.int64) + 1000 * b[has], np.floor(zz / fh).astype(np.int64),
                            3, 77)
            glass = (0.08 + 0.35 * cell)[:, None] * np.array([0.8, 0.9, 1.0], np.float32)
            out[has] = out[has] * (1 - inside[:, None]) + glass * inside[:, None]
        base = tx.band(z, 0.3, 0.3, fp)[:, None]
        return out * (1 - 0.4 * base)

    def _car(self, boxes: Boxes, k, p, fp, tex, truck):
        color = boxes.color[k].astype(np.float32)
        noise = tx.fbm2(p[:, 0] * 2 + p[:, 2], p[:, 1] * 2 + p[:, 2] * 1.7, 1.0, 4, 31, fp)
        out = color * (1 + (0.15 + (0.6 if truck else 0.2) * max(tex, 0.3)) * noise)[:, None]
        glass = boxes.glass[k]
        out[glass] = out[glass] * 0.25 + 0.05
        if truck:
            stripes = tx.periodic_box(p[:, 0], 1.2, 0.15, fp)[:, None]
            out = out * (1 - 0.5 * stripes)
        return out
