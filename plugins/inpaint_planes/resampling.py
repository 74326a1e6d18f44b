"""EWA resampling between input images and rectified planes (thesis 3.4.2 and 3.4.4).

Elliptical Weighted Average filtering after Heckbert (1989), the thesis' [67]. Conventions:
pixel (i, j) is column i, row j and covers [i, i+1) x [j, j+1), so its centre is at
(i + 0.5, j + 0.5); images are float32 arrays (H, W, C); coordinates are (x, y) pairs.

The filter. A destination pixel centre maps to the source position ``c`` with the Jacobian
``J`` = d(src)/d(dst) (2x2); the destination pixel's footprint in the source is the
ellipse ``J [-1/2, 1/2]^2`` with semi-axes ``s1 >= s2`` (the singular values of ``J``)
along the orthonormal directions ``e1, e2``. The resampling filter is a Gaussian
*prefilter* convolved with the *reconstruction* filter of the source, here the bilinear
tent:

- Prefilter: along ``e_k`` a Gaussian of standard deviation
  ``sigma_k = sigma_prefilter * sqrt(max(s_k^2 - 1, 0))`` source pixels, i.e. the blur that
  a destination pixel of width ``s_k`` needs on top of what the source's own sampling
  already provides. ``sigma_prefilter`` (0.5 destination pixels) is Heckbert's unit
  Gaussian; the Gaussian is truncated at the Mahalanobis radius ``support`` (3).
- Reconstruction: bilinear interpolation of the source. The convolution is evaluated by
  quadrature: bilinear taps on a grid along ``e1, e2`` with spacing
  ``clip(sigma_k, 0.5, 1)``, weighted by the Gaussian.

So a footprint of at most one source pixel in every direction (magnification, identity)
gives exactly bilinear interpolation (the identity returns the image), and minification
averages the footprint with a Gaussian of the footprint's shape (no aliasing).

Bounded support. The anisotropy is clamped (``s2 >= s1 / max_anisotropy``: the filter
blurs along the minor axis rather than aliasing), and large footprints are filtered on a
2x2 box-filtered pyramid of the source (masked, premultiplied): level ``k`` is chosen so
that the minor semi-axis there, ``s2 / 2^k``, lies in [2, 4) and the major prefilter sigma
at most ``max_sigma`` (8) level-``k`` pixels (the sigma is clamped on the coarsest
level). The number of taps per destination pixel is thus bounded by about
``(2 * ceil(support * max_sigma) + 1) * 11``.

Validity. A source ``mask`` (H, W) (False = not a source pixel, e.g. an image target)
and the image border exclude pixels; the filter weight is renormalised over the valid
source pixels, and a destination pixel whose *coverage* (the fraction of its filter
weight on valid source pixels) is below ``min_coverage`` (0.95: more than the Gaussian's
tail of its footprint leaves the source; 1.0 is strict, 0.5 lenient) is invalid: its values
are NaN. A band of about one filter radius along the image border and the mask edges is
thus invalid, and masked pixels never bleed into valid ones. Non-finite input coordinates
or Jacobians, and points behind the camera for homographies, are invalid too.

``inverse_area`` is the A_p of eq. 3.8: ``1 / |det J|``, the inverse of the footprint's
area in source pixels (1: one source pixel per destination pixel; 1/s^2 when a
destination pixel covers s x s source pixels, s^2 when it covers 1/s x 1/s). It is the
geometric footprint, before the anisotropy clamp and the reconstruction filter, and is
returned even where the values are invalid (inf for a singular J, NaN for a non-finite
one).
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np

SIGMA_PREFILTER = 0.5
SUPPORT = 3.0
MAX_SIGMA = 8.0
MAX_ANISOTROPY = 16.0
MIN_COVERAGE = 0.95


@numba.njit(parallel=True, fastmath=True, cache=True)
def _ewa_kernel(prem, weight, cx, cy, e1x, e1y, sig1, sig2, support, out,
                cov):  # pragma: no cover - compiled
    """Gaussian-weighted bilinear taps for N destination pixels on one pyramid level.

    prem (H, W, C) premultiplied colours, weight (H, W) source weights in [0, 1];
    cx, cy (N,) source positions; e1x, e1y (N,) unit major axes; sig1, sig2 (N,) prefilter
    sigmas along e1 and e2 (source pixels of this level). Writes out (N, C) the filtered
    colours (0 where nothing valid) and cov (N,) the valid fraction of the filter weight.
    """
    n = cx.shape[0]
    hh = prem.shape[0]
    ww = prem.shape[1]
    nc = prem.shape[2]
    r2 = support * support
    for m in numba.prange(n):
        x0 = cx[m]
        y0 = cy[m]
        s1 = sig1[m]
        s2 = sig2[m]
        ux = e1x[m]
        uy = e1y[m]
        k1 = 0
        h1 = 0.0
        if s1 > 1e-4:
            h1 = min(max(s1, 0.5), 1.0)
            k1 = int(math.ceil(support * s1 / h1))
        k2 = 0
        h2 = 0.0
        if s2 > 1e-4:
            h2 = min(max(s2, 0.5), 1.0)
            k2 = int(math.ceil(support * s2 / h2))
        for c in range(nc):
            out[m, c] = 0.0
        tot = 0.0
        den = 0.0
        for a in range(-k1, k1 + 1):
            ta = a * h1
            qa = 0.0
            if k1 > 0:
                qa = (ta / s1) * (ta / s1)
            if qa > r2:
                continue
            for b in range(-k2, k2 + 1):
                tb = b * h2
                q = qa
                if k2 > 0:
                    q += (tb / s2) * (tb / s2)
                if q > r2:
                    continue
                g = math.exp(-0.5 * q)
                tot += g
                # e2 = (-uy, ux)
                u = x0 + ta * ux - tb * uy - 0.5
                v = y0 + ta * uy + tb * ux - 0.5
                i0 = int(math.floor(u))
                j0 = int(math.floor(v))
                fx = u - i0
                fy = v - j0
                for corner in range(4):
                    i = i0 + (corner & 1)
                    j = j0 + (corner >> 1)
                    if i < 0 or j < 0 or i >= ww or j >= hh:
                        continue
                    bw = (fx if corner & 1 else 1.0 - fx) * (fy if corner >> 1 else 1.0 - fy)
                    gw = g * bw
                    if gw == 0.0:
                        continue
                    den += gw * weight[j, i]
                    for c in range(nc):
                        out[m, c] += gw * prem[j, i, c]
        if den > 0.0:
            for c in range(nc):
                out[m, c] /= den
        cov[m] = den / tot if tot > 0.0 else 0.0


def _pyramid(src: np.ndarray, mask: np.ndarray, levels: int) -> list[tuple[np.ndarray,
                                                                            np.ndarray]]:
    """Masked premultiplied 2x2 box pyramid: [(prem (H_k, W_k, C), weight (H_k, W_k))].

    Level k pixel i covers level-0 pixels [i 2^k, (i+1) 2^k), so a level-0 position x is
    x / 2^k on level k; odd sizes are padded with zero weight."""
    weight = mask.astype(np.float32)
    prem = np.where(mask[..., None], src, 0.0).astype(np.float32)
    out = [(prem, weight)]
    for _ in range(levels):
        h, w = weight.shape
        if h == 1 and w == 1:
            break
        ph, pw = h % 2, w % 2
        if ph or pw:
            prem = np.pad(prem, ((0, ph), (0, pw), (0, 0)))
            weight = np.pad(weight, ((0, ph), (0, pw)))
        prem = 0.25 * (prem[0::2, 0::2] + prem[1::2, 0::2] + prem[0::2, 1::2]
                       + prem[1::2, 1::2])
        weight = 0.25 * (weight[0::2, 0::2] + weight[1::2, 0::2] + weight[0::2, 1::2]
                         + weight[1::2, 1::2])
        out.append((np.ascontiguousarray(prem), np.ascontiguousarray(weight)))
    return out


def footprint(jacobian: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Semi-axes of the footprint ellipses of Jacobians (..., 2, 2) d(src)/d(dst).

    Returns s1 (...), s2 (...) with s1 >= s2 >= 0 (singular values, source pixels per
    destination pixel) and e1 (..., 2) the unit major axis in the source."""
    j = np.asarray(jacobian, dtype=np.float64)
    a = j[..., 0, 0] ** 2 + j[..., 0, 1] ** 2  # J J^T = [[a, b], [b, c]]
    b = j[..., 0, 0] * j[..., 1, 0] + j[..., 0, 1] * j[..., 1, 1]
    c = j[..., 1, 0] ** 2 + j[..., 1, 1] ** 2
    mean = 0.5 * (a + c)
    dev = np.hypot(0.5 * (a - c), b)
    s1 = np.sqrt(mean + dev)
    s2 = np.sqrt(np.maximum(mean - dev, 0.0))
    theta = 0.5 * np.arctan2(2.0 * b, a - c)
    e1 = np.stack([np.cos(theta), np.sin(theta)], axis=-1)
    return s1, s2, e1


