"""The dense BA's numeric core, compiled with numba: projection with inverse depth, the
Jacobians, the per-edge Hessian and gradient blocks, the depth blocks, the pose-depth coupling
and its Schur complement, the depth back-substitution, the cost, and the flows' information on
depth. Each is one call per Gauss-Newton step over all edges (no per-op dispatch), float64
throughout. Work is split by depth map (the edges leaving it) and the maps' partial sums are
reduced in map order. No numba parallel layer (the tracking and mapping threads call the kernels at
once, which its threading layers do not allow) and no BLAS (its own pool spins on the cores the
engine's threads use): the linearisation and the costs release the GIL, so that dba.py can give a
disjoint range of maps or edges to a second thread (the same numbers to the last bit).

Conventions as geometry/projective.py: poses world->camera, a pixel (u, v) of frame i with
inverse depth d maps to P = R_ji [x, y, 1] + t_ji d in frame j; tangent vectors (tau, phi),
left perturbations. `python -m sginit_ros.backend.ba_kernels` compiles them into numba's
on-disk cache (the Makefile does so once per install)."""
from __future__ import annotations

import numpy as np
from numba import njit

MIN_DEPTH = 0.05  # points closer than this (map units) are invalid (geometry/projective.py)
CACHE = True  # numba's on-disk cache: compiled once per install


