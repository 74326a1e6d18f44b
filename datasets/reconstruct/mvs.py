"""Multi-view stereo in torch (CPU): neighbour selection, coarse-to-fine plane-sweep stereo
with windowed zero-normalised cross-correlation (ZNCC), per-pixel confidence.

The pipeline uses :func:`select_neighbours` and the image helpers from here; its depth maps
come from :mod:`.patchmatch` (slanted planes), which replaced :func:`plane_sweep_depth`
(fronto-parallel; kept as a reference implementation).

The stages, in the order the data flows:

1. :func:`select_neighbours` ranks the other views of a reference view by the triangulation
   angles they make at what the reference sees (sparse points or a grid of its pixels at
   a typical depth; prefer 5-30 degrees), their viewing direction and how much of it they
   see.
2. :func:`plane_sweep_depth` sweeps fronto-parallel planes, uniform in inverse depth, at the
   coarsest level of an image pyramid; each finer level searches a narrow band of inverse
   depths around the upsampled estimate of the level below (per-pixel hypotheses). The cost
   of a hypothesis is ``1 - ZNCC`` over a square window between the reference and each warped
   source, aggregated over sources as the mean of the best half (occlusion robust, as in
   COLMAP's view selection). The winner is refined to sub-sample precision by a parabola.
3. Confidence (thesis 4.3.2.2: the MVS "uncertainty of reconstruction"): the aggregated
   ZNCC of the winner times its distinctiveness against the best hypothesis outside the
   winner's basin; textureless windows (low variance) get no depth at all, which is where
   a real MVS leaves holes.

Pixel convention as :mod:`mvframe.core.geometry` (centres at integer + 0.5); grid_sample with
``align_corners=False`` uses the same convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from mvframe import Camera, imageio


@dataclass(frozen=True)
class StereoSettings:
    """Knobs of :func:`plane_sweep_depth` (set by the quality preset)."""

    planes: int = 96
    """Least inverse-depth planes of the sweep at the coarsest level (more when the
    epipolar lines are longer: about one pixel apart, up to ``max_planes``)."""
    max_planes: int = 384
    top_k: int = 2
    """Sources whose costs are averaged per hypothesis (the best ones: occlusion robust)."""
    refine_samples: int = 9
    """Hypotheses per pixel at each finer level."""
    levels: int = 3
    """Pyramid levels (the coarsest is 2**(levels-1) times smaller)."""
    window: int = 7
    """ZNCC window side in pixels (odd)."""
    min_ncc: float = 0.5
    """Pixels whose aggregated ZNCC is below this get no depth."""
    min_texture: float = 0.006
    """Minimum standard deviation of the reference window (sRGB grey in [0, 1])."""


# -- neighbour selection -----------------------------------------------------------------------
SCALE_SIGMA = float(np.log(1.5))
"""Neighbour selection: Gaussian in the log of the depth ratio source / reference of the
sample points (a source 1.5x nearer or farther scores exp(-1/2) of one at the same depth)."""


HINT_FACTORS = (0.2, 0.4, 0.8, 1.6)
"""Neighbour selection without sparse points: depths of the sample points, as multiples of
the view's typical depth (the near ground and the far facades both need sources)."""