def ewa_sample(src: np.ndarray, coords: np.ndarray, jacobian: np.ndarray,
               mask: np.ndarray | None = None, *, sigma_prefilter: float = SIGMA_PREFILTER,
               support: float = SUPPORT, max_sigma: float = MAX_SIGMA,
               max_anisotropy: float = MAX_ANISOTROPY,
               min_coverage: float = MIN_COVERAGE) -> tuple[np.ndarray, np.ndarray]:
    """EWA-filter ``src`` at the source positions of destination pixel centres.

    src (H, W, C) float image (or (H, W), treated as C = 1 and returned as (h, w, 1));
    coords (h, w, 2) the (x, y) source position of each destination pixel centre;
    jacobian (h, w, 2, 2) with ``jacobian[..., a, b] = d src_a / d dst_b`` (a, b in x, y);
    mask (H, W) bool, True where a source pixel may be used (None: all).

    Returns values (h, w, C) float32, NaN where invalid (coverage < ``min_coverage``,
    non-finite coords or Jacobian), and inverse_area (h, w) float64 = 1 / |det J| (A_p of
    eq. 3.8). See the module docstring for the filter and its parameters."""
    src = np.asarray(src)
    if src.ndim == 2:
        src = src[..., None]
    if src.ndim != 3 or src.shape[0] < 1 or src.shape[1] < 1 or src.shape[2] < 1:
        raise ValueError(f"src must be (H, W, C), got shape {src.shape}")
    coords = np.asarray(coords, dtype=np.float64)
    jacobian = np.asarray(jacobian, dtype=np.float64)
    if coords.ndim != 3 or coords.shape[-1] != 2:
        raise ValueError(f"coords must be (h, w, 2), got shape {coords.shape}")
    if jacobian.shape != coords.shape[:2] + (2, 2):
        raise ValueError(f"jacobian must be {coords.shape[:2] + (2, 2)}, got {jacobian.shape}")
    hs, ws, nc = src.shape
    if mask is None:
        mask = np.ones((hs, ws), dtype=bool)
    else:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (hs, ws):
            raise ValueError(f"mask must be {(hs, ws)}, got {mask.shape}")
    if not (sigma_prefilter > 0 and support > 0 and max_sigma > 0 and max_anisotropy >= 1):
        raise ValueError("sigma_prefilter, support, max_sigma must be > 0, "
                         "max_anisotropy >= 1")
    if not 0.0 <= min_coverage <= 1.0:
        raise ValueError(f"min_coverage must be in [0, 1], got {min_coverage}")
    finite = np.isfinite(src).all(axis=2)
    mask = mask & finite
    src = np.where(finite[..., None], src, 0.0).astype(np.float32)

    h, w = coords.shape[:2]
    cflat = coords.reshape(-1, 2)
    jflat = jacobian.reshape(-1, 2, 2)
    det = np.abs(jflat[:, 0, 0] * jflat[:, 1, 1] - jflat[:, 0, 1] * jflat[:, 1, 0])
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse_area = np.where(det > 0, 1.0 / det, np.inf)
    ok = np.isfinite(cflat).all(axis=1) & np.isfinite(jflat).all(axis=(1, 2))
    inverse_area[~np.isfinite(jflat).all(axis=(1, 2))] = np.nan
    values = np.full((h * w, nc), np.nan, dtype=np.float32)
    idx = np.flatnonzero(ok)
    if idx.size:
        s1, s2, e1 = footprint(jflat[idx])
        s2 = np.maximum(s2, s1 / max_anisotropy)
        # Pyramid level: minor semi-axis in [2, 4) there, major sigma at most max_sigma.
        with np.errstate(divide="ignore"):
            k_minor = np.floor(np.log2(np.maximum(s2, 1e-30) / 2.0))
            k_major = np.ceil(np.log2(np.maximum(s1, 1e-30)
                                      / math.sqrt(1.0 + (max_sigma / sigma_prefilter) ** 2)))
        level = np.maximum(np.maximum(k_minor, k_major), 0).astype(np.int64)
        n_levels = int(np.ceil(np.log2(max(hs, ws)))) if max(hs, ws) > 1 else 0
        level = np.minimum(level, n_levels)
        pyramid = _pyramid(src, mask, int(level.max()))
        level = np.minimum(level, len(pyramid) - 1)
        out = np.empty((idx.size, nc), dtype=np.float64)
        cov = np.empty(idx.size, dtype=np.float64)
        for k in np.unique(level):
            sel = np.flatnonzero(level == k)
            scale = 2.0 ** -int(k)
            sk1 = sigma_prefilter * np.sqrt(np.maximum((s1[sel] * scale) ** 2 - 1.0, 0.0))
            sk2 = sigma_prefilter * np.sqrt(np.maximum((s2[sel] * scale) ** 2 - 1.0, 0.0))
            sk1 = np.minimum(sk1, max_sigma)
            sk2 = np.minimum(sk2, sk1)
            prem, weight = pyramid[int(k)]
            c = cflat[idx[sel]] * scale
            o = np.empty((sel.size, nc), dtype=np.float64)
            cv = np.empty(sel.size, dtype=np.float64)
            _ewa_kernel(prem, weight, np.ascontiguousarray(c[:, 0]),
                        np.ascontiguousarray(c[:, 1]), np.ascontiguousarray(e1[sel, 0]),
                        np.ascontiguousarray(e1[sel, 1]), sk1, sk2, float(support), o, cv)
            out[sel] = o
            cov[sel] = cv
        good = cov >= max(min_coverage, 1e-12) - 1e-9
        values[idx[good]] = out[good]
    return values.reshape(h, w, nc), inverse_area.reshape(h, w)


