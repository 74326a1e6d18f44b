"""PatchMatch multi-view stereo with per-pixel slanted planes (numba, CPU).

After Galliani et al. (Gipuma, 2015) and Schönberger et al. (COLMAP, 2016): every reference
pixel carries a plane hypothesis (depth along its ray and a normal in the reference camera
frame). A hypothesis is scored by warping a sparse square window (every ``step``-th pixel of
a ``window`` x ``window`` patch) into each source view through the plane's homography and
computing a bilaterally weighted zero-normalised cross-correlation (ZNCC); the per-source
costs ``1 - ZNCC`` are aggregated as the mean of the ``top_k`` best (occlusion robust, a
simple form of COLMAP's view selection). Red-black (checkerboard) propagation lets the
pixels of one colour test, in parallel, the planes of the other colour's nearby pixels
(4 adjacent and the best-scoring of each of 4 farther runs), then perturbed and random
planes with shrinking perturbations (refinement). A coarse-to-fine schedule runs the
search at half (and quarter) resolution first and upsamples the planes.

A second, geometric pass (COLMAP's ``geom_consistency``) starts from the first pass's planes
at full resolution and adds to each source's cost a weighted forward-backward reprojection
error through that source's first-pass depth map: where photometry alone is ambiguous (the
small parallax of a forward walk, repetitive cobblestones) the views settle on depths they
agree on, which is what the consistency filter and the fusion keep.

Slanted planes matter: a forward-walking camera sees the ground and the facades at grazing
angles, where fronto-parallel windows decorrelate.

Pixel convention as :mod:`mvframe.core.geometry` (pixel ``i`` has its centre at ``i + 0.5``).
"""

# numba's nopython mode supports only numpy's legacy global random API (per-thread state)
# ruff: noqa: NPY002
from __future__ import annotations

import math
from dataclasses import dataclass

import numba as nb
import numpy as np

from mvframe import Camera

INVALID = 2.0  # cost of a hypothesis no source can judge
MISSING = 1.0
"""Cost of a source that cannot see the window (as ZNCC 0, uninformative): a true surface
that only some sources see (the ground near a forward-walking camera) keeps its good cost."""
GRAZING = 0.05  # least |cos| between a plane normal and the pixel ray (87 degrees)


@dataclass(frozen=True)
class PatchMatchSettings:
    window: int = 11
    """Window side in pixels (odd)."""
    step: int = 2
    """Sample every ``step``-th pixel of the window (Gipuma's sparse window)."""
    top_k: int = 3
    """Sources whose costs are averaged per hypothesis (the best ones)."""
    iterations: int = 3
    """Red-black iterations at the finest level (the coarsest runs ``iterations + 2``, the
    levels between ``iterations + 1``)."""
    levels: int = 2
    """Pyramid levels (1: full resolution only)."""
    sigma_color: float = 0.3
    """Bilateral weight of the ZNCC: intensity difference scale (grey in [0, 1])."""
    sigma_space: float = 3.0
    """Bilateral weight: distance scale in pixels of the window."""
    min_ncc: float = 0.35
    """Pixels whose aggregated ZNCC is below this get no depth."""
    min_texture: float = 0.004
    """Minimum (weighted) standard deviation of the reference window."""
    random_fine: bool = False
    """Also try random planes at the finer levels (else only perturbations of the upsampled
    ones: the coarse level's answer in textureless areas survives)."""
    max_scale: float = 4.0
    """Largest stretch (and 1 / smallest) of the window by a hypothesis' warp."""
    prefilter: float = 0.5
    """Gaussian blur (sigma in pixels) of the matching images first: suppresses pixel noise
    (sensor noise, or a path tracer's at few samples) that decorrelates small windows."""
    geom_weight: float = 0.3
    """Geometric pass: weight of the reprojection error (pixels) in each source's cost
    (COLMAP's ``geom_consistency_regularizer``)."""
    geom_max_px: float = 3.0
    """Geometric pass: largest reprojection error counted (COLMAP's
    ``geom_consistency_max_cost``)."""
    geom_iterations: int = 2
    """Geometric pass: red-black iterations."""
    seed: int = 0