@njit(cache=CACHE, inline="always")
def _project(R, t, fx, fy, cx, cy, p, w, d):
    """(X, Y, Z, valid) of pixel p (row-major in a map w wide) with inverse depth d."""
    x = ((p % w) - cx) / fx
    y = ((p // w) - cy) / fy
    X = R[0, 0] * x + R[0, 1] * y + R[0, 2] + t[0] * d
    Y = R[1, 0] * x + R[1, 1] * y + R[1, 2] + t[1] * d
    Z = R[2, 0] * x + R[2, 1] * y + R[2, 2] + t[2] * d
    valid = (Z > MIN_DEPTH * max(d, 0.0)) and (Z > 1e-9) and (d > 0)
    return X, Y, Z, valid


@njit(cache=CACHE, inline="always")
def _slopes(X, Y, Z, fx, fy, t):
    """1/Z, d(u, v)/d(X, Y, Z) as (a, b, au, bv), and d(u, v)/d(inverse depth) (jd0, jd1)."""
    inv_z = 1.0 / Z
    a, b = fx * inv_z, fy * inv_z
    au, bv = -a * X * inv_z, -b * Y * inv_z
    return inv_z, a, b, au, bv, a * t[0] + au * t[2], b * t[1] + bv * t[2]


@njit(cache=CACHE)
def relative_poses(G, ii, jj):
    """(E, 4, 4) G_j G_i^-1 of every edge, the inverse taken as a transpose."""
    E = ii.shape[0]
    out = np.zeros((E, 4, 4))
    for e in range(E):
        Gi, Gj = G[ii[e]], G[jj[e]]
        R = Gi[:3, :3].T.copy()
        t = -(R @ Gi[:3, 3].copy())
        inv = np.eye(4)
        inv[:3, :3] = R
        inv[:3, 3] = t
        out[e] = Gj @ inv
    return out


@njit(cache=CACHE)
def adjoint(T):
    """6x6 adjoint for (tau, phi): [[R, [t]x R], [0, R]]."""
    R, t = T[:3, :3].copy(), T[:3, 3].copy()
    A = np.zeros((6, 6))
    S = np.zeros((3, 3))
    S[0, 1], S[0, 2], S[1, 0], S[1, 2], S[2, 0], S[2, 1] = -t[2], t[1], t[2], -t[0], -t[1], t[0]
    A[:3, :3] = R
    A[:3, 3:] = S @ R
    A[3:, 3:] = R
    return A


@njit(cache=CACHE)
def induced_coords(G_ji, disp, src, K, h, w):
    """(E, n, 2) where every pixel of each edge's source map lands (valid or not: invalid
    points use Z = 1, as geometry/projective.py does)."""
    E = G_ji.shape[0]
    n = h * w
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    out = np.empty((E, n, 2))
    for e in range(E):
        R, t = G_ji[e, :3, :3].copy(), G_ji[e, :3, 3].copy()
        k = src[e]
        for p in range(n):
            X, Y, Z, valid = _project(R, t, fx, fy, cx, cy, p, w, disp[k, p])
            inv_z = 1.0 / (Z if valid else 1.0)
            out[e, p, 0] = fx * X * inv_z + cx
            out[e, p, 1] = fy * Y * inv_z + cy
    return out


@njit(cache=CACHE, nogil=True)
def edge_costs(G_ji, disp, src, K, h, w, targets, weights, huber, edges):
    """Each listed edge's weighted (Huber) squared residual, in their order (threads may take
    disjoint lists)."""
    n = h * w
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    out = np.zeros(edges.shape[0])
    for m in range(edges.shape[0]):
        e = edges[m]
        R, t = G_ji[e, :3, :3].copy(), G_ji[e, :3, 3].copy()
        k = src[e]
        acc = 0.0
        for p in range(n):
            X, Y, Z, valid = _project(R, t, fx, fy, cx, cy, p, w, disp[k, p])
            if not valid:
                continue
            inv_z = 1.0 / Z
            r0 = targets[e, p, 0] - (fx * X * inv_z + cx)
            r1 = targets[e, p, 1] - (fy * Y * inv_z + cy)
            w0, w1 = weights[e, p, 0], weights[e, p, 1]
            if huber > 0:
                norm = np.sqrt(r0 * r0 + r1 * r1)
                if norm > huber:  # rho(x) = 2k|x| - k^2 past k: x^2 (2f - f^2), f = k/|x|
                    f = huber / max(norm, 1e-12)
                    w0 *= 2 * f - f * f
                    w1 *= 2 * f - f * f
            acc += w0 * r0 * r0 + w1 * r1 * r1
        out[m] = acc
    return out


@njit(cache=CACHE)
def depth_information(G_ji, disp, src, K, h, w, weights, N):
    """(N, n) how strongly the flows pin each pixel's log inverse depth: the sum over the edges
    leaving its map of weight * |d coords / d d|^2 * d^2."""
    E = G_ji.shape[0]
    n = h * w
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    per_edge = np.zeros((E, n))
    for e in range(E):
        R, t = G_ji[e, :3, :3].copy(), G_ji[e, :3, 3].copy()
        k = src[e]
        for p in range(n):
            d = disp[k, p]
            X, Y, Z, valid = _project(R, t, fx, fy, cx, cy, p, w, d)
            if not valid:
                continue
            _, _, _, _, _, jd0, jd1 = _slopes(X, Y, Z, fx, fy, t)
            per_edge[e, p] = (weights[e, p, 0] * jd0 * jd0 + weights[e, p, 1] * jd1 * jd1) * d * d
    out = np.zeros((N, n))
    for e in range(E):  # (in edge order: deterministic)
        out[src[e]] += per_edge[e]
    return out


@njit(cache=CACHE)
def coupling_slots(edge_start, edge_order, var_i, var_j):
    """(N, S) per depth map the free poses the edges leaving it touch, in order of first appearance
    (-1 pads): the slots of its pose-depth coupling B, S as many as the fullest map needs."""
    N = edge_start.shape[0] - 1
    S_max = 1
    for k in range(N):
        S_max = max(S_max, 2 * (edge_start[k + 1] - edge_start[k]))
    slot_var = np.full((N, S_max), -1, np.int64)
    used = 1
    for k in range(N):
        count = 0
        for q in range(edge_start[k], edge_start[k + 1]):
            e = edge_order[q]
            for v in (var_i[e], var_j[e]):
                if v < 0:
                    continue
                seen = False
                for s in range(count):
                    if slot_var[k, s] == v:
                        seen = True
                if not seen:
                    slot_var[k, count] = v
                    count += 1
        used = max(used, count)
    return slot_var[:, :used].copy()


@njit(cache=CACHE)
def _used_slots(slot_var, k):
    """How many of map k's slots are in use (they come first)."""
    count = 0
    while count < slot_var.shape[1] and slot_var[k, count] >= 0:
        count += 1
    return count


@njit(cache=CACHE)
def linearize_outputs(E, N, n, slots, motion_only):
    """Hjj, gj, C, bz, B uninitialised: linearize_maps zeroes the parts it fills."""
    B = np.empty((N, 6 * slots, n)) if not motion_only else np.zeros((N, 6, 1))
    return np.empty((E, 6, 6)), np.empty((E, 6)), np.empty((N, n)), np.empty((N, n)), B


@njit(cache=CACHE, nogil=True)
def linearize_maps(G_ji, disp, K, h, w, targets, weights, huber, edge_start, edge_order, var_i, var_j,
                   motion_only, slot_var, k0, k1, Hjj, gj, C, bz, B):
    """For depth maps k0..k1-1 and the edges leaving them, into linearize_outputs' arrays: per edge
    its 6x6 block Hjj and gradient gj (pose j); per map its pixels' diagonal C and gradient bz, and
    the pose-depth coupling per (map, free pose) slot: B (N, 6 S, n), slot s in rows 6s..6s+5
    (pixels contiguous for the Schur complement's products), the slot's pose in slot_var (N, S)
    (coupling_slots), -1 for an unused slot (its rows stay zero). Edges are taken by source map
    (edge_order[edge_start[k]:edge_start[k + 1]] leave map k); weights hold no validity (zero is no
    say). Each map's and edge's parts depend on nothing else: threads may fill disjoint ranges."""
    n = h * w
    fx, fy, cx, cy = K[0], K[1], K[2], K[3]
    for k in range(k0, k1):
        C[k] = 0.0
        bz[k] = 0.0
        if not motion_only:
            B[k] = 0.0
        count = _used_slots(slot_var, k)
        for q in range(edge_start[k], edge_start[k + 1]):
            Hjj[edge_order[q]] = 0.0
            gj[edge_order[q]] = 0.0
        for q in range(edge_start[k], edge_start[k + 1]):
            e = edge_order[q]
            R, t = G_ji[e, :3, :3].copy(), G_ji[e, :3, 3].copy()
            Ad = adjoint(G_ji[e])
            si, sj = -1, -1
            for s in range(count):
                if slot_var[k, s] == var_i[e]:
                    si = s
                if slot_var[k, s] == var_j[e]:
                    sj = s
            J0 = np.zeros(6)
            J1 = np.zeros(6)
            Ej = np.zeros(6)
            for p in range(n):
                d = disp[k, p]
                X, Y, Z, valid = _project(R, t, fx, fy, cx, cy, p, w, d)
                if not valid:
                    continue
                W0, W1 = weights[e, p, 0], weights[e, p, 1]
                if W0 <= 0 and W1 <= 0:
                    continue
                inv_z, a, b, au, bv, jd0, jd1 = _slopes(X, Y, Z, fx, fy, t)
                r0 = targets[e, p, 0] - (fx * X * inv_z + cx) if W0 > 0 else 0.0
                r1 = targets[e, p, 1] - (fy * Y * inv_z + cy) if W1 > 0 else 0.0
                if huber > 0:  # IRLS: the Huber weight of the pixel's 2-vector residual
                    norm = np.sqrt(r0 * r0 + r1 * r1)
                    if norm > huber:
                        f = huber / max(norm, 1e-12)
                        W0 *= f
                        W1 *= f
                J0[0], J0[1], J0[2], J0[3], J0[4], J0[5] = a * d, 0.0, au * d, au * Y, a * Z - au * X, -a * Y
                J1[0], J1[1], J1[2], J1[3], J1[4], J1[5] = 0.0, b * d, bv * d, bv * Y - b * Z, -bv * X, b * X
                for r in range(6):
                    wr0, wr1 = W0 * J0[r], W1 * J1[r]
                    gj[e, r] += wr0 * r0 + wr1 * r1
                    for c in range(r, 6):
                        Hjj[e, r, c] += wr0 * J0[c] + wr1 * J1[c]
                if motion_only:
                    continue
                C[k, p] += W0 * jd0 * jd0 + W1 * jd1 * jd1
                bz[k, p] += W0 * jd0 * r0 + W1 * jd1 * r1
                for r in range(6):
                    Ej[r] = W0 * J0[r] * jd0 + W1 * J1[r] * jd1
                if sj >= 0:
                    for r in range(6):
                        B[k, 6 * sj + r, p] += Ej[r]
                if si >= 0:  # J_i = -J_j Ad(G_ji): E_i = -E_j Ad
                    for c in range(6):
                        acc = 0.0
                        for r in range(6):
                            acc += Ej[r] * Ad[r, c]
                        B[k, 6 * si + c, p] -= acc
            for r in range(6):
                for c in range(r):
                    Hjj[e, r, c] = Hjj[e, c, r]


@njit(cache=CACHE)
def assemble_pose_system(Hjj, gj, G_ji, var_i, var_j, M):
    """The (6M, 6M) pose system and its gradient from the per-edge blocks: frame i's follow from
    frame j's, Hii = Ad^T Hjj Ad, Hij = -Ad^T Hjj, gi = -Ad^T gj."""
    H = np.zeros((6 * M, 6 * M))
    g = np.zeros(6 * M)
    for e in range(Hjj.shape[0]):
        a, b = var_i[e], var_j[e]
        if a < 0 and b < 0:
            continue
        Ad = adjoint(G_ji[e])
        AdT = Ad.T.copy()
        Hij = -(AdT @ Hjj[e])
        if b >= 0:
            H[6 * b:6 * b + 6, 6 * b:6 * b + 6] += Hjj[e]
            g[6 * b:6 * b + 6] += gj[e]
        if a >= 0:
            H[6 * a:6 * a + 6, 6 * a:6 * a + 6] += -(Hij @ Ad)
            g[6 * a:6 * a + 6] += -(AdT @ gj[e])
        if a >= 0 and b >= 0:
            H[6 * a:6 * a + 6, 6 * b:6 * b + 6] += Hij
            H[6 * b:6 * b + 6, 6 * a:6 * a + 6] += Hij.T
    return H, g


@njit(cache=CACHE)
def _solve_depth_map(Cinv, v, gamma, b, has_rank1):
    """(a depth map's block)^-1 b: diagonal, plus its rank-1 scale-prior term by Sherman-Morrison."""
    x = Cinv * b
    if has_rank1:
        x -= v * (gamma * np.dot(v, b))
    return x


@njit(cache=CACHE, fastmath={"reassoc", "contract"})
def _dot(x, y):
    """x . y along contiguous pixels (reassociated: vectorised, the same result on every call)."""
    acc = 0.0
    for p in range(x.shape[0]):
        acc += x[p] * y[p]
    return acc


@njit(cache=CACHE)
def schur_complement(H, g, B, slot_var, Cinv, bz, v, gamma, has_rank1):
    """S = H - sum_k B_k^T C_k^-1 B_k and rhs = g - sum_k B_k^T C_k^-1 bz_k, per depth map k over
    its used slots' rows (the maps' parts summed in map order). No BLAS: its thread pool would
    spin on the cores the other engine threads use."""
    N = slot_var.shape[0]
    n = B.shape[2]
    S = H.copy()
    rhs = g.copy()
    WB = np.empty(n)
    for k in range(N):
        m = 6 * _used_slots(slot_var, k)
        xb = _solve_depth_map(Cinv[k], v[k], gamma[k], bz[k], has_rank1)
        part = np.empty((m, m))
        part_g = np.empty(m)
        u = np.zeros(m)  # B^T v: the scale prior's rank-1 term's factor
        for a in range(m):
            part_g[a] = _dot(B[k, a], xb)
            if has_rank1:
                u[a] = _dot(B[k, a], v[k])
            for p in range(n):
                WB[p] = B[k, a, p] * Cinv[k, p]
            for b in range(a, m):
                part[a, b] = _dot(WB, B[k, b])
        for a in range(m):
            for b in range(a, m):
                if has_rank1:
                    part[a, b] -= gamma[k] * u[a] * u[b]
                part[b, a] = part[a, b]
        for a in range(m):
            pa = 6 * slot_var[k, a // 6] + a % 6
            rhs[pa] -= part_g[a]
            for b in range(m):
                S[pa, 6 * slot_var[k, b // 6] + b % 6] -= part[a, b]
    return S, rhs


@njit(cache=CACHE)
def back_substitute(B, slot_var, x, Cinv, bz, v, gamma, has_rank1):
    """(N, n) depth steps: C^-1 (bz - B x) per map."""
    N = slot_var.shape[0]
    n = bz.shape[1]
    dd = np.zeros((N, n))
    for k in range(N):
        ex = np.zeros(n)
        for a in range(6 * _used_slots(slot_var, k)):
            xa = x[6 * slot_var[k, a // 6] + a % 6]
            for p in range(n):
                ex[p] += B[k, a, p] * xa
        dd[k] = _solve_depth_map(Cinv[k], v[k], gamma[k], bz[k] - ex, has_rank1)
    return dd


def compile_all() -> float:
    """Compile (or load from numba's cache) every kernel on a tiny problem; returns the seconds."""
    import time

    t0 = time.perf_counter()
    h, w, N = 2, 3, 2
    G = np.tile(np.eye(4), (N, 1, 1))
    G[1, 0, 3] = 0.1
    ii, jj = np.array([0, 1]), np.array([1, 0])
    disp = np.ones((N, h * w))
    K = np.array([2.0, 2.0, 1.0, 0.5])
    Gji = relative_poses(G, ii, jj)
    var = np.array([-1, 0])
    slot_var = coupling_slots(np.array([0, 1, 2]), np.array([0, 1]), var[ii], var[jj])
    # targets and weights come as float64 (tests, references) or float32 (the update operator's)
    for dtype in (np.float64, np.float32):
        targets = induced_coords(Gji, disp, ii, K, h, w).astype(dtype)
        weights = np.ones_like(targets)
        edge_costs(Gji, disp, ii, K, h, w, targets, weights, 0.5, np.array([1, 0]))
        depth_information(Gji, disp, ii, K, h, w, weights, N)
        for motion_only in (True, False):  # (the full one last: its outputs feed the Schur complement)
            Hjj, gj, C, bz, B = out = linearize_outputs(2, N, h * w, slot_var.shape[1], motion_only)
            linearize_maps(Gji, disp, K, h, w, targets, weights, 0.5, np.array([0, 1, 2]), np.array([0, 1]),
                           var[ii], var[jj], motion_only, slot_var, 0, N, *out)
    H, g = assemble_pose_system(Hjj, gj, Gji, var[ii], var[jj], 1)
    Cinv = 1.0 / (C + 1.0)
    v, gamma = np.zeros_like(C), np.zeros(N)
    S, rhs = schur_complement(H, g, B, slot_var, Cinv, bz, v, gamma, False)
    back_substitute(B, slot_var, np.zeros(6), Cinv, bz, v, gamma, False)
    return time.perf_counter() - t0


if __name__ == "__main__":
    print(f"sginit_ros BA kernels compiled (or loaded from numba's cache) in {compile_all():.1f} s")