def _as_homography(H: np.ndarray) -> np.ndarray:
    H = np.asarray(H, dtype=np.float64)
    if H.shape != (3, 3) or not np.isfinite(H).all():
        raise ValueError(f"H must be a finite 3x3 matrix, got shape {H.shape}")
    return H


def _as_shape(shape: tuple[int, int]) -> tuple[int, int]:
    if len(shape) < 2 or int(shape[0]) < 1 or int(shape[1]) < 1:
        raise ValueError(f"shape must be (h, w) with h, w >= 1, got {shape}")
    return int(shape[0]), int(shape[1])


def homography_points(H: np.ndarray, points: np.ndarray, *,
                      front: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Map destination points (..., 2) through a homography, with analytic Jacobians.

    H (3, 3) maps destination pixel coordinates (x, y, 1) to source pixel coordinates (both
    with centres at +0.5). Returns coords (..., 2) and jacobian (..., 2, 2) = d src / d dst
    (``jacobian[..., a, b] = d src_a / d dst_b``). Where the homogeneous w <= 0 (``front``:
    a point behind the camera when H is built as K [r1 r2 t] with positive depth; with
    ``front=False`` only w == 0), coords and Jacobian are NaN."""
    H = _as_homography(H)
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim < 1 or pts.shape[-1] != 2:
        raise ValueError(f"points must be (..., 2), got shape {pts.shape}")
    x, y = pts[..., 0], pts[..., 1]
    X = H[0, 0] * x + H[0, 1] * y + H[0, 2]
    Y = H[1, 0] * x + H[1, 1] * y + H[1, 2]
    Z = H[2, 0] * x + H[2, 1] * y + H[2, 2]
    bad = (Z <= 0) if front else (Z == 0)
    Z = np.where(bad, np.nan, Z)
    u = X / Z
    v = Y / Z
    jac = np.empty(pts.shape[:-1] + (2, 2))
    jac[..., 0, 0] = (H[0, 0] - u * H[2, 0]) / Z
    jac[..., 0, 1] = (H[0, 1] - u * H[2, 1]) / Z
    jac[..., 1, 0] = (H[1, 0] - v * H[2, 0]) / Z
    jac[..., 1, 1] = (H[1, 1] - v * H[2, 1]) / Z
    return np.stack([u, v], axis=-1), jac


def homography_coords(H: np.ndarray, shape: tuple[int, int], *,
                      front: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Source positions and analytic Jacobians of the pixel centres of a destination grid.

    H (3, 3) destination -> source pixel coordinates; shape (h, w[, ...]) of the
    destination. Returns coords (h, w, 2) and jacobian (h, w, 2, 2); see
    :func:`homography_points` (NaN behind the camera)."""
    h, w = _as_shape(shape)
    x, y = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    return homography_points(H, np.stack([x, y], axis=-1), front=front)


def warp_homography(src: np.ndarray, H: np.ndarray, shape: tuple[int, int],
                    mask: np.ndarray | None = None, **kwargs) -> tuple[np.ndarray, np.ndarray]:
    """Resample ``src`` (H, W, C) into a destination grid of ``shape`` (h, w) with EWA.

    H (3, 3) maps destination pixel coordinates to source pixel coordinates (e.g. rectified
    plane -> input image to build a rectified image, image -> plane to write back).
    Returns (values (h, w, C) NaN where invalid, inverse_area (h, w)); ``kwargs`` go to
    :func:`ewa_sample`."""
    coords, jac = homography_coords(H, shape)
    return ewa_sample(src, coords, jac, mask, **kwargs)


def point_sample(src: np.ndarray, coords: np.ndarray) -> np.ndarray:
    """Nearest-pixel lookup (no filtering), for comparison: src (H, W, C), coords
    (h, w, 2) -> (h, w, C), NaN outside the image."""
    src = np.asarray(src)
    if src.ndim == 2:
        src = src[..., None]
    coords = np.asarray(coords, dtype=np.float64)
    if coords.ndim != 3 or coords.shape[-1] != 2:
        raise ValueError(f"coords must be (h, w, 2), got shape {coords.shape}")
    with np.errstate(invalid="ignore"):
        i = np.floor(coords[..., 0])
        j = np.floor(coords[..., 1])
        ok = (i >= 0) & (j >= 0) & (i < src.shape[1]) & (j < src.shape[0])
    out = np.full(coords.shape[:2] + (src.shape[2],), np.nan, dtype=np.float32)
    out[ok] = src[j[ok].astype(np.int64), i[ok].astype(np.int64)]
    return out


def masked_gaussian(image: np.ndarray, known: np.ndarray, sigma: float,
                    min_weight: float = 0.0) -> np.ndarray:
    """Normalised Gaussian smoothing (standard deviation ``sigma`` px) of ``image`` (H, W)
    or (H, W, C) from its ``known`` pixels (H, W) bool: each pixel becomes the
    Gaussian-weighted mean of the known pixels around it, so what the unknown ones hold
    (NaN included) does not bleed in. Where the known pixels' weight is at most
    ``min_weight`` the result is NaN (``min_weight`` 0: 0 where no known pixel is near).
    Returns float32 of the image's shape."""
    a = np.asarray(image, np.float32)
    k = np.asarray(known, bool)
    w = cv2.GaussianBlur(k.astype(np.float32), (0, 0), sigma)
    if a.ndim == 3:
        k, w = k[..., None], w[..., None]
    # (cv2 drops a single channel's axis: reshape back)
    v = cv2.GaussianBlur(np.where(k, a, 0).astype(np.float32), (0, 0), sigma).reshape(a.shape)
    out = v / np.maximum(w, 1e-6)
    return np.where(w > min_weight, out, np.nan).astype(np.float32) if min_weight > 0 else out