# -- numba kernels ------------------------------------------------------------------------------
@nb.njit(cache=True, fastmath=True, nogil=True)
def _bilinear(img, u, v):
    """Image (H, W) at continuous index coordinates (u, v) (already shifted by -0.5)."""
    x0 = int(math.floor(u))
    y0 = int(math.floor(v))
    fx = u - x0
    fy = v - y0
    a = img[y0, x0]
    b = img[y0, x0 + 1]
    c = img[y0 + 1, x0]
    d = img[y0 + 1, x0 + 1]
    return (1 - fy) * ((1 - fx) * a + fx * b) + fy * ((1 - fx) * c + fx * d)


@nb.njit(cache=True, fastmath=True, nogil=True)
def _reprojection_error(px, py, X0, X1, X2, s, gdep, gK, gKinv, gR, gt, Kref, gmax):
    """Forward-backward reprojection error (pixels, at most ``gmax``) of the reference point
    X (camera frame) at pixel (px, py) through source ``s``'s depth map."""
    R = gR[s]
    t = gt[s]
    xs = R[0, 0] * X0 + R[0, 1] * X1 + R[0, 2] * X2 + t[0]
    ys = R[1, 0] * X0 + R[1, 1] * X1 + R[1, 2] * X2 + t[1]
    zs = R[2, 0] * X0 + R[2, 1] * X1 + R[2, 2] * X2 + t[2]
    if zs <= 1e-9:
        return gmax
    K = gK[s]
    us = K[0, 0] * xs / zs + K[0, 1] * ys / zs + K[0, 2]
    vs = K[1, 1] * ys / zs + K[1, 2]
    iu = int(math.floor(us))
    iv = int(math.floor(vs))
    if iu < 0 or iv < 0 or iu >= gdep.shape[2] - 1 or iv >= gdep.shape[1] - 1:
        return gmax
    ds = gdep[s, iv, iu]
    if ds <= 0.0:
        return gmax
    Ki = gKinv[s]
    # the source's point along its own ray through (us, vs), back in the reference frame
    qx = ds * (Ki[0, 0] * us + Ki[0, 1] * vs + Ki[0, 2]) - t[0]
    qy = ds * (Ki[1, 0] * us + Ki[1, 1] * vs + Ki[1, 2]) - t[1]
    qz = ds * (Ki[2, 0] * us + Ki[2, 1] * vs + Ki[2, 2]) - t[2]
    bx = R[0, 0] * qx + R[1, 0] * qy + R[2, 0] * qz
    by = R[0, 1] * qx + R[1, 1] * qy + R[2, 1] * qz
    bz = R[0, 2] * qx + R[1, 2] * qy + R[2, 2] * qz
    if bz <= 1e-9:
        return gmax
    ub = Kref[0, 0] * bx / bz + Kref[0, 1] * by / bz + Kref[0, 2]
    vb = Kref[1, 1] * by / bz + Kref[1, 2]
    e = math.sqrt((ub - px) ** 2 + (vb - py) ** 2)
    return e if e < gmax else gmax


