"""Line-aware initialisation of the coarsest inpainting level (thesis 3.4.3.1, eq. 3.12).

Straight lines are found with Canny (its Gaussian smoothing included) + probabilistic Hough
on the known (source) pixels at the highest resolution; at the coarsest level every target
pixel t draws a source pixel s with the density G(s, t) of eq. 3.12, which discourages pairs
(t, s) whose segment crosses many lines, and the patches around the drawn sources are
transferred and mean-blended.

Conventions: pixel positions are ``(y, x)`` rows of int arrays; line segments are OpenCV's
``(x1, y1, x2, y2)`` rows of float arrays, in pixel-centre coordinates of the image they were
detected in.
"""

from __future__ import annotations

import cv2
import numpy as np

from .resampling import masked_gaussian

__all__ = [
    "count_crossings",
    "detect_lines",
    "extend_segments",
    "log_density",
    "sample_sources",
    "scale_lines",
    "transfer_patches",
]


#: standard deviation (px) of the Gaussian that Canny's detector smooths with before its
#: gradient (Canny 1986; OpenCV's ``cv2.Canny`` leaves that step to the caller). Without it
#: the per-pixel noise of a 4-spp render is edges: 33 segments on a street31_rec facade, 68
#: on its ground, nearly all noise, and extended through the hole they split it into cells
#: that eq. 3.12 fills from the few sources inside each (the facade's darkest); at 1.4,
#: 0 and 2 segments (docs/benchmarks.md, session 21)
CANNY_SIGMA = 1.4


def detect_lines(
    image: np.ndarray,
    source: np.ndarray,
    *,
    low_threshold: float = 50.0,
    high_threshold: float = 150.0,
    min_length: float | None = None,
    max_gap: float = 3.0,
    max_lines: int = 256,
    sigma: float = CANNY_SIGMA,
) -> np.ndarray:
    """Straight line segments of the known pixels (Canny edge detector + Hough transform).

    image: (H, W, 3) or (H, W) float, values about [0, 1] (thresholds are on the 8-bit
    scale, Canny's Sobel gradient, strongest colour channel). source: (H, W) bool, the pixels whose
    content is known; edges closer than 2 px to an unknown pixel are dropped, so that the border
    of the hole (whose content is arbitrary) yields no line. min_length: shortest segment kept,
    default ``max(8, 0.04 * max(H, W))`` px; it is also the Hough accumulator threshold.
    sigma: Canny's Gaussian smoothing (px; 0: none), over the known pixels only (normalised
    convolution, so the hole's content does not bleed into them).
    Returns (N, 4) float32 ``(x1, y1, x2, y2)``, the ``max_lines`` longest segments.
    """
    img = np.asarray(image, dtype=np.float32)
    if img.ndim not in (2, 3) or np.asarray(source).shape != img.shape[:2]:
        raise ValueError(f"image {np.shape(image)} and source {np.shape(source)} do not match")
    if img.ndim == 3 and img.shape[2] not in (1, 3):
        raise ValueError(f"image must have 1 or 3 channels, got {img.shape[2]}")
    h, w = img.shape[:2]
    img = np.nan_to_num(img)
    if sigma > 0:
        img = masked_gaussian(img, source, sigma)
    # 8-bit colour Canny: the gradient of the channel with the strongest response, so that
    # edges between regions of equal grey level are found too
    u8 = np.ascontiguousarray(np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8))
    edges = cv2.Canny(u8, float(low_threshold), float(high_threshold), L2gradient=True)
    known = cv2.erode(np.asarray(source, np.uint8), np.ones((5, 5), np.uint8),
                      borderType=cv2.BORDER_REPLICATE)
    edges[known == 0] = 0
    if min_length is None:
        min_length = max(8.0, 0.04 * max(h, w))
    found = cv2.HoughLinesP(edges, 1.0, np.pi / 180.0, int(round(min_length)),
                            minLineLength=float(min_length), maxLineGap=float(max_gap))
    if found is None:
        return np.zeros((0, 4), np.float32)
    seg = _longest(found.reshape(-1, 4).astype(np.float64), max_lines)
    return _longest(_refit(seg, edges), max_lines).astype(np.float32)


def _longest(seg: np.ndarray, n: int) -> np.ndarray:
    """The ``n`` longest of the segments (N, 4), longest first."""
    length = np.hypot(seg[:, 2] - seg[:, 0], seg[:, 3] - seg[:, 1])
    return seg[np.argsort(-length, kind="stable")[:n]]