def select_neighbours(cameras: list[Camera], depth_hint: np.ndarray, count: int,
                      min_angle: float = 1.0, best_angle: float = 12.0,
                      points: np.ndarray | None = None,
                      scale_sigma: float = SCALE_SIGMA,
                      per_point: int = 3) -> list[list[int]]:
    """For each camera the indices of its ``count`` best source views.

    The score of source j for reference i is taken at sample points of what view i sees,
    spread over its image: one per cell of an 8 x 6 grid, at the depth of the sparse points
    ``points`` (P, 3) that project into the cell (:func:`_cell_samples`), else a 5 x 5 grid
    of its pixels, each at ``HINT_FACTORS`` times ``depth_hint[i]`` (a typical scene depth
    per view). A point counts when view j sees it (in front, inside the
    image) with a Gaussian of its triangulation angle (peak at ``best_angle`` degrees, sigma
    6 below and 18 above, zero under ``min_angle``), weighted by the cosine between the
    viewing directions (zero beyond 75 degrees). Sampling the whole view, not only
    its centre, matters for a camera walking forward: there the centre has no parallax, but
    the facades and the ground at the sides do, seen best from the views behind.

    A Gaussian in the log of the depth ratio (source / reference, sigma ``scale_sigma``)
    multiplies the score of each point: a source that sees the point much nearer or farther
    sees its window at another scale, and ZNCC decorrelates.

    The sources are chosen greedily for coverage, not by their mean score alone: each next
    source is the one that most raises, summed over the points, the sum of each point's
    ``per_point`` best scores among the chosen. A forward walk needs this: the near ground
    and facades at the image borders are seen at a similar scale only by the previous view
    or two, the far street in the middle has parallax only from views farther away, and
    a ranking by the mean picks only the latter.
    """
    n = len(cameras)
    c = np.array([cam.center for cam in cameras])
    f = np.array([cam.forward for cam in cameras])
    out: list[list[int]] = []
    for i in range(n):
        cam = cameras[i]
        P = None
        if points is not None and len(points) >= 20:
            P = _cell_samples(cam, points)
        if P is None:  # depth unknown: a grid of pixels, each at a spread of depths
            u = (np.linspace(0.1, 0.9, 5) * cam.width)
            v = (np.linspace(0.1, 0.9, 5) * cam.height)
            uv = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
            uv = np.tile(uv, (len(HINT_FACTORS), 1))
            z = np.repeat(np.asarray(HINT_FACTORS) * float(depth_hint[i]), 25)
            P = cam.unproject(uv, z)
        a = P - c[i]
        a /= np.linalg.norm(a, axis=1, keepdims=True) + 1e-12
        z_ref = cam.project(P)[1]
        G = np.zeros((n, len(P)))
        for j in range(n):
            if j == i:
                continue
            cosf = float(f[i] @ f[j])
            if cosf < np.cos(np.radians(75)):
                continue
            uvj, zj = cameras[j].project(P)
            vis = (zj > 0) & cameras[j].in_image(uvj)
            if not vis.any():
                continue
            b = P - c[j]
            b /= np.linalg.norm(b, axis=1, keepdims=True) + 1e-12
            ang = np.degrees(np.arccos(np.clip((a * b).sum(1), -1, 1)))
            sigma = np.where(ang < best_angle, 6.0, 18.0)
            g = np.exp(-((ang - best_angle) ** 2) / (2 * sigma**2))
            # resolution: a source that sees the point much nearer or farther sees its
            # window at another scale (sampled sparsely: aliased), and ZNCC decorrelates
            ratio = np.log(np.maximum(zj, 1e-9) / np.maximum(z_ref, 1e-9))
            g = g * np.exp(-(ratio**2) / (2 * scale_sigma**2))
            G[j] = np.where((ang >= min_angle) & vis, g, 0.0) * (0.5 + 0.5 * cosf)
        order = _greedy_cover(G, count, per_point)
        if not order:  # degenerate layouts: fall back to the nearest centres
            d = np.linalg.norm(c - c[i], axis=1)
            d[i] = np.inf
            order = list(np.argsort(d)[: min(count, n - 1)])
        out.append([int(j) for j in order])
    return out