@nb.njit(cache=True, fastmath=True, nogil=True)
def _cost(y, x, depth, nx, ny, nz, ref, wts, offs, mu, sd, kinv, A, b, srcs, sizes,
          top_k, tmp, max_scale, geo):
    """Aggregated cost of plane (depth, normal) at reference pixel (y, x).

    ``geo`` = (source depth maps (S, H+1, W+1), source K (S, 3, 3), source K^-1, R_rel
    (S, 3, 3), t_rel (S, 3), reference K (3, 3), [weight, max px]): with a weight > 0, each
    source's cost adds ``weight * min(forward-backward reprojection error, max px)`` through
    that source's depth map (COLMAP's geometric consistency term)."""
    H, W = ref.shape
    S = A.shape[0]
    K = offs.shape[0]
    # ray of the pixel (z = 1) and the plane n.X + dpl = 0 through depth * ray
    px = x + 0.5
    py = y + 0.5
    rx = kinv[0, 0] * px + kinv[0, 1] * py + kinv[0, 2]
    ry = kinv[1, 0] * px + kinv[1, 1] * py + kinv[1, 2]
    rz = kinv[2, 0] * px + kinv[2, 1] * py + kinv[2, 2]
    dpl = -(nx * rx + ny * ry + nz * rz) * depth
    if dpl <= 1e-12:
        for s in range(S):
            tmp[s] = MISSING
        return INVALID
    # w = Kinv^T n / dpl
    w0 = (kinv[0, 0] * nx + kinv[1, 0] * ny + kinv[2, 0] * nz) / dpl
    w1 = (kinv[0, 1] * nx + kinv[1, 1] * ny + kinv[2, 1] * nz) / dpl
    w2 = (kinv[0, 2] * nx + kinv[1, 2] * ny + kinv[2, 2] * nz) / dpl
    m_i = mu[y, x]
    s_i = sd[y, x]
    gdep = geo[0]
    lam = geo[6][0]
    gmax = geo[6][1]
    miss = MISSING + lam * gmax
    for s in range(S):
        h00 = A[s, 0, 0] - b[s, 0] * w0
        h01 = A[s, 0, 1] - b[s, 0] * w1
        h02 = A[s, 0, 2] - b[s, 0] * w2
        h10 = A[s, 1, 0] - b[s, 1] * w0
        h11 = A[s, 1, 1] - b[s, 1] * w1
        h12 = A[s, 1, 2] - b[s, 1] * w2
        h20 = A[s, 2, 0] - b[s, 2] * w0
        h21 = A[s, 2, 1] - b[s, 2] * w1
        h22 = A[s, 2, 2] - b[s, 2] * w2
        # local scale of the warp at the centre: a true surface seen from a nearby view keeps
        # the window's shape within a factor of ~2; extreme squashing or stretching is how
        # wrong, strongly slanted planes fake a good correlation
        hz = h20 * px + h21 * py + h22
        if hz <= 1e-9:
            tmp[s] = miss
            continue
        uc = (h00 * px + h01 * py + h02) / hz
        vc = (h10 * px + h11 * py + h12) / hz
        m00 = (h00 - uc * h20) / hz
        m01 = (h01 - uc * h21) / hz
        m10 = (h10 - vc * h20) / hz
        m11 = (h11 - vc * h21) / hz
        e_ = 0.5 * (m00 + m11)
        f_ = 0.5 * (m00 - m11)
        g_ = 0.5 * (m10 + m01)
        k_ = 0.5 * (m10 - m01)
        q_ = math.sqrt(e_ * e_ + k_ * k_)
        r_ = math.sqrt(f_ * f_ + g_ * g_)
        if q_ + r_ > max_scale or abs(q_ - r_) < 1.0 / max_scale:
            tmp[s] = miss
            continue
        ws = sizes[s, 0] - 1.001
        hs = sizes[s, 1] - 1.001
        img = srcs[s]
        sj = 0.0
        sjj = 0.0
        sij = 0.0
        ok = True
        for k in range(K):
            qx = x + offs[k, 1]
            qy = y + offs[k, 0]
            wk = wts[y, x, k]
            if wk == 0.0:
                continue
            fx = qx + 0.5
            fy = qy + 0.5
            hz = h20 * fx + h21 * fy + h22
            if hz <= 1e-9:
                ok = False
                break
            u = (h00 * fx + h01 * fy + h02) / hz - 0.5
            v = (h10 * fx + h11 * fy + h12) / hz - 0.5
            if u < 0.0 or v < 0.0 or u >= ws or v >= hs:
                ok = False
                break
            j = _bilinear(img, u, v)
            sj += wk * j
            sjj += wk * j * j
            sij += wk * j * ref[qy, qx]
        if not ok:
            tmp[s] = miss
            continue
        m_j = sj
        var_j = sjj - m_j * m_j
        if var_j < 1e-8:
            tmp[s] = miss
            continue
        ncc = (sij - m_i * m_j) / (s_i * math.sqrt(var_j) + 1e-12)
        if ncc > 1.0:
            ncc = 1.0
        elif ncc < -1.0:
            ncc = -1.0
        c_s = 1.0 - ncc
        if lam > 0.0:
            c_s += lam * _reprojection_error(px, py, depth * rx, depth * ry, depth * rz, s,
                                             gdep, geo[1], geo[2], geo[3], geo[4], geo[5],
                                             gmax)
        tmp[s] = c_s
    # mean of the top_k lowest (insertion sort of a handful)
    for i in range(1, S):
        key = tmp[i]
        j = i - 1
        while j >= 0 and tmp[j] > key:
            tmp[j + 1] = tmp[j]
            j -= 1
        tmp[j + 1] = key
    k = min(top_k, S)
    acc = 0.0
    for i in range(k):
        acc += tmp[i]
    return acc / k