def _refit(seg: np.ndarray, edges: np.ndarray, reach: float = 1.5) -> np.ndarray:
    """Each Hough segment (N, 4) moved onto the total-least-squares line of the edge pixels
    within ``reach`` px of it, its ends projected onto that line: the Hough transform's
    angle and offset are quantised to its 1 degree and 1 px bins, and a short segment's
    error grows along its extension through the hole (the slanted edge of
    ``test_line_init_keeps_slanted_edge_straight``, once smoothed: 2.25 px off across the
    32-px hole without the refit). Segments with fewer than 4 such pixels are kept as they
    are."""
    ey, ex = np.nonzero(edges)
    pts = np.stack([ex, ey], 1).astype(np.float64)
    out = seg.copy()
    for i, (x1, y1, x2, y2) in enumerate(seg):
        d = np.array([x2 - x1, y2 - y1])
        n = float(np.hypot(*d))
        if n < 1e-9:
            continue
        u = d / n
        rel = pts - (x1, y1)
        along = rel @ u
        near = (np.abs(rel @ (-u[1], u[0])) <= reach) & (along >= -reach) & (along <= n + reach)
        if near.sum() < 4:
            continue
        p = pts[near]
        c = p.mean(0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        v = vt[0] if vt[0] @ u >= 0 else -vt[0]
        ends = np.array([[x1, y1], [x2, y2]]) - c
        out[i] = (c + np.outer(ends @ v, v)).ravel()
    return out


def extend_segments(lines: np.ndarray, length: float) -> np.ndarray:
    """Lengthen each segment by ``length`` px at both ends, along its own direction.

    lines: (N, 4) ``(x1, y1, x2, y2)``. Returns (N, 4) float32. Segments are only detected in the
    sources; extending them lets a structure interrupted by the hole separate the target pixels
    on either side of it (the thesis does not say how lines meet the hole; this is our choice).
    """
    seg = np.asarray(lines, np.float64).reshape(-1, 4)
    d = seg[:, 2:] - seg[:, :2]
    n = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-9)[:, None]
    u = d / n * float(length)
    return np.concatenate([seg[:, :2] - u, seg[:, 2:] + u], axis=1).astype(np.float32)


def scale_lines(lines: np.ndarray, factor: float) -> np.ndarray:
    """Segments of a level ``factor`` times smaller (pixel centres: x_c = (x + 0.5) / f - 0.5).

    lines: (N, 4). Returns (N, 4) float32."""
    seg = np.asarray(lines, np.float64).reshape(-1, 4)
    return ((seg + 0.5) / float(factor) - 0.5).astype(np.float32)