def _cell_samples(cam: Camera, points: np.ndarray, cells: tuple[int, int] = (8, 6),
                  quantile: float = 30.0) -> np.ndarray | None:
    """Sample points spread over the image of ``cam``: one per cell of a ``cells`` grid that
    sparse points project into, at the cell centre's pixel and the ``quantile`` percentile
    of those points' depths (low: points seen through the cell but hidden behind its
    surface are farther). ``None`` when fewer than a quarter of the cells have points."""
    uv, z = cam.project(points)
    ok = (z > 0) & cam.in_image(uv)
    if ok.sum() < 20:
        return None
    uv, z = uv[ok], z[ok]
    cw, ch = cells
    cx = np.clip((uv[:, 0] / cam.width * cw).astype(np.int64), 0, cw - 1)
    cy = np.clip((uv[:, 1] / cam.height * ch).astype(np.int64), 0, ch - 1)
    cell = cy * cw + cx
    pix, dep = [], []
    for k in np.unique(cell):
        pix.append(((k % cw + 0.5) * cam.width / cw, (k // cw + 0.5) * cam.height / ch))
        dep.append(np.percentile(z[cell == k], quantile))
    if len(pix) < cw * ch / 4:
        return None
    return cam.unproject(np.array(pix), np.array(dep))


def _greedy_cover(G: np.ndarray, count: int, per_point: int) -> list[int]:
    """Up to ``count`` rows of the score matrix ``G`` (sources, points), each next one the
    row that most raises the sum over the points of each point's ``per_point`` best chosen
    scores (ties, such as rows that raise nothing once every point has its best scores, go
    to the larger total score); rows that score nowhere are never chosen."""
    chosen: list[int] = []
    best = np.zeros((per_point, G.shape[1]))  # per point, its best chosen scores (descending)
    free = G.any(axis=1)
    for _ in range(min(count, int(free.sum()))):
        # the gain of adding row j: it replaces each point's weakest kept score if higher
        gain = np.maximum(G - best[-1], 0).sum(axis=1) + 1e-9 * G.sum(axis=1)
        gain[~free] = -1.0
        j = int(np.argmax(gain))
        if gain[j] <= 0:
            break
        chosen.append(j)
        free[j] = False
        best = -np.sort(-np.vstack([best, G[j]]), axis=0)[:per_point]
    return chosen


# -- image helpers --------------------------------------------------------------------------------
def grey_for_matching(image: np.ndarray) -> np.ndarray:
    """Linear RGB (H, W, 3) to the sRGB-encoded luminance (H, W) float32 that ZNCC compares
    (perceptual encoding keeps dark texture)."""
    return imageio.linear_to_srgb(imageio.luminance(image))


def resize(image: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Area-average resize of (C, H, W) to (C, height, width) (bilinear when enlarging)."""
    if image.shape[-2:] == (height, width):
        return image
    mode = "area" if height <= image.shape[-2] else "bilinear"
    kw = {} if mode == "area" else {"align_corners": False}
    return F.interpolate(image[None], size=(height, width), mode=mode, **kw)[0]


def _box(x: torch.Tensor, w: int) -> torch.Tensor:
    """Mean over a w x w window, (B, 1, H, W) -> (B, 1, H, W), edges by replication.

    Summed-area table in float64 (float32 sums lose the variance of a window to
    cancellation at 640 x 480); O(1) per pixel whatever the window.
    """
    p = w // 2
    c = F.pad(x, (p + 1, p, p + 1, p), mode="replicate").double().cumsum(-1).cumsum(-2)
    s = c[..., w:, w:] - c[..., :-w, w:] - c[..., w:, :-w] + c[..., :-w, :-w]
    return (s / (w * w)).float()


# -- the sweep -----------------------------------------------------------------------------------
class _Pair:
    """The per-level warp of one source into the reference: ``p = A r d + b``."""

    def __init__(self, ref: Camera, src: Camera, src_img: torch.Tensor, rays: torch.Tensor):
        R_rel = src.R @ ref.R.T
        t_rel = src.t - R_rel @ ref.t
        A = torch.from_numpy(src.K @ R_rel).float()
        self.Ar = A @ rays  # (3, HW)
        self.b = torch.from_numpy(src.K @ t_rel).float()[:, None]
        self.img = src_img[None, None]  # (1, 1, Hs, Ws)
        self.w, self.h = src.width, src.height
        self.cam = src


def _warp_stack(pairs: list[_Pair], depth: torch.Tensor, h: int, w: int):
    """Sources warped into the reference at per-pixel depths (H, W): returns (S, 1, H, W)
    images and (S, 1, H, W) validity (in front of the source and inside its image)."""
    d = depth.reshape(1, -1)
    outs, valids = [], []
    for pr in pairs:
        p = pr.Ar * d + pr.b
        z = p[2]
        zs = torch.where(z > 1e-9, z, torch.full_like(z, 1e-9))
        u, v = p[0] / zs, p[1] / zs
        gx = (2 * u / pr.w - 1).reshape(1, h, w, 1)
        gy = (2 * v / pr.h - 1).reshape(1, h, w, 1)
        grid = torch.cat([gx, gy], dim=-1)
        outs.append(F.grid_sample(pr.img, grid, mode="bilinear", padding_mode="border",
                                  align_corners=False))
        ok = (z > 1e-9) & (u >= 0) & (u < pr.w) & (v >= 0) & (v < pr.h)
        valids.append(ok.reshape(1, 1, h, w).float())
    return torch.cat(outs), torch.cat(valids)


def sweep_planes(ref: Camera, sources: list[Camera], inv_lo: float, inv_hi: float,
                 least: int, most: int, px: float = 1.0) -> int:
    """Planes for a sweep from ``inv_lo`` to ``inv_hi`` (inverse depth) such that
    consecutive planes move a reference pixel by about ``px`` pixels in the source that moves
    it most (measured on a 5 x 5 grid of pixels, over the part of the epipolar segment inside
    the source image), clipped to ``[least, most]``."""
    u = (np.linspace(0.1, 0.9, 5) * ref.width)
    v = (np.linspace(0.1, 0.9, 5) * ref.height)
    uv = np.stack(np.meshgrid(u, v), -1).reshape(-1, 2)
    inv = np.linspace(inv_lo, inv_hi, 128)
    longest = 0.0
    for src in sources:
        X = ref.unproject(np.repeat(uv[None], len(inv), 0),
                          np.repeat(1.0 / inv[:, None], len(uv), 1))  # (128, 25, 3)
        p, z = src.project(X)
        ok = (z > 0) & src.in_image(p)
        seg = np.linalg.norm(np.diff(p, axis=0), axis=-1)
        both = ok[1:] & ok[:-1]
        longest = max(longest, float(np.where(both, seg, 0).sum(0).max()))
    return int(np.clip(np.ceil(longest / px), least, most))


class _RefStats:
    """Windowed statistics of the reference image at one level."""

    def __init__(self, ref: torch.Tensor, window: int):
        I = ref[None, None]  # noqa: N806
        self.I = I
        self.mu = _box(I, window)
        self.var = (_box(I * I, window) - self.mu**2).clamp_min(0)
        self.window = window


def _cost(stats: _RefStats, warped: torch.Tensor, valid: torch.Tensor,
          top: int) -> torch.Tensor:
    """Aggregated cost (H, W): mean of the ``top`` lowest ``1 - ZNCC`` over the sources that
    see the window (2 where none does)."""
    w = stats.window
    J = warped  # noqa: N806
    muJ = _box(J, w)  # noqa: N806
    varJ = (_box(J * J, w) - muJ**2).clamp_min(0)  # noqa: N806
    cov = _box(stats.I * J, w) - stats.mu * muJ
    ncc = cov / torch.sqrt(stats.var * varJ + 1e-10)
    frac = _box(valid, w)
    ncc = torch.where((frac > 0.75) & (varJ > 1e-7), ncc, torch.full_like(ncc, -1.0))
    cost = (1 - ncc.clamp(-1, 1))[:, 0]  # (S, H, W); 2 where a source cannot tell
    if cost.shape[0] > top:
        cost = torch.topk(cost, top, dim=0, largest=False).values
    seen = (cost < 2).float()
    n = seen.sum(0)
    return torch.where(n > 0, (cost * seen).sum(0) / n.clamp_min(1), torch.full_like(n, 2.0))


def _parabola(c_m: torch.Tensor, c_0: torch.Tensor, c_p: torch.Tensor) -> torch.Tensor:
    """Sub-sample offset in [-0.5, 0.5] of a parabola's minimum through three costs."""
    den = c_m - 2 * c_0 + c_p
    off = 0.5 * (c_m - c_p) / torch.where(den.abs() > 1e-9, den, torch.ones_like(den))
    return torch.where(den > 1e-9, off.clamp(-0.5, 0.5), torch.zeros_like(off))


def plane_sweep_depth(ref_cam: Camera, ref_grey: np.ndarray, src_cams: list[Camera],
                      src_greys: list[np.ndarray], depth_range: tuple[float, float],
                      settings: StereoSettings) -> dict[str, np.ndarray]:
    """Depth and confidence of the reference view at the size of ``ref_cam``.

    ``ref_grey`` (H, W) and ``src_greys`` [(Hs, Ws)] are matching images (see
    :func:`grey_for_matching`) at the sizes of their cameras; ``depth_range`` (near, far) in
    camera z. Returns ``depth`` (H, W) float32 (0 where none), ``confidence`` (H, W) float32 in
    [0, 1], ``ncc`` (H, W) float32 (aggregated ZNCC of the winner).
    """
    near, far = depth_range
    inv_lo, inv_hi = 1.0 / far, 1.0 / near
    top = max(1, min(settings.top_k, len(src_cams)))
    H, W = ref_cam.height, ref_cam.width  # noqa: N806
    ref_t = torch.from_numpy(ref_grey).float()[None]
    src_t = [torch.from_numpy(g).float()[None] for g in src_greys]
    inv = None
    step = 0.0
    second = None
    for level in range(settings.levels - 1, -1, -1):
        s = 0.5**level
        cam = ref_cam.scaled(s) if level else ref_cam
        h, w = cam.height, cam.width
        rays = torch.from_numpy(
            np.linalg.inv(cam.K) @ np.stack([
                (np.arange(w)[None, :] + 0.5).repeat(h, 0).ravel(),
                (np.arange(h)[:, None] + 0.5).repeat(w, 1).ravel(),
                np.ones(h * w)])).float()
        pairs = []
        for sc, st in zip(src_cams, src_t, strict=True):
            scam = sc.scaled(s) if level else sc
            pairs.append(_Pair(cam, scam, resize(st, scam.height, scam.width)[0], rays))
        stats = _RefStats(resize(ref_t, h, w)[0], settings.window)
        if inv is None:  # coarsest level: full sweep, about a pixel apart along epipolars
            planes = sweep_planes(cam, [p.cam for p in pairs], inv_lo, inv_hi,
                                  settings.planes, settings.max_planes)
            step = (inv_hi - inv_lo) / max(1, planes - 1)
            hyps = [torch.full((h, w), inv_lo + k * step) for k in range(planes)]
        else:
            inv = F.interpolate(inv[None, None], size=(h, w), mode="nearest")[0, 0]
            step = step * 4.0 / (settings.refine_samples - 1)  # band: +-2 steps below
            k0 = (settings.refine_samples - 1) / 2
            hyps = [inv + (k - k0) * step for k in range(settings.refine_samples)]
        costs = []
        for hinv in hyps:
            d = 1.0 / hinv.clamp_min(1e-12)
            warped, valid = _warp_stack(pairs, d, h, w)
            costs.append(_cost(stats, warped, valid, top))
        C = torch.stack(costs)  # noqa: N806  (K, h, w)
        best = C.argmin(0)
        kmax = C.shape[0] - 1
        bm, bp = (best - 1).clamp(0, kmax), (best + 1).clamp(0, kmax)
        c0 = C.gather(0, best[None])[0]
        off = _parabola(C.gather(0, bm[None])[0], c0, C.gather(0, bp[None])[0])
        off = torch.where((best > 0) & (best < kmax), off, torch.zeros_like(off))
        H_ = torch.stack(hyps)
        inv = H_.gather(0, best[None])[0] + off * step
        if second is None:
            # distinctiveness: the best cost outside the winner's basin (+-2 planes)
            idx = torch.arange(C.shape[0])[:, None, None]
            far_mask = (idx - best[None]).abs() > 2
            second = torch.where(far_mask, C, torch.full_like(C, 2.0)).min(0).values
        else:
            second = F.interpolate(second[None, None], size=(h, w), mode="nearest")[0, 0]
        final_cost = c0
        del C, H_, hyps, costs
    assert inv is not None and second is not None
    ncc = 1 - final_cost
    tex = torch.sqrt(stats.var[0, 0])
    inv = inv.clamp(inv_lo, inv_hi)
    depth = 1.0 / inv
    distinct = ((second - final_cost) / 0.3).clamp(0, 1)
    conf = (ncc.clamp(0, 1) * (0.5 + 0.5 * distinct)).clamp(0, 1)
    ok = (ncc >= settings.min_ncc) & (tex >= settings.min_texture)
    depth = torch.where(ok, depth, torch.zeros_like(depth))
    conf = torch.where(ok, conf, torch.zeros_like(conf))
    assert depth.shape == (H, W)
    return {"depth": depth.numpy().astype(np.float32),
            "confidence": conf.numpy().astype(np.float32),
            "ncc": ncc.numpy().astype(np.float32)}