@nb.njit(cache=True, nogil=True)
def _window_weights(ref, offs, sigma_c, sigma_s, mu, sd):
    """Normalised bilateral weights (H, W, K) (0 outside the image) and the weighted mean and
    standard deviation of the reference window."""
    H, W = ref.shape
    K = offs.shape[0]
    wts = np.zeros((H, W, K), np.float32)
    for y in nb.prange(H):
        for x in range(W):
            c = ref[y, x]
            tot = 0.0
            for k in range(K):
                qy = y + offs[k, 0]
                qx = x + offs[k, 1]
                if qy < 0 or qx < 0 or qy >= H or qx >= W:
                    continue
                dd = math.sqrt(offs[k, 0] ** 2 + offs[k, 1] ** 2)
                wk = math.exp(-abs(ref[qy, qx] - c) / sigma_c - dd / sigma_s)
                wts[y, x, k] = wk
                tot += wk
            m = 0.0
            m2 = 0.0
            for k in range(K):
                wts[y, x, k] /= tot
                wk = wts[y, x, k]
                if wk > 0:
                    v = ref[y + offs[k, 0], x + offs[k, 1]]
                    m += wk * v
                    m2 += wk * v * v
            mu[y, x] = m
            sd[y, x] = math.sqrt(max(m2 - m * m, 0.0))
    return wts


@nb.njit(cache=True, nogil=True)
def _random_normal(rx, ry, rz):
    """A random unit normal facing the camera (against the ray), not too grazing."""
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    for _ in range(20):
        a = np.random.normal()
        b = np.random.normal()
        c = np.random.normal()
        n = math.sqrt(a * a + b * b + c * c) + 1e-12
        a /= n
        b /= n
        c /= n
        dot = (a * rx + b * ry + c * rz) / rn
        if dot > 0:
            a, b, c, dot = -a, -b, -c, -dot
        if dot < -GRAZING:
            return a, b, c
    return -rx / rn, -ry / rn, -rz / rn


@nb.njit(cache=True, nogil=True)
def _perturb_normal(nx, ny, nz, rx, ry, rz, scale):
    """The normal rotated randomly by up to about ``scale`` radians, facing the camera."""
    rn = math.sqrt(rx * rx + ry * ry + rz * rz)
    for _ in range(10):
        a = nx + scale * np.random.normal()
        b = ny + scale * np.random.normal()
        c = nz + scale * np.random.normal()
        n = math.sqrt(a * a + b * b + c * c) + 1e-12
        a /= n
        b /= n
        c /= n
        if (a * rx + b * ry + c * rz) / rn < -GRAZING:
            return a, b, c
    return nx, ny, nz


@nb.njit(cache=True, nogil=True)
def _seed(s):
    np.random.seed(s)


@nb.njit(cache=True, nogil=True)
def _init_costs(depth, normal, cost, ref, wts, offs, mu, sd, kinv, A, b, srcs, sizes, top_k,
                seed, max_scale, geo):
    H, W = depth.shape
    S = A.shape[0]
    for y in nb.prange(H):
        np.random.seed(seed + y)
        tmp = np.empty(S)
        for x in range(W):
            cost[y, x] = _cost(y, x, depth[y, x], normal[y, x, 0], normal[y, x, 1],
                               normal[y, x, 2], ref, wts, offs, mu, sd, kinv, A, b, srcs,
                               sizes, top_k, tmp, max_scale, geo)


