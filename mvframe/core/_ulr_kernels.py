"""Numba kernels of the ULR renderer: per-pixel penalty and top-k insertion for one input
view, and weighted bilinear accumulation of one input image (pixel centres at +0.5)."""

from __future__ import annotations

import math

import numba
import numpy as np


@numba.njit(parallel=True, fastmath=True, cache=True)
def insert_view(P, dir_n, dist_n, R, t, C, fx, fy, cx, cy, width, height, depth, vi, tol,
                falloff, alpha, pen, idx, vis, su, sv):  # pragma: no cover - compiled
    """Fold input view ``vi`` into the sorted per-pixel top-K lists (M, K) in place.

    P (M, 3) proxy points of the novel view, dir_n (M, 3) unit directions from the novel
    centre, dist_n (M,) distances; R (3, 3), t (3,), C (3,) the input camera; depth (H, W)
    its proxy z-depth (0 = empty). Penalty: angle + alpha * relative resolution loss; a
    point outside the image, behind the camera or failing soft visibility is skipped.
    """
    m_count = P.shape[0]
    k = pen.shape[1]
    for m in numba.prange(m_count):
        px, py, pz = P[m, 0], P[m, 1], P[m, 2]
        z = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz + t[2]
        if z <= 1e-6:
            continue
        x = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz + t[0]
        y = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz + t[1]
        u = fx * x / z + cx
        v = fy * y / z + cy
        if u < 0 or v < 0 or u >= width or v >= height:
            continue
        d = depth[int(v), int(u)]
        if d <= 0:
            continue
        rel = abs(z - d) / z
        w = 1.0 - (rel - tol) / falloff
        if w <= 0:
            continue
        if w > 1:
            w = 1.0
        dx, dy, dz = px - C[0], py - C[1], pz - C[2]
        di = math.sqrt(dx * dx + dy * dy + dz * dz)
        if di <= 1e-12:
            continue
        c = (dx * dir_n[m, 0] + dy * dir_n[m, 1] + dz * dir_n[m, 2]) / di
        c = min(1.0, max(-1.0, c))
        dn = max(dist_n[m], 1e-12)
        p = math.acos(c) + alpha * max(0.0, di - dn) / dn
        if p >= pen[m, k - 1]:
            continue
        j = k - 1
        while j > 0 and pen[m, j - 1] > p:
            pen[m, j] = pen[m, j - 1]
            idx[m, j] = idx[m, j - 1]
            vis[m, j] = vis[m, j - 1]
            su[m, j] = su[m, j - 1]
            sv[m, j] = sv[m, j - 1]
            j -= 1
        pen[m, j] = p
        idx[m, j] = vi
        vis[m, j] = w
        su[m, j] = u
        sv[m, j] = v


@numba.njit(parallel=True, fastmath=True, cache=True)
def accumulate_view(img, vi, idx, wts, su, sv, color):  # pragma: no cover - compiled
    """color[m] += wts[m, j] * bilinear(img, su[m, j], sv[m, j]) where idx[m, j] == vi."""
    h, w = img.shape[0], img.shape[1]
    m_count, k = idx.shape
    for m in numba.prange(m_count):
        for j in range(k):
            if idx[m, j] != vi or wts[m, j] <= 0:
                continue
            x = su[m, j] - 0.5
            y = sv[m, j] - 0.5
            x0 = int(math.floor(x))
            y0 = int(math.floor(y))
            fx = x - x0
            fy = y - y0
            xa = min(max(x0, 0), w - 1)
            xb = min(max(x0 + 1, 0), w - 1)
            ya = min(max(y0, 0), h - 1)
            yb = min(max(y0 + 1, 0), h - 1)
            wt = wts[m, j]
            for c in range(3):
                top = img[ya, xa, c] * (1 - fx) + img[ya, xb, c] * fx
                bot = img[yb, xa, c] * (1 - fx) + img[yb, xb, c] * fx
                color[m, c] += wt * (top * (1 - fy) + bot * fy)


def warm_up() -> None:
    """Compile both kernels on tiny inputs (tests and benchmarks call it to keep JIT time
    out of their measurements)."""
    P = np.zeros((1, 3), np.float32)
    P[0, 2] = 1
    one = np.ones(1, np.float32)
    arr = np.full((1, 2), np.inf, np.float32)
    idx = np.full((1, 2), -1, np.int32)
    z = np.zeros((1, 2), np.float32)
    insert_view(P, P.copy(), one, np.eye(3, dtype=np.float32), np.zeros(3, np.float32),
                np.zeros(3, np.float32), np.float32(1), np.float32(1), np.float32(0.5),
                np.float32(0.5), 1, 1, np.ones((1, 1), np.float32), 0, np.float32(0.01),
                np.float32(0.04), np.float32(0.2), arr, idx, z, z.copy(), z.copy())
    accumulate_view(np.zeros((1, 1, 3), np.float32), 0, idx, z, z, z,
                    np.zeros((1, 3), np.float32))
