"""Image-space PatchMatch inpainting engine of thesis section 3.4.3: multi-resolution
expectation-maximisation with the patch distance of eq. 3.13, used in rectified planes by the
editor and, unchanged, as the per-view baseline ``patchmatch_per_view``.

Method (Wexler et al. 2007 / Newson et al. 2014 style, with the terms of the thesis):

* A pyramid of the image, the hole and the sources; at the coarsest level the hole is
  initialised by the line-aware sampling of eq. 3.12 (:mod:`.lines`); at every level
  expectation-maximisation alternates PatchMatch (Barnes et al. 2009: random init,
  propagation, random search) from target patches (centred within ``patch_size // 2`` of a hole
  pixel) to source patches (entirely inside the sources), and voting (a weighted mean, per hole
  pixel, of the co-located pixels of every matched source patch); the nearest-neighbour field
  (NNF) is then upsampled to the next level.
* Patch distance, eq. 3.13: ``d(t,s) = ||t-s||^2 + lambda_occ Omega(s)/omega_best
  + lambda_tfeat T(t,s) + lambda_res R(t,s)``. Units and choices (the thesis leaves them open):
  the squared differences are summed over channels and *averaged* over the target patch pixels
  that are hole or source (pixels outside the image or outside the extent are skipped), in the
  caller's colour units; T is the same average over the two texture-feature channels;
  ``Omega(s)`` is the mean over the pixels of s of the per-pixel occurrence map (how many
  target patches cover that pixel through their match, Kaspar et al. 2015; refreshed before
  each EM iteration's PatchMatch and held fixed during its sweeps) and
  ``omega_best = N_targets * patch_area / N_source_pixels`` its value if all sources were used
  uniformly; ``R(t,s) = max(0, mean A_s over s - mean A_t over the hole pixels of t)`` (eq. 3.15).
* Texture features (Newson et al. 2014): per pixel the mean of ``|I_x|, |I_y|`` (grey level,
  central differences between source pixels) over a window of ``2^(levels-1)`` px (at least 3)
  at full resolution, subsampled with the pyramid; the features of hole pixels are inpainted
  with the colours. ``lambda_occ = 0.01 (mean_s ||Tf(s)||_2)^2`` by default (eq. 3.14).
* Resolution maps (inverse EWA kernel areas, in pixels of their level) are averaged and
  divided by 4 at each coarser level: a coarser pixel covers 4 times the input area.

Inner loops are numba kernels: PatchMatch runs red-black (checkerboard) sweeps so that each
half-sweep is race-free under ``prange`` (propagation reads only the other colour: neighbours at
odd jump distances ``k, 1``, jump-flood style); random numbers are drawn by numpy beforehand, so
the result depends only on ``seed`` and not on the thread count. A level uses one numba
thread per ``_TARGETS_PER_THREAD`` target patches (at least one, at most numba's count).
Voting weights are ``exp(-d / (2 sigma^2))``, sigma^2 the 75th percentile of the level's d.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numba
import numpy as np

from mvframe_inpaint_planes import lines as _lines

__all__ = ["InpaintResult", "auto_lambda_occ", "inpaint", "inpaint_detailed", "texture_features"]

_N_FEAT = 2
# numba threads per level: one per this many target patches (thread start-up and, on a busy
# machine, oversubscription cost far more than they save on small levels)
_TARGETS_PER_THREAD = 40_000
_CONVERGED = 2e-4  # mean absolute change of the hole colours ending a level's EM early


# --------------------------------------------------------------------------- numba kernels


@numba.njit(cache=True, fastmath=True)
def _ssd(img, valid, ty, tx, sy, sx, r, chw, limit):
    """Weighted sum of squared differences over the valid pixels of target patch t."""
    acc = 0.0
    nc = img.shape[2]
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            if valid[ty + dy, tx + dx]:
                for c in range(nc):
                    d = img[ty + dy, tx + dx, c] - img[sy + dy, sx + dx, c]
                    acc += chw[c] * d * d
        if acc > limit:
            return acc
    return acc


@numba.njit(cache=True, fastmath=True)
def _dist(img, valid, inv_n, occ, res_s, res_t, lam_res, ty, tx, sy, sx, r, chw, best):
    """Eq. 3.13 for target centre t and source centre s; > best when it cannot beat best."""
    extra = occ[sy, sx] + lam_res * max(0.0, res_s[sy, sx] - res_t[ty, tx])
    if extra >= best:
        return np.inf
    w = inv_n[ty, tx]
    return _ssd(img, valid, ty, tx, sy, sx, r, chw, (best - extra) / w) * w + extra


@numba.njit(cache=True, parallel=True, fastmath=True)
def _recompute(tgt, nnf, cost, img, valid, inv_n, occ, res_s, res_t, lam_res, r, chw):
    for i in numba.prange(tgt.shape[0]):
        ty, tx = tgt[i, 0], tgt[i, 1]
        cost[ty, tx] = _dist(img, valid, inv_n, occ, res_s, res_t, lam_res, ty, tx,
                             nnf[ty, tx, 0], nnf[ty, tx, 1], r, chw, np.inf)


@numba.njit(cache=True, parallel=True, fastmath=True)
def _pm_sweep(tgt, nnf, cost, img, valid, inv_n, occ, res_s, res_t, lam_res, src_c, tgt_c,
              r, chw, jump, rnd, radius0):
    """One half-sweep of PatchMatch over targets of one checkerboard colour.

    tgt: (N, 2) target centres, all with the same (y + x) parity; propagation reads NNF
    entries at odd offsets only (the other colour), so the loop is race-free.
    rnd: (N, K, 2) uniform numbers in [0, 1) for the random search."""
    h, w = src_c.shape
    nk = rnd.shape[1]
    for i in numba.prange(tgt.shape[0]):
        ty, tx = tgt[i, 0], tgt[i, 1]
        by, bx = nnf[ty, tx, 0], nnf[ty, tx, 1]
        best = cost[ty, tx]
        # propagation (Barnes et al. 2009), from neighbours at distance 1 and `jump`
        for j in range(8):
            step = 1 if j < 4 else jump
            if step <= 1 and j >= 4:
                break
            k = j % 4
            dy = step if k == 0 else (-step if k == 1 else 0)
            dx = step if k == 2 else (-step if k == 3 else 0)
            qy, qx = ty + dy, tx + dx
            if qy < 0 or qy >= h or qx < 0 or qx >= w or not tgt_c[qy, qx]:
                continue
            sy, sx = nnf[qy, qx, 0] - dy, nnf[qy, qx, 1] - dx
            if sy < 0 or sy >= h or sx < 0 or sx >= w or not src_c[sy, sx]:
                continue
            if sy == by and sx == bx:
                continue
            d = _dist(img, valid, inv_n, occ, res_s, res_t, lam_res, ty, tx, sy, sx, r,
                      chw, best)
            if d < best:
                best, by, bx = d, sy, sx
        # random search with exponentially shrinking radius
        rad = radius0
        for k in range(nk):
            if rad < 1.0:
                break
            sy = by + int(math.floor((2.0 * rnd[i, k, 0] - 1.0) * rad + 0.5))
            sx = bx + int(math.floor((2.0 * rnd[i, k, 1] - 1.0) * rad + 0.5))
            sy = min(max(sy, r), h - 1 - r)
            sx = min(max(sx, r), w - 1 - r)
            rad *= 0.5
            if not src_c[sy, sx] or (sy == by and sx == bx):
                continue
            d = _dist(img, valid, inv_n, occ, res_s, res_t, lam_res, ty, tx, sy, sx, r,
                      chw, best)
            if d < best:
                best, by, bx = d, sy, sx
        nnf[ty, tx, 0] = by
        nnf[ty, tx, 1] = bx
        cost[ty, tx] = best


@numba.njit(cache=True, parallel=True, fastmath=True)
def _vote(hole_px, img, nnf, tgt_c, weight, r):
    """Voting: each hole pixel becomes the weighted mean of the co-located pixels of the
    source patches matched to every target patch covering it (all channels, in place; the
    source patches never contain hole pixels, so reads and writes do not overlap)."""
    nc = img.shape[2]
    for i in numba.prange(hole_px.shape[0]):
        py, px = hole_px[i, 0], hole_px[i, 1]
        acc = np.zeros(nc)
        wsum = 0.0
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                ty, tx = py - dy, px - dx
                if not tgt_c[ty, tx]:
                    continue
                wt = weight[ty, tx]
                sy, sx = nnf[ty, tx, 0] + dy, nnf[ty, tx, 1] + dx
                for c in range(nc):
                    acc[c] += wt * img[sy, sx, c]
                wsum += wt
        if wsum > 0.0:
            for c in range(nc):
                img[py, px, c] = acc[c] / wsum


@numba.njit(cache=True)
def _occurrence(tgt, nnf, r, h, w):
    """Per-pixel occurrence map (Kaspar et al. 2015): how many matched patches cover it."""
    omega = np.zeros((h, w))
    for i in range(tgt.shape[0]):
        sy, sx = nnf[tgt[i, 0], tgt[i, 1], 0], nnf[tgt[i, 0], tgt[i, 1], 1]
        for dy in range(-r, r + 1):
            for dx in range(-r, r + 1):
                omega[sy + dy, sx + dx] += 1.0
    return omega


# --------------------------------------------------------------------------- helpers


def _box_sum(a: np.ndarray, r: int) -> np.ndarray:
    """(H, W) -> (H, W) float64 sums over the (2r+1)^2 window, zero outside the array."""
    c = np.pad(np.asarray(a, np.float64), ((r + 1, r), (r + 1, r))).cumsum(0).cumsum(1)
    n = 2 * r + 1
    return c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]


def _down_axis(a: np.ndarray, axis: int) -> np.ndarray:
    """[1 3 3 1] filter and 2x subsampling along ``axis``: coarse i <- fine 2i-1 .. 2i+2."""
    n = a.shape[axis]
    nc = (n + 1) // 2
    widths = [(0, 0)] * a.ndim
    widths[axis] = (1, 2 * nc + 1 - n)
    p = np.pad(a, widths)

    def take(k: int) -> np.ndarray:
        return np.take(p, np.arange(k, k + 2 * nc, 2), axis=axis)

    return take(0) + 3.0 * take(1) + 3.0 * take(2) + take(3)


def _down_masked(a: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Masked 2x downsampling. a: (H, W) or (H, W, C); mask: (H, W) bool. Returns the
    weighted mean over the masked fine pixels (0 where none)."""
    m = mask.astype(np.float64)
    mm = m if a.ndim == 2 else m[..., None]
    num = _down_axis(_down_axis(np.asarray(a, np.float64) * mm, 0), 1)
    den = _down_axis(_down_axis(mm, 0), 1)
    return np.where(den > 0, num / np.maximum(den, 1e-12), 0.0).astype(np.float32)