@nb.njit(cache=True, nogil=True)
def _random_init(depth, normal, kinv, inv_lo, inv_hi, seed):
    H, W = depth.shape
    for y in nb.prange(H):
        np.random.seed(seed + 7919 * y)
        for x in range(W):
            px = x + 0.5
            py = y + 0.5
            rx = kinv[0, 0] * px + kinv[0, 1] * py + kinv[0, 2]
            ry = kinv[1, 0] * px + kinv[1, 1] * py + kinv[1, 2]
            rz = kinv[2, 0] * px + kinv[2, 1] * py + kinv[2, 2]
            inv = inv_lo + (inv_hi - inv_lo) * np.random.random()
            depth[y, x] = 1.0 / inv
            a, bb, c = _random_normal(rx, ry, rz)
            normal[y, x, 0] = a
            normal[y, x, 1] = bb
            normal[y, x, 2] = c


@nb.njit(cache=True, nogil=True)
def _sweep(colour, it, iters, depth, normal, cost, ref, wts, offs, mu, sd, kinv, A, b, srcs,
           sizes, top_k, inv_lo, inv_hi, seed, random_planes, max_scale, geo):
    """One half-iteration: pixels of ``colour`` test their neighbours' planes, then
    refinement hypotheses."""
    H, W = depth.shape
    S = A.shape[0]
    # perturbation scale shrinks with the iterations
    frac = 0.5 ** (it + 1)
    dn_scale = max(0.6 * frac, 0.02)
    for y in nb.prange(H):
        np.random.seed(seed + 1000003 * (2 * it + colour) + 31 * y)
        tmp = np.empty(S)
        cand = np.empty((12, 2), np.int64)
        for x in range((y + colour) % 2, W, 2):
            px = x + 0.5
            py = y + 0.5
            rx = kinv[0, 0] * px + kinv[0, 1] * py + kinv[0, 2]
            ry = kinv[1, 0] * px + kinv[1, 1] * py + kinv[1, 2]
            rz = kinv[2, 0] * px + kinv[2, 1] * py + kinv[2, 2]
            best_c = cost[y, x]
            bd = depth[y, x]
            bnx = normal[y, x, 0]
            bny = normal[y, x, 1]
            bnz = normal[y, x, 2]
            # candidates: 4 adjacent, and the best stored cost of each of 4 far runs
            nc = 0
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                qy = y + dy
                qx = x + dx
                if 0 <= qy < H and 0 <= qx < W:
                    cand[nc, 0] = qy
                    cand[nc, 1] = qx
                    nc += 1
            for dy, dx in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                bq = -1
                bqy = 0
                bqx = 0
                bcost = 1e9
                for r in range(3, 24, 2):
                    qy = y + dy * r
                    qx = x + dx * r
                    if 0 <= qy < H and 0 <= qx < W:
                        if cost[qy, qx] < bcost:
                            bcost = cost[qy, qx]
                            bqy = qy
                            bqx = qx
                            bq = 1
                if bq > 0:
                    cand[nc, 0] = bqy
                    cand[nc, 1] = bqx
                    nc += 1
            for ci in range(nc):
                qy = cand[ci, 0]
                qx = cand[ci, 1]
                nx = normal[qy, qx, 0]
                ny = normal[qy, qx, 1]
                nz = normal[qy, qx, 2]
                # the neighbour's plane along this pixel's ray
                qpx = qx + 0.5
                qpy = qy + 0.5
                qrx = kinv[0, 0] * qpx + kinv[0, 1] * qpy + kinv[0, 2]
                qry = kinv[1, 0] * qpx + kinv[1, 1] * qpy + kinv[1, 2]
                qrz = kinv[2, 0] * qpx + kinv[2, 1] * qpy + kinv[2, 2]
                num = depth[qy, qx] * (nx * qrx + ny * qry + nz * qrz)
                den = nx * rx + ny * ry + nz * rz
                if den > -1e-6:
                    continue
                d = num / den
                if d <= 0 or 1.0 / d < inv_lo or 1.0 / d > inv_hi:
                    continue
                if nx == bnx and ny == bny and nz == bnz and abs(d - bd) <= 1e-6 * bd:
                    continue  # the plane this pixel already has (propagation copies planes)
                c = _cost(y, x, d, nx, ny, nz, ref, wts, offs, mu, sd, kinv, A, b, srcs,
                          sizes, top_k, tmp, max_scale, geo)
                if c < best_c:
                    best_c = c
                    bd = d
                    bnx = nx
                    bny = ny
                    bnz = nz
            # refinement: perturbed depth and/or normal, and a random plane
            for r in range(0 if random_planes else 1, 4):
                if r == 0:
                    inv = inv_lo + (inv_hi - inv_lo) * np.random.random()
                    nx, ny, nz = _random_normal(rx, ry, rz)
                else:
                    inv = 1.0 / bd
                    if r != 2:
                        inv += (inv_hi - inv_lo) * frac * 0.25 * (2 * np.random.random() - 1)
                    if inv < inv_lo:
                        inv = inv_lo
                    if inv > inv_hi:
                        inv = inv_hi
                    if r != 3:
                        nx, ny, nz = _perturb_normal(bnx, bny, bnz, rx, ry, rz, dn_scale)
                    else:
                        nx, ny, nz = bnx, bny, bnz
                d = 1.0 / inv
                c = _cost(y, x, d, nx, ny, nz, ref, wts, offs, mu, sd, kinv, A, b, srcs,
                          sizes, top_k, tmp, max_scale, geo)
                if c < best_c:
                    best_c = c
                    bd = d
                    bnx = nx
                    bny = ny
                    bnz = nz
            cost[y, x] = best_c
            depth[y, x] = bd
            normal[y, x, 0] = bnx
            normal[y, x, 1] = bny
            normal[y, x, 2] = bnz