def count_crossings(a: np.ndarray, b: np.ndarray, lines: np.ndarray) -> np.ndarray:
    """N_l of eq. 3.12: how many of ``lines`` the segment a_i-b_j properly crosses.

    a: (T, 2) and b: (K, 2) points ``(y, x)``; lines: (N, 4) ``(x1, y1, x2, y2)``.
    Returns (T, K) int32. Vectorised orientation tests; touching/collinear is not a crossing.
    """
    a = np.asarray(a, np.float64).reshape(-1, 2)
    b = np.asarray(b, np.float64).reshape(-1, 2)
    seg = np.asarray(lines, np.float64).reshape(-1, 4)
    out = np.zeros((a.shape[0], b.shape[0]), np.int32)
    if seg.shape[0] == 0 or a.shape[0] == 0 or b.shape[0] == 0:
        return out
    cx, cy, dx, dy = seg[:, 0], seg[:, 1], seg[:, 2], seg[:, 3]
    ex, ey = dx - cx, dy - cy  # line direction (N,)

    def side_of_line(p: np.ndarray) -> np.ndarray:  # (P, N) sign of cross(D - C, p - C)
        return np.sign(ex * (p[:, 0:1] - cy) - ey * (p[:, 1:2] - cx))

    sa, sb = side_of_line(a), side_of_line(b)  # separable in a and b
    # chunk over a so that the (t, K, N) temporaries stay around 4 M elements
    step = max(1, int(4_000_000 // max(1, b.shape[0] * seg.shape[0])))
    for i0 in range(0, a.shape[0], step):
        aa = a[i0:i0 + step]
        straddle_ab = (sa[i0:i0 + step, None, :] * sb[None, :, :]) < 0  # (t, K, N)
        # sides of C and D with respect to the line through a, b: cross(b - a, C - a)
        vy = b[None, :, 0:1] - aa[:, None, 0:1]  # (t, K, 1)
        vx = b[None, :, 1:2] - aa[:, None, 1:2]
        oc = vx * (cy - aa[:, None, 0:1]) - vy * (cx - aa[:, None, 1:2])
        od = vx * (dy - aa[:, None, 0:1]) - vy * (dx - aa[:, None, 1:2])
        out[i0:i0 + step] = np.count_nonzero(straddle_ab & (oc * od < 0), axis=2)
    return out


def log_density(
    targets: np.ndarray,
    sources: np.ndarray,
    lines: np.ndarray | None,
    width: int,
    height: int,
    n_lines: int | None = None,
) -> np.ndarray:
    """log G(s, t) of eq. 3.12 (unnormalised).

    G = exp(-0.5 ||t - s||^2 / ((w + h) / 2)^2) * exp(-0.5 (N_l(t, s) / sigma_l)^2), with
    sigma_l = 0.05 N_L. targets: (T, 2), sources: (K, 2) ``(y, x)`` at the level of size
    ``width`` x ``height``; lines: (N, 4) at that level (None or empty: no line term); n_lines:
    N_L (default N). Returns (T, K) float64.
    """
    t = np.asarray(targets, np.float64).reshape(-1, 2)
    s = np.asarray(sources, np.float64).reshape(-1, 2)
    scale = ((width + height) / 2.0) ** 2
    d2 = ((t[:, None, :] - s[None, :, :]) ** 2).sum(axis=2)
    logg = -0.5 * d2 / scale
    if lines is not None and len(lines):
        n_total = len(lines) if n_lines is None else int(n_lines)
        sigma_l = 0.05 * max(n_total, 1)
        logg -= 0.5 * (count_crossings(t, s, lines) / sigma_l) ** 2
    return logg


def sample_sources(
    targets: np.ndarray,
    sources: np.ndarray,
    lines: np.ndarray | None,
    width: int,
    height: int,
    rng: np.random.Generator,
    *,
    n_lines: int | None = None,
    uniform: bool = False,
    max_candidates: int = 2048,
) -> np.ndarray:
    """Draw one source per target with p(t <-> s) = G(s, t) / Z_t (eq. 3.12).

    targets: (T, 2), sources: (S, 2) ``(y, x)``; lines as in :func:`log_density`. ``uniform``:
    plain uniform draw over the sources (no G). When S > max_candidates, each chunk of targets
    draws from a fresh uniform subset of ``max_candidates`` sources (sampling-importance
    resampling: an unbiased approximation of eq. 3.12 that bounds memory).
    Returns (T,) int64 indices into ``sources``.
    """
    t = np.asarray(targets).reshape(-1, 2)
    s = np.asarray(sources).reshape(-1, 2)
    if s.shape[0] == 0:
        raise ValueError("no source to sample from")
    if uniform:
        return rng.integers(0, s.shape[0], size=t.shape[0])
    out = np.empty(t.shape[0], np.int64)
    k = min(s.shape[0], max_candidates)
    n_l = 0 if lines is None else len(lines)
    step = max(1, int(2_000_000 // max(1, k * max(n_l, 1))))
    for i0 in range(0, t.shape[0], step):
        tt = t[i0:i0 + step]
        cand = (np.arange(s.shape[0]) if k == s.shape[0]
                else rng.choice(s.shape[0], size=k, replace=False))
        logg = log_density(tt, s[cand], lines, width, height, n_lines)
        p = np.exp(logg - logg.max(axis=1, keepdims=True))  # row max 1: Z_t > 0
        cdf = np.cumsum(p, axis=1)
        u = rng.random(tt.shape[0]) * cdf[:, -1]
        pick = np.minimum((cdf < u[:, None]).sum(axis=1), k - 1)
        out[i0:i0 + step] = cand[pick]
    return out


def transfer_patches(
    image: np.ndarray,
    hole: np.ndarray,
    targets: np.ndarray,
    sources: np.ndarray,
    radius: int,
) -> np.ndarray:
    """Copy the patch around each drawn source onto its target and mean-blend (3.4.3.1).

    image: (H, W, C); hole: (H, W) bool, the only pixels written; targets, sources: (T, 2)
    ``(y, x)`` patch centres, every source patch inside the image. Hole pixels covered by no
    patch keep their value. Returns a new (H, W, C) float32 image.
    """
    img = np.asarray(image, np.float32)
    h, w, c = img.shape
    acc = np.zeros((h, w, c), np.float64)
    cnt = np.zeros((h, w), np.float64)
    t = np.asarray(targets, np.int64).reshape(-1, 2)
    s = np.asarray(sources, np.int64).reshape(-1, 2)
    for dy in range(-radius, radius + 1):  # loop over patch offsets, vectorised over patches
        for dx in range(-radius, radius + 1):
            ty, tx = t[:, 0] + dy, t[:, 1] + dx
            ok = (ty >= 0) & (ty < h) & (tx >= 0) & (tx < w)
            ty, tx = ty[ok], tx[ok]
            ok2 = hole[ty, tx]
            ty, tx = ty[ok2], tx[ok2]
            sy, sx = s[ok, 0][ok2] + dy, s[ok, 1][ok2] + dx
            np.add.at(acc, (ty, tx), img[sy, sx])
            np.add.at(cnt, (ty, tx), 1.0)
    out = img.copy()
    filled = hole & (cnt > 0)
    out[filled] = (acc[filled] / cnt[filled, None]).astype(np.float32)
    return out