def _down_masks(hole: np.ndarray, source: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Coarse hole = any 2x2 child in the hole; coarse source = not hole and all existing
    children source. (H, W) bool -> (ceil(H/2), ceil(W/2)) bool."""
    h, w = hole.shape
    ph, pw = h % 2, w % 2
    hp = np.pad(hole, ((0, ph), (0, pw)), constant_values=False)
    sp = np.pad(source, ((0, ph), (0, pw)), constant_values=True)
    hc = hp.reshape(hp.shape[0] // 2, 2, hp.shape[1] // 2, 2).any(axis=(1, 3))
    sc = sp.reshape(sp.shape[0] // 2, 2, sp.shape[1] // 2, 2).all(axis=(1, 3)) & ~hc
    return hc, sc


def texture_features(image: np.ndarray, valid: np.ndarray, window: int = 3) -> np.ndarray:
    """Texture features of Newson et al. 2014: mean of ``|I_x|, |I_y|`` over a window.

    image: (H, W, C) float; valid: (H, W) bool, pixels whose colour may be used (a gradient
    needs both central-difference neighbours valid; the window mean is over valid gradients).
    window: side in px. Returns (H, W, 2) float32 (0 where no valid gradient is near)."""
    grey = np.asarray(image, np.float64).mean(axis=2)
    v = np.asarray(valid, bool)
    gx = np.zeros_like(grey)
    gy = np.zeros_like(grey)
    mx = np.zeros(grey.shape, bool)
    my = np.zeros(grey.shape, bool)
    gx[:, 1:-1] = 0.5 * np.abs(grey[:, 2:] - grey[:, :-2])
    mx[:, 1:-1] = v[:, 2:] & v[:, :-2]
    gy[1:-1, :] = 0.5 * np.abs(grey[2:, :] - grey[:-2, :])
    my[1:-1, :] = v[2:, :] & v[:-2, :]
    out = np.zeros(grey.shape + (2,), np.float32)
    n = int(window)
    r0, r1 = n // 2, n - 1 - n // 2  # window [-r0, r1] (asymmetric for even sizes)

    def window_sum(a: np.ndarray) -> np.ndarray:
        c = np.pad(a, ((r0 + 1, r1), (r0 + 1, r1))).cumsum(0).cumsum(1)
        return c[n:, n:] - c[:-n, n:] - c[n:, :-n] + c[:-n, :-n]

    for k, (g, m) in enumerate(((gx, mx), (gy, my))):
        s = window_sum(np.where(m, g, 0.0))
        sm = window_sum(m.astype(np.float64))
        out[..., k] = np.where(sm > 0.5, s / np.maximum(sm, 1.0), 0.0)
    return out


def auto_lambda_occ(features: np.ndarray, source: np.ndarray) -> float:
    """Eq. 3.14: ``lambda_occ = 0.01 * (mean over source pixels of ||Tf(s)||_2)^2``.

    features: (H, W, F) texture features; source: (H, W) bool. Returns 0.0 without sources."""
    f = np.asarray(features, np.float64)[np.asarray(source, bool)]
    if f.size == 0:
        return 0.0
    return float(0.01 * np.linalg.norm(f, axis=1).mean() ** 2)


@dataclass
class InpaintResult:
    """What :func:`inpaint_detailed` returns.

    image: (H, W, 3) float32, the filled image (source pixels unchanged).
    nnf: (H, W, 2) int32, at the finest level, the ``(y, x)`` centre of the source patch
    matched to each target patch centre (pixels within ``patch_size // 2`` of the hole);
    -1 elsewhere.
    features: (H, W, 2) float32 texture features (inpainted in the hole).
    lambda_occ: the occurrence weight used. levels: pyramid levels run."""

    image: np.ndarray
    nnf: np.ndarray
    features: np.ndarray
    lambda_occ: float
    levels: int


@dataclass
class _Level:
    """One pyramid level, unpadded. img: (H, W, 3 + 2) colours + features; hole, source:
    (H, W) bool; res_s, res_t: (H, W) float32 resolution maps or None."""

    img: np.ndarray
    hole: np.ndarray
    source: np.ndarray
    res_s: np.ndarray | None
    res_t: np.ndarray | None


class _Solver:
    """The padded arrays of one level and its EM loop."""

    def __init__(self, lv: _Level, patch_size: int, lam_occ: float, lam_tfeat: float,
                 lam_res: float) -> None:
        r = patch_size // 2
        self.r = r
        h, w = lv.hole.shape
        self.h, self.w = h, w
        pad2 = ((r, r), (r, r))
        self.hole = np.pad(lv.hole, pad2)
        self.source = np.pad(lv.source, pad2)
        self.img = np.ascontiguousarray(np.pad(lv.img * (lv.hole | lv.source)[..., None],
                                               pad2 + ((0, 0),)).astype(np.float32))
        valid = self.hole | self.source
        self.valid = valid.astype(np.uint8)
        area = float(patch_size * patch_size)
        self.src_c = (_box_sum(self.source, r) > area - 0.5).astype(np.uint8)
        inside = np.zeros_like(self.hole)
        inside[r:r + h, r:r + w] = True
        tgt = (_box_sum(self.hole, r) > 0.5) & inside
        self.tgt_c = tgt.astype(np.uint8)
        ty, tx = np.nonzero(tgt)
        self.tgt = np.stack([ty, tx], axis=1).astype(np.int64)
        par = (ty + tx) % 2
        self.tgt_even = np.ascontiguousarray(self.tgt[par == 0])
        self.tgt_odd = np.ascontiguousarray(self.tgt[par == 1])
        hy, hx = np.nonzero(self.hole)
        self.hole_px = np.stack([hy, hx], axis=1).astype(np.int64)
        sy, sx = np.nonzero(self.src_c)
        self.src = np.stack([sy, sx], axis=1).astype(np.int64)
        nvalid = _box_sum(valid, r)
        self.inv_n = np.where(nvalid > 0, 1.0 / np.maximum(nvalid, 1.0), 0.0).astype(np.float32)
        self.chw = np.array([1.0, 1.0, 1.0] + [lam_tfeat] * _N_FEAT, np.float32)
        self.lam_occ = float(lam_occ)
        # omega_best: patch uses per source pixel if every usable source pixel were used alike
        usable = float((_box_sum(self.src_c, r) > 0.5).sum())
        self.omega_best = max(len(self.tgt) * area / max(usable, 1.0), 1e-9)
        self.lam_res = float(lam_res) if lv.res_s is not None else 0.0
        if lv.res_s is not None:
            a_s = np.pad(np.where(lv.source, lv.res_s, 0.0), pad2)
            self.res_s = (_box_sum(a_s, r) / area).astype(np.float32)  # mean A_s over s
            a_t = np.pad(np.where(lv.hole, lv.res_t, 0.0), pad2)
            nh = _box_sum(self.hole, r)
            self.res_t = np.where(nh > 0, _box_sum(a_t, r) / np.maximum(nh, 1.0),
                                  0.0).astype(np.float32)  # mean A_t over hole pixels of t
        else:
            self.res_s = np.zeros(self.hole.shape, np.float32)
            self.res_t = np.zeros(self.hole.shape, np.float32)
        self.occ = np.zeros(self.hole.shape, np.float32)
        self.nnf = np.full(self.hole.shape + (2,), -1, np.int32)
        self.cost = np.full(self.hole.shape, np.inf, np.float32)
        self.radius0 = float(max(h, w))
        self.n_random = int(math.ceil(math.log2(max(h, w, 2)))) + 1

    # -- NNF set-up ------------------------------------------------------------------------
    def random_nnf(self, rng: np.random.Generator, where: np.ndarray | None = None) -> None:
        """Uniform random source centres for all targets (or those flagged in ``where``,
        an (N_targets,) bool over ``self.tgt``)."""
        sel = self.tgt if where is None else self.tgt[where]
        pick = self.src[rng.integers(0, len(self.src), size=len(sel))]
        self.nnf[sel[:, 0], sel[:, 1]] = pick.astype(np.int32)

    def upsample_nnf(self, coarse: _Solver, rng: np.random.Generator) -> None:
        """NNF from the next coarser level: s = 2 s_c + (t - 2 t_c), checked for validity."""
        r, rc = self.r, coarse.r
        t = self.tgt - r  # unpadded
        tc = t // 2
        ok = coarse.tgt_c[tc[:, 0] + rc, tc[:, 1] + rc].astype(bool)
        sc = coarse.nnf[tc[:, 0] + rc, tc[:, 1] + rc].astype(np.int64) - rc
        s = 2 * sc + (t - 2 * tc) + r
        hp, wp = self.src_c.shape
        inb = (s[:, 0] >= 0) & (s[:, 0] < hp) & (s[:, 1] >= 0) & (s[:, 1] < wp)
        ok &= inb
        ok[ok] = self.src_c[s[ok, 0], s[ok, 1]].astype(bool)
        self.nnf[self.tgt[ok, 0], self.tgt[ok, 1]] = s[ok].astype(np.int32)
        if not ok.all():
            self.random_nnf(rng, ~ok)

    # -- EM --------------------------------------------------------------------------------
    def update_occurrence(self) -> None:
        """lambda_occ * Omega(s) / omega_best for every source centre (eq. 3.13, 2nd term)."""
        if self.lam_occ <= 0.0:
            return
        omega = _occurrence(self.tgt, self.nnf, self.r, *self.src_c.shape)
        area = (2 * self.r + 1) ** 2
        mean = _box_sum(omega, self.r) / area
        self.occ = (self.lam_occ * mean / self.omega_best).astype(np.float32)

    def recompute(self) -> None:
        self.update_occurrence()
        _recompute(self.tgt, self.nnf, self.cost, self.img, self.valid, self.inv_n, self.occ,
                   self.res_s, self.res_t, self.lam_res, self.r, self.chw)

    def patchmatch(self, iterations: int, rng: np.random.Generator) -> None:
        """PatchMatch iterations on the current image. The occurrence map (and with it every
        current cost) is refreshed once, at the start: it is held fixed during the sweeps so
        that they stay race-free."""
        self.recompute()
        for it in range(iterations):
            jump = (1 << max(0, 3 - it)) + 1 if it < 3 else 1  # 9, 5, 3, then 1 (odd)
            for group in (self.tgt_even, self.tgt_odd):
                rnd = rng.random((len(group), self.n_random, 2), dtype=np.float32)
                _pm_sweep(group, self.nnf, self.cost, self.img, self.valid, self.inv_n,
                          self.occ, self.res_s, self.res_t, self.lam_res, self.src_c,
                          self.tgt_c, self.r, self.chw, jump, rnd, self.radius0)

    def vote(self, uniform: bool = False) -> None:
        """Weighted voting, weights exp(-d / (2 sigma^2)) with sigma^2 the 75th percentile of
        the patch distances (Newson et al. 2014); ``uniform``: plain mean."""
        if uniform:
            wgt = np.ones(self.cost.shape, np.float32)
        else:
            self.recompute()
            d = self.cost[self.tgt[:, 0], self.tgt[:, 1]]
            sig2 = float(np.percentile(d[np.isfinite(d)], 75)) if np.isfinite(d).any() else 0.0
            with np.errstate(over="ignore", invalid="ignore"):
                wgt = (np.exp(-self.cost / (2.0 * sig2)) if sig2 > 0
                       else np.ones(self.cost.shape)).astype(np.float32)
            wgt[~np.isfinite(wgt)] = 0.0
            wgt = np.maximum(wgt, 1e-8).astype(np.float32)
        _vote(self.hole_px, self.img, self.nnf, self.tgt_c, wgt, self.r)

    def em(self, em_iterations: int, pm_iterations: int, rng: np.random.Generator) -> None:
        hp = self.hole_px
        for _ in range(em_iterations):
            before = self.img[hp[:, 0], hp[:, 1], :3].copy()
            self.patchmatch(pm_iterations, rng)
            self.vote()
            change = float(np.abs(self.img[hp[:, 0], hp[:, 1], :3] - before).mean())
            if change < _CONVERGED:
                break

    def unpadded(self) -> np.ndarray:
        r = self.r
        return self.img[r:r + self.h, r:r + self.w]

    def unpadded_nnf(self) -> np.ndarray:
        r = self.r
        out = self.nnf[r:r + self.h, r:r + self.w].copy()
        ok = self.tgt_c[r:r + self.h, r:r + self.w].astype(bool)
        out[ok] -= r
        out[~ok] = -1
        return out


# --------------------------------------------------------------------------- validation


def _check_map(name: str, a: np.ndarray | None, shape: tuple[int, int], ndim: int,
               boolean: bool = False, where: np.ndarray | None = None) -> np.ndarray | None:
    """Shape/dtype checks; numeric maps must be finite where they are read (``where``, an
    (H, W) bool; everywhere when None) and are returned as float32 with 0 elsewhere."""
    if a is None:
        return None
    a = np.asarray(a)
    want = shape if ndim == 2 else shape + (3,)
    if a.shape != want:
        raise ValueError(f"{name} must have shape {want}, got {a.shape}")
    if boolean:
        if a.dtype != np.bool_:
            raise ValueError(f"{name} must be a bool array, got dtype {a.dtype}")
        return a
    if not (np.issubdtype(a.dtype, np.floating) or np.issubdtype(a.dtype, np.integer)):
        raise ValueError(f"{name} must be numeric, got dtype {a.dtype}")
    a = a.astype(np.float32)
    used = a if where is None else a[where]
    if not np.isfinite(used).all():
        raise ValueError(f"{name} contains NaN or infinite values where it is used")
    if where is not None:
        a = np.where(where if a.ndim == 2 else where[..., None], a, 0.0).astype(np.float32)
    return a


def _auto_levels(hole: np.ndarray, source: np.ndarray, patch_size: int,
                 requested: int | None) -> int:
    """Pyramid depth: enough that the hole is at most one patch thick at the coarsest level
    (Newson et al. 2014), fewer while the coarsest level would be smaller than two patches
    or hold fewer than 64 source patches. ``requested`` is clamped to the same limits."""
    if requested is None:
        d = cv2.distanceTransform(np.pad(hole, 1).astype(np.uint8), cv2.DIST_L2, 3)
        thick = 2.0 * float(d.max())
        want = 1 + max(0, math.ceil(math.log2(max(thick, 1.0) / patch_size)))
    else:
        want = int(requested)
    r = patch_size // 2
    area = patch_size * patch_size
    ok_levels = 1
    hc, sc = hole, source
    for lev in range(2, want + 1):
        hc, sc = _down_masks(hc, sc)
        n_src = int((_box_sum(np.pad(sc, r), r)[r:-r, r:-r] > area - 0.5).sum())
        if min(hc.shape) < 2 * patch_size or n_src < 64:
            break
        ok_levels = lev
    return ok_levels


# --------------------------------------------------------------------------- public API


def inpaint(
    image: np.ndarray,
    hole: np.ndarray,
    *,
    source: np.ndarray | None = None,
    init: np.ndarray | None = None,
    source_resolution: np.ndarray | None = None,
    target_resolution: np.ndarray | None = None,
    patch_size: int = 7,
    levels: int | None = None,
    em_iterations: int = 6,
    pm_iterations: int = 3,
    lambda_tfeat: float = 0.001,
    lambda_res: float = 0.1,
    lambda_occ: float | None = None,
    line_init: bool = True,
    seed: int = 0,
) -> np.ndarray:
    """Fill ``hole`` by multi-resolution PatchMatch EM with the distance of eq. 3.13.

    image: (H, W, 3) float (float32 used), values expected in [0, 1], sRGB-encoded or linear:
    the distance works on what it gets. hole: (H, W) bool, pixels to synthesise.
    source: (H, W) bool, valid source pixels (default ``~hole``); must not meet the hole;
    pixels neither hole nor source are ignored (outside the extent) and returned unchanged.
    init: (H, W, 3) initial guess for the hole (e.g. an upsampled coarser cascade level):
    the pyramid is skipped and EM runs at this resolution only, starting from it; read (and
    required finite) at hole pixels only.
    source_resolution: (H, W) A_s, inverse EWA kernel area that sampled each source pixel
    (eq. 3.15), read at source pixels; target_resolution: (H, W) A_t(I_min(t)) of the hole
    pixels (eq. 3.15-3.16), read at hole pixels; both or neither (None disables the
    resolution term). Both in pixels of this image (divided by 4 per coarser pyramid level).
    patch_size: odd side of the square patches; levels: pyramid depth (None: automatic,
    clamped so that the coarsest level keeps usable sources); em_iterations: EM iterations per
    level (a level stops early once the hole stops changing); pm_iterations: PatchMatch
    iterations per EM iteration; lambda_tfeat, lambda_res, lambda_occ: weights of eq. 3.13
    (lambda_occ None: eq. 3.14); line_init: line-aware initialisation of eq. 3.12 at the
    coarsest level (False: uniform random sources); seed: all randomness.
    Returns (H, W, 3) float32: ``image`` with the hole filled; other pixels unchanged exactly.
    Raises ValueError on malformed inputs or when no source patch fits.
    """
    return inpaint_detailed(
        image, hole, source=source, init=init, source_resolution=source_resolution,
        target_resolution=target_resolution, patch_size=patch_size, levels=levels,
        em_iterations=em_iterations, pm_iterations=pm_iterations, lambda_tfeat=lambda_tfeat,
        lambda_res=lambda_res, lambda_occ=lambda_occ, line_init=line_init, seed=seed,
    ).image


def inpaint_detailed(
    image: np.ndarray,
    hole: np.ndarray,
    *,
    source: np.ndarray | None = None,
    init: np.ndarray | None = None,
    source_resolution: np.ndarray | None = None,
    target_resolution: np.ndarray | None = None,
    patch_size: int = 7,
    levels: int | None = None,
    em_iterations: int = 6,
    pm_iterations: int = 3,
    lambda_tfeat: float = 0.001,
    lambda_res: float = 0.1,
    lambda_occ: float | None = None,
    line_init: bool = True,
    seed: int = 0,
) -> InpaintResult:
    """:func:`inpaint` that also returns the final NNF, the features and the weights used
    (see :class:`InpaintResult`). Same arguments."""
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must have shape (H, W, 3), got {img.shape}")
    if not np.issubdtype(img.dtype, np.floating):
        raise ValueError(f"image must be a float array with values in [0, 1], got {img.dtype}")
    shape = img.shape[:2]
    img = _check_map("image", img, shape, 3)
    hole = _check_map("hole", hole, shape, 2, boolean=True)
    source = ~hole if source is None else _check_map("source", source, shape, 2, boolean=True)
    if (source & hole).any():
        raise ValueError("source and hole overlap")
    init = _check_map("init", init, shape, 3, where=hole)
    a_s = _check_map("source_resolution", source_resolution, shape, 2, where=source)
    a_t = _check_map("target_resolution", target_resolution, shape, 2, where=hole)
    if (a_s is None) != (a_t is None):
        raise ValueError("give both source_resolution and target_resolution, or neither")
    if int(patch_size) != patch_size or patch_size < 3 or patch_size % 2 == 0:
        raise ValueError(f"patch_size must be an odd integer >= 3, got {patch_size}")
    patch_size = int(patch_size)
    if levels is not None and (int(levels) != levels or levels < 1):
        raise ValueError(f"levels must be None or an integer >= 1, got {levels}")
    for name, v in (("em_iterations", em_iterations), ("pm_iterations", pm_iterations)):
        if int(v) != v or v < 1:
            raise ValueError(f"{name} must be an integer >= 1, got {v}")
    for name, v in (("lambda_tfeat", lambda_tfeat), ("lambda_res", lambda_res),
                    ("lambda_occ", 0.0 if lambda_occ is None else lambda_occ)):
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {v}")
    if (a_s is not None and (a_s[source] < 0).any()) or (
            a_t is not None and (a_t[hole] < 0).any()):
        raise ValueError("resolution maps must be >= 0")

    out = img.copy()
    empty_nnf = np.full(shape + (2,), -1, np.int32)
    if not hole.any():
        return InpaintResult(out, empty_nnf, np.zeros(shape + (2,), np.float32),
                             0.0 if lambda_occ is None else float(lambda_occ), 0)
    r = patch_size // 2
    area = patch_size * patch_size
    n_src = int((_box_sum(np.pad(source, r), r)[r:-r, r:-r] > area - 0.5).sum())
    if n_src == 0:
        raise ValueError(f"no {patch_size}x{patch_size} patch lies entirely in the source")

    n_levels = 1 if init is not None else _auto_levels(hole, source, patch_size, levels)
    rng = np.random.default_rng(seed)

    # texture features at full resolution (window 2^(L-1), Newson et al. 2014)
    window = max(3, 2 ** (n_levels - 1))
    if init is not None:
        composite = np.where(hole[..., None], init, img)
        feats = texture_features(composite, hole | source, window)
    else:
        composite = img
        feats = texture_features(img, source, window)
    lam_occ = auto_lambda_occ(feats, source) if lambda_occ is None else float(lambda_occ)

    # pyramid, finest first
    base = np.concatenate([composite, feats], axis=2).astype(np.float32)
    pyr = [_Level(base, hole, source, a_s, a_t)]
    for _ in range(n_levels - 1):
        f = pyr[-1]
        hc, sc = _down_masks(f.hole, f.source)
        imc = _down_masked(f.img, f.source)
        rs = None if f.res_s is None else _down_masked(f.res_s, f.source) / 4.0
        rt = None if f.res_t is None else _down_masked(f.res_t, f.hole) / 4.0
        pyr.append(_Level(imc, hc, sc, rs, rt))

    prev: _Solver | None = None
    threads0 = numba.get_num_threads()
    try:
        for li in range(n_levels - 1, -1, -1):
            sol = _Solver(pyr[li], patch_size, lam_occ, lambda_tfeat, lambda_res)
            if len(sol.src) == 0:
                raise ValueError("no source patch at a pyramid level; use fewer levels")
            numba.set_num_threads(max(1, min(threads0, len(sol.tgt) // _TARGETS_PER_THREAD)))
            _run_level(sol, prev, init is not None, img, source, hole, n_levels, line_init,
                       int(em_iterations), int(pm_iterations), rng)
            prev = sol
    finally:
        numba.set_num_threads(threads0)

    assert prev is not None
    res = prev.unpadded()
    out[hole] = res[hole, :3]
    feats_out = res[..., 3:].copy()
    return InpaintResult(out, prev.unpadded_nnf(), feats_out, lam_occ, n_levels)


def _run_level(sol: _Solver, prev: _Solver | None, has_init: bool, img: np.ndarray,
               source: np.ndarray, hole: np.ndarray, n_levels: int, line_init: bool,
               em_iterations: int, pm_iterations: int, rng: np.random.Generator) -> None:
    """Initialise one level (upsampled NNF, given init, or 3.4.3.1) and run its EM."""
    if prev is not None:
        sol.upsample_nnf(prev, rng)
        sol.vote(uniform=True)  # image of this level from the upsampled NNF
    elif has_init:
        sol.random_nnf(rng)
    else:
        _initialise_coarsest(sol, img, source, hole, n_levels, line_init, rng)
    sol.em(em_iterations, pm_iterations, rng)


def _initialise_coarsest(sol: _Solver, img: np.ndarray, source: np.ndarray, hole: np.ndarray,
                         n_levels: int, line_init: bool, rng: np.random.Generator) -> None:
    """3.4.3.1: draw a source centre for every coarsest-level hole pixel (eq. 3.12, or
    uniformly), transfer and mean-blend the patches, and seed the NNF with the draws."""
    r = sol.r
    seg = None
    n_lines = 0
    if line_init:
        seg = _lines.detect_lines(img, source)
        n_lines = len(seg)
        if n_lines:
            d = cv2.distanceTransform(np.pad(hole, 1).astype(np.uint8), cv2.DIST_L2, 3)
            seg = _lines.extend_segments(seg, 2.0 * float(d.max()))
            seg = _lines.scale_lines(seg, 2.0 ** (n_levels - 1))
    targets = sol.hole_px - r  # unpadded (y, x)
    sources = sol.src - r
    pick = _lines.sample_sources(targets, sources, seg, sol.w, sol.h, rng, n_lines=n_lines,
                                 uniform=not line_init)
    chosen = sol.src[pick]
    padded = _lines.transfer_patches(sol.img, sol.hole, sol.hole_px, chosen, r)
    sol.img[...] = padded
    sol.random_nnf(rng)
    sol.nnf[sol.hole_px[:, 0], sol.hole_px[:, 1]] = chosen.astype(np.int32)