# -- driver -------------------------------------------------------------------------------------
def _offsets(window: int, step: int) -> np.ndarray:
    r = window // 2
    o = np.arange(-r, r + 1, step)
    yy, xx = np.meshgrid(o, o, indexing="ij")
    return np.stack([yy.ravel(), xx.ravel()], 1).astype(np.int64)


def _area_resize(img: np.ndarray, h: int, w: int) -> np.ndarray:
    if img.shape == (h, w):
        return img
    import torch
    import torch.nn.functional as F

    t = torch.from_numpy(np.ascontiguousarray(img, np.float32))[None, None]
    return F.interpolate(t, size=(h, w), mode="area")[0, 0].numpy()


def _level_inputs(ref_cam: Camera, src_cams: list[Camera], ref_grey, src_greys, s: float):
    cam = ref_cam.scaled(s) if s != 1 else ref_cam
    ref = _area_resize(ref_grey, cam.height, cam.width).astype(np.float32)
    kinv = np.linalg.inv(cam.K)
    S = len(src_cams)
    A = np.zeros((S, 3, 3))
    bvec = np.zeros((S, 3))
    sizes = np.zeros((S, 2))
    srcs = []
    hmax = wmax = 0
    scs = []
    for sc, g in zip(src_cams, src_greys, strict=True):
        c = sc.scaled(s) if s != 1 else sc
        scs.append(c)
        srcs.append(_area_resize(g, c.height, c.width).astype(np.float32))
        hmax, wmax = max(hmax, c.height), max(wmax, c.width)
    stack = np.zeros((S, hmax + 1, wmax + 1), np.float32)
    for i, (c, img) in enumerate(zip(scs, srcs, strict=True)):
        R_rel = c.R @ cam.R.T
        t_rel = c.t - R_rel @ cam.t
        A[i] = c.K @ R_rel @ kinv
        bvec[i] = c.K @ t_rel
        sizes[i] = (c.width, c.height)
        stack[i, : c.height, : c.width] = img
    return cam, ref, kinv, A, bvec, stack, sizes


def _geometry(ref_cam: Camera, src_cams: list[Camera], src_depths, weight: float,
              max_px: float):
    """The ``geo`` tuple of :func:`_cost` (a zero weight and empty maps: photometric only)."""
    S = len(src_cams)
    if src_depths is None or weight <= 0:
        z3 = np.zeros((S, 3, 3))
        return (np.zeros((S, 2, 2), np.float32), z3, z3, z3, np.zeros((S, 3)),
                np.asarray(ref_cam.K, np.float64), np.array([0.0, max_px]))
    hmax = max(d.shape[0] for d in src_depths)
    wmax = max(d.shape[1] for d in src_depths)
    stack = np.zeros((S, hmax + 1, wmax + 1), np.float32)
    K = np.zeros((S, 3, 3))
    Ki = np.zeros((S, 3, 3))
    R = np.zeros((S, 3, 3))
    t = np.zeros((S, 3))
    for i, (c, d) in enumerate(zip(src_cams, src_depths, strict=True)):
        if d.shape != (c.height, c.width):
            raise ValueError(f"source depth map {d.shape} does not match its camera {c.size}")
        stack[i, : d.shape[0], : d.shape[1]] = d
        K[i] = c.K
        Ki[i] = np.linalg.inv(c.K)
        R[i] = c.R @ ref_cam.R.T
        t[i] = c.t - R[i] @ ref_cam.t
    return (stack, K, Ki, R, t, np.asarray(ref_cam.K, np.float64),
            np.array([float(weight), float(max_px)]))


def patchmatch_depth(ref_cam: Camera, ref_grey: np.ndarray, src_cams: list[Camera],
                     src_greys: list[np.ndarray], depth_range: tuple[float, float],
                     settings: PatchMatchSettings, *, init: tuple | None = None,
                     src_depths: list[np.ndarray] | None = None) -> dict[str, np.ndarray]:
    """Depth, normal and confidence of the reference view at the size of ``ref_cam``.

    ``ref_grey`` (H, W) and ``src_greys`` [(Hs, Ws)] are matching images at the sizes of their
    cameras; ``depth_range`` (near, far) in camera z. Returns ``depth`` (H, W) float32 (0 where
    none), ``normal`` (H, W, 3) float32 (reference camera frame), ``confidence`` (H, W) float32
    in [0, 1] (0 where no depth), ``ncc`` (H, W) float32 (aggregated ZNCC of the winner) and
    ``plane_depth`` (H, W) float32 (the winner's depth everywhere, unmasked).

    The geometric pass (COLMAP's ``geom_consistency``): with ``init`` = (plane_depth, normal)
    of a first, photometric pass and ``src_depths`` the sources' first-pass ``plane_depth``
    maps (at their cameras' sizes), PatchMatch runs again at full resolution only, starting
    from ``init``, for ``settings.geom_iterations`` iterations, each source's cost adding
    ``settings.geom_weight`` times the forward-backward reprojection error through its depth
    map (at most ``settings.geom_max_px``). Views then agree where the photometric cost alone
    is ambiguous (a forward walk's small parallax, repetitive texture). Confidence and the
    ``min_ncc`` test use the photometric cost of the final planes.
    """
    near, far = depth_range
    inv_lo, inv_hi = 1.0 / far, 1.0 / near
    if settings.prefilter > 0:
        from scipy.ndimage import gaussian_filter

        ref_grey = gaussian_filter(ref_grey, settings.prefilter)
        src_greys = [gaussian_filter(g, settings.prefilter) for g in src_greys]
    offs = _offsets(settings.window, settings.step)
    top_k = max(1, min(settings.top_k, len(src_cams)))
    depth = normal = prev_kinv = None
    seed = int(settings.seed)
    _seed(seed)
    photometric = _geometry(ref_cam, src_cams, None, 0.0, settings.geom_max_px)
    geometric = init is not None and src_depths is not None
    levels = 1 if geometric else settings.levels
    for level in range(levels - 1, -1, -1):
        s = 0.5**level
        cam, ref, kinv, A, bvec, stack, sizes = _level_inputs(ref_cam, src_cams, ref_grey,
                                                              src_greys, s)
        h, w = ref.shape
        mu = np.zeros((h, w), np.float32)
        sd = np.zeros((h, w), np.float32)
        wts = _window_weights(ref, offs, settings.sigma_color, settings.sigma_space, mu, sd)
        geo = photometric
        if geometric:
            assert init is not None
            depth = np.ascontiguousarray(init[0], np.float64)
            normal = np.ascontiguousarray(init[1], np.float64)
            if depth.shape != (h, w):
                raise ValueError(f"init depth {depth.shape} does not match the camera {(h, w)}")
            normal /= np.linalg.norm(normal, axis=-1, keepdims=True) + 1e-12
            iters = settings.geom_iterations
            it0 = 2
            geo = _geometry(cam, src_cams, src_depths, settings.geom_weight,
                            settings.geom_max_px)
        elif depth is None:
            depth = np.zeros((h, w))
            normal = np.zeros((h, w, 3))
            _random_init(depth, normal, kinv, inv_lo, inv_hi, seed)
            iters = settings.iterations + (2 if level > 0 else 0)
            it0 = 0
        else:  # upsample the planes: nearest coarse pixel's plane through this pixel's ray
            depth, normal = _upsample_planes(depth, normal, prev_kinv, kinv, h, w)
            iters = settings.iterations + (1 if level > 0 else 0)
            it0 = 2  # finer levels start with smaller perturbations
        cost = np.zeros((h, w))
        _init_costs(depth, normal, cost, ref, wts, offs, mu, sd, kinv, A, bvec, stack, sizes,
                    top_k, seed, settings.max_scale, geo)
        for it in range(iters):
            for colour in (0, 1):
                _sweep(colour, it0 + it, iters, depth, normal, cost, ref, wts, offs, mu, sd,
                       kinv, A, bvec, stack, sizes, top_k, inv_lo, inv_hi, seed + 17 * level,
                       it0 == 0 or settings.random_fine, settings.max_scale, geo)
        if geo is not photometric:  # the photometric cost of the final planes
            _init_costs(depth, normal, cost, ref, wts, offs, mu, sd, kinv, A, bvec, stack,
                        sizes, top_k, seed, settings.max_scale, photometric)
        prev_kinv = kinv
    assert depth is not None and normal is not None
    ncc = 1.0 - cost
    ok = (ncc >= settings.min_ncc) & (sd >= settings.min_texture)
    conf = np.clip(ncc, 0, 1)
    plane_depth = depth.astype(np.float32)
    depth = np.where(ok, depth, 0.0).astype(np.float32)
    conf = np.where(ok, conf, 0.0).astype(np.float32)
    return {"depth": depth, "normal": normal.astype(np.float32), "confidence": conf,
            "ncc": ncc.astype(np.float32), "plane_depth": plane_depth}


def _upsample_planes(depth, normal, kinv_c, kinv_f, h, w):
    """Planes of a coarse level (hc, wc) at a finer one (h, w): each fine pixel takes the
    plane of the coarse pixel it falls in, intersected with its own ray."""
    hc, wc = depth.shape
    yy, xx = np.meshgrid(np.arange(h), np.arange(w), indexing="ij")
    cy = np.clip(((yy + 0.5) * hc / h).astype(np.int64), 0, hc - 1)
    cx = np.clip(((xx + 0.5) * wc / w).astype(np.int64), 0, wc - 1)
    n = normal[cy, cx]
    pc = np.stack([cx + 0.5, cy + 0.5, np.ones_like(cx, dtype=np.float64)], -1) @ kinv_c.T
    X = pc * depth[cy, cx][..., None]
    pf = np.stack([xx + 0.5, yy + 0.5, np.ones((h, w))], -1) @ kinv_f.T
    den = (n * pf).sum(-1)
    num = (n * X).sum(-1)
    d = np.where(den < -1e-6, num / np.where(den < -1e-6, den, -1.0), depth[cy, cx])
    d = np.where(d > 0, d, depth[cy, cx])
    return np.ascontiguousarray(d), np.ascontiguousarray(n)
