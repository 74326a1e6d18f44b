"""``--source-sun auto``: estimate the capture's sun from its images and proxy shadows.

The thesis (4.5) asks the user to click a shadow caster and its shadow; this module
searches the hemisphere instead for the direction whose proxy shadows best explain the
dark regions of the images.

Criterion. For a few views spread over the capture (``max_views``, default 6), the proxy
points of a regular subsample of pixels (about ``width`` columns, from the cached
:class:`~mvframe_sun_relight.buffers.ViewGeometryBuffer`) and an image cue at those pixels,
block-averaged, are taken once. The cue (``cue``) is by default the shadow detector's
probability that the pixel is sunlit (:mod:`~mvframe_sun_relight.detector`, trained on the
synthetic scenes' true shadow masks); ``cue="luminance"`` is the log luminance, the first
cue, in which albedo texture is as strong as the shadows (the detector's docstring says
what it changed). For a candidate sun direction d
each point gets its predicted direct sunlight ``V(d) * max(0, n . d)``: V in {0, 1} the
sun visibility exactly as in the shadow masks (cast and attached shadows), times the
Lambertian cosine (``lambert=False``: V alone). The score of a view is the correlation,
over the pixels with geometry, between that prediction and the cue, both
**high-passed** (minus their local mean in a Gaussian window of ``sigma`` subsampled
pixels, normalised over the pixels with geometry), each pixel weighted by the proxy's MVS
confidence (``use_confidence``): comparing each pixel with its neighbourhood rather than
with the whole image makes the score insensitive to albedo that varies slowly or per
surface, the detector (trained under random exposure, white balance and gamma) or the
log (a shadow is a ratio) make it insensitive to exposure and to the sun's intensity,
and the correlation is scale-free, so views weigh equally. The score of d is
the mean over views; a prediction that explains nothing scores 0.

``segments > 0`` (not the default) takes the high-pass within each of up to that many
dominant surface orientations of the view's proxy (:func:`orientation_segments`), so
that what differs between surfaces whatever the sun (their albedos, the step at a wall's
foot that a high sun explains through the Lambertian term) stops counting. On 17
reconstructed synthetic scenes it brought the median error from 15.1 to 5.8 degrees, but
on lund it chose a sun 15 degrees high that puts nearly the whole sunlit street in shadow,
and on eight fresh low-quality scenes neither 6 nor 2 orientations beat the default
(docs/benchmarks.md, session 7), so it stays off.

On the exact geometry of the synthetic scenes this finds the sun within about 1 degree;
on a poor MVS proxy (holes, floating fragments) the predicted shadows themselves are
wrong and the error grows (docs: the measured figures).

Search. A Fibonacci grid of ``coarse`` directions over the hemisphere above
``min_elevation`` (about 9 degrees apart for 160), then a pattern search in
(azimuth, elevation) from the best ``starts`` of them, with steps halving from 4 to 0.25
degrees. Shadow rays only: a few tens of thousands per evaluation, a few hundred
evaluations, seconds per scene.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mvframe import InputError, RunContext, Scene, View, imageio

from .buffers import (
    DEFAULT_OFFSET,
    ViewGeometryBuffer,
    _dot3,
    _require_proxy,
    cast_shadows,
)
from .sun import az_el_from_direction, direction_from_az_el, sun_frame


@dataclass
class SunEstimate:
    """Result of :func:`estimate_source_sun`: ``direction`` unit (3,) towards the sun,
    its azimuth and elevation in the scene's sun frame (degrees), the score (mean
    high-passed correlation, in [-1, 1]), the number of directions evaluated, the seconds
    taken and the view ids used."""

    direction: np.ndarray
    azimuth_deg: float
    elevation_deg: float
    score: float
    evaluations: int
    seconds: float
    views: tuple[str, ...] = field(default_factory=tuple)


@dataclass
class _Samples:
    points: np.ndarray  # (N, 3) float32, valid pixels only
    normals: np.ndarray  # (N, 3)
    grid: tuple[int, int]  # (rows, cols)
    index: np.ndarray  # (N,) flat index of each valid sample in the grid
    lum_hp: np.ndarray  # (N,) high-passed log luminance, zero weighted mean
    lum_norm: float
    weight: np.ndarray  # (N,) float64 sample weights (MVS confidence), sum 1
    segments: np.ndarray  # (rows, cols) orientation labels, -1 none
    parts: list  # _segment_parts(segments, sigma), kept for every candidate sun


def _blur(a: np.ndarray, sigma: float) -> np.ndarray:
    import cv2

    k = int(2 * math.ceil(3 * sigma) + 1)
    return cv2.GaussianBlur(a.astype(np.float32), (k, k), sigma,
                            borderType=cv2.BORDER_REFLECT)


def _segment_parts(segments: np.ndarray, sigma: float
                   ) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Each segment's mask and its blurred mask (the local mean's normaliser; None without
    a window): what :func:`_highpass` needs of the segments, the same for every call."""
    parts = []
    for label in np.unique(segments[segments >= 0]):
        m = segments == label
        parts.append((m, np.maximum(_blur(m.astype(np.float32), sigma), 1e-6)
                      if sigma > 0 else None))
    return parts


def _highpass(values: np.ndarray, segments: np.ndarray, sigma: float,
              parts: list[tuple[np.ndarray, np.ndarray | None]] | None = None) -> np.ndarray:
    """``values - local mean`` within each segment (both (rows, cols); ``segments`` int,
    -1 = no segment); 0 outside every segment. The local mean of a pixel is taken over
    the pixels of its own segment only. ``parts``: :func:`_segment_parts` of the segments,
    when the caller keeps them (the search high-passes hundreds of predictions per view)."""
    out = np.zeros(values.shape, np.float64)
    for m, w in parts if parts is not None else _segment_parts(segments, sigma):
        if w is None:
            out[m] = values[m] - values[m].mean()
        else:
            out[m] = (values - _blur(np.where(m, values, 0.0), sigma) / w)[m]
    return out


def orientation_segments(normals: np.ndarray, valid: np.ndarray, k: int = 6,
                         max_angle: float = 25.0, iterations: int = 10,
                         min_fraction: float = 0.02) -> np.ndarray:
    """Label each valid pixel (normals (rows, cols, 3)) with one of at most ``k`` dominant
    surface orientations (spherical k-means from a deterministic farthest-point start;
    clusters under ``min_fraction`` of the pixels dropped, clusters within ``max_angle``
    of a larger one merged into it), -1 where the normal is more than ``max_angle``
    degrees from every orientation (noisy or curved proxy) or there is no geometry.
    ``k <= 0``: one segment for every valid pixel."""
    seg = np.full(valid.shape, -1, np.int32)
    n = normals[valid].astype(np.float64)
    if k <= 0 or len(n) == 0:
        seg[valid] = 0
        return seg
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    mean = n.mean(0)
    centres = [n[int(np.argmax(n @ (mean / max(np.linalg.norm(mean), 1e-12))))]]
    for _ in range(1, min(k, len(n))):
        near = np.max(n @ np.array(centres).T, axis=1)
        centres.append(n[int(np.argmin(near))])
    c = np.array(centres)
    for _ in range(iterations):
        lab = np.argmax(n @ c.T, axis=1)
        for j in range(len(c)):
            if np.any(lab == j):
                s = n[lab == j].sum(0)
                c[j] = s / max(np.linalg.norm(s), 1e-12)
    # dominant orientations only: clusters of under ``min_fraction`` of the pixels (the
    # farthest-point start picks outliers) go, and orientations closer than max_angle are
    # one (k is an upper bound: a street has the ground and one or two wall directions,
    # and a surface split in two by its normals' noise would have its high-pass taken
    # over two interleaved halves)
    lab = np.argmax(n @ c.T, axis=1)
    sizes = np.bincount(lab, minlength=len(c))
    kept: list[np.ndarray] = []
    for j in np.argsort(-sizes):
        if sizes[j] >= max(1.0, min_fraction * len(n)) and all(
                float(c[j] @ q) < math.cos(math.radians(max_angle)) for q in kept):
            kept.append(c[j])
    c = np.array(kept)
    cos = n @ c.T
    lab = np.argmax(cos, axis=1)
    lab[cos[np.arange(len(n)), lab] < math.cos(math.radians(max_angle))] = -1
    seg[valid] = lab
    return seg


def _cue(view: View, rows: int, cols: int, s: int, valid: np.ndarray, detector) -> np.ndarray:
    """The image cue (rows, cols) that a candidate sun's prediction is correlated with:
    the block-averaged log luminance, or with ``detector`` its probability that the pixel
    is sunlit (detector.py), both at the s x s blocks of the subsampled grid."""
    import cv2

    img = view.image()
    if detector is None:
        lum = imageio.luminance(img[: rows * s, : cols * s]).reshape(rows, s, cols, s)
        lum = lum.mean(axis=(1, 3))
        floor = max(float(np.percentile(lum[valid], 1)) * 0.5, 1e-6)
        return np.log(np.maximum(lum, floor))
    from .detector import lit_probability

    h, w = img.shape[:2]
    p = lit_probability(detector, img)
    if p.shape != (h, w):
        p = cv2.resize(p, (w, h), interpolation=cv2.INTER_LINEAR)
    return p[: rows * s, : cols * s].reshape(rows, s, cols, s).mean(axis=(1, 3))


def _samples(scene: Scene, view: View, ctx: RunContext, width: int, sigma: float,
             use_confidence: bool = True, segments: int = 0,
             segment_angle: float = 25.0, detector=None) -> _Samples | None:
    g = ctx.buffers().get(ViewGeometryBuffer, scene, view).data
    h, w = g.shape[:2]
    s = max(1, w // max(width, 1))
    rows, cols = h // s, w // s
    if rows < 2 or cols < 2:
        return None
    sub = g[s // 2: rows * s: s, s // 2: cols * s: s][:rows, :cols]
    valid = sub[..., 8] > 0
    if valid.sum() < 16:
        return None
    seg = orientation_segments(sub[..., 3:6], valid, segments, segment_angle)
    parts = _segment_parts(seg, sigma)
    hp = _highpass(_cue(view, rows, cols, s, valid, detector), seg, sigma, parts)
    idx = np.flatnonzero(valid.reshape(-1))
    flat = sub.reshape(-1, sub.shape[-1])[idx]
    wt = np.clip(flat[:, 7].astype(np.float64), 0, None) if use_confidence else \
        np.ones(len(idx))
    wt = wt * (seg.reshape(-1)[idx] >= 0)  # shadow rays still start from every point
    if wt.sum() <= 0:
        return None
    wt /= wt.sum()
    lh = hp.reshape(-1)[idx].astype(np.float64)
    lh = lh - float(np.sum(wt * lh))
    norm = math.sqrt(float(np.sum(wt * lh * lh)))
    if norm <= 1e-9:
        return None
    return _Samples(points=np.ascontiguousarray(flat[:, 0:3]),
                    normals=np.ascontiguousarray(flat[:, 3:6]), grid=(rows, cols), index=idx,
                    lum_hp=lh, lum_norm=norm, weight=wt, segments=seg, parts=parts)


def _score_view(scene: Scene, smp: _Samples, sun: np.ndarray, offset: float,
                sigma: float, lambert: bool = False) -> float:
    lit = cast_shadows(scene.proxy, smp.points, smp.normals,
                       np.ones(len(smp.points), dtype=bool), sun, offset)
    rows, cols = smp.grid
    v = np.zeros(rows * cols, dtype=np.float32)
    if lambert:
        v[smp.index] = lit * np.clip(_dot3(smp.normals, sun), 0, 1)
    else:
        v[smp.index] = lit
    hp = _highpass(v.reshape(rows, cols), smp.segments, sigma, smp.parts).reshape(-1)
    f = hp[smp.index].astype(np.float64)
    w = smp.weight
    f -= float(np.sum(w * f))
    n = math.sqrt(float(np.sum(w * f * f)))
    if n <= 1e-9:
        return 0.0
    return float(np.sum(w * f * smp.lum_hp)) / (n * smp.lum_norm)


def fibonacci_hemisphere(n: int, min_elevation_deg: float = 3.0) -> np.ndarray:
    """About ``n`` (azimuth, elevation) pairs in degrees (K, 2), evenly spread over the
    part of the hemisphere above ``min_elevation_deg``."""
    z0 = math.sin(math.radians(min_elevation_deg))
    k = np.arange(n) + 0.5
    z = z0 + (1 - z0) * k / n
    az = np.degrees(k * math.pi * (3 - math.sqrt(5))) % 360.0
    return np.stack([az, np.degrees(np.arcsin(z))], axis=1)


def pick_views(scene: Scene, max_views: int) -> list[View]:
    """``max_views`` views spread evenly over the scene's view order."""
    views = list(scene.views)
    if len(views) <= max_views:
        return views
    idx = np.unique(np.round(np.linspace(0, len(views) - 1, max_views)).astype(int))
    return [views[i] for i in idx]


def estimate_source_sun(scene: Scene, ctx: RunContext, *, views: list[View] | None = None,
                        max_views: int = 6, width: int = 96, sigma: float = 4.0,
                        coarse: int = 160, starts: int = 3, min_elevation: float = 3.0,
                        offset: float = DEFAULT_OFFSET, lambert: bool = True,
                        use_confidence: bool = True, segments: int = 0,
                        segment_angle: float = 25.0, cue: str = "detector",
                        detector_weights: str | Path | None = None) -> SunEstimate:
    """Estimate the source sun of ``scene`` (criterion and search in the module docstring).

    ``width``: subsampled columns per view; ``sigma``: high-pass window in subsampled
    pixels (0: no high-pass, plain correlation); ``segments``, ``segment_angle``: the
    surface orientations the high-pass keeps to (:func:`orientation_segments`; 0: none);
    ``offset``: shadow-ray offset relative to the scene extent; ``cue``: ``detector``
    (the shadow detector's lit probability, weights ``detector_weights``, default the
    shipped file) or ``luminance`` (log luminance). InputError when no view has enough
    geometry and contrast, or the detector's weights are missing or damaged."""
    t0 = time.perf_counter()
    _require_proxy(scene)
    if cue not in ("detector", "luminance"):
        raise ValueError(f"cue: detector or luminance, got {cue!r}")
    detector = None
    if cue == "detector":
        from .detector import SHIPPED_DETECTOR, load_detector  # torch: on use

        detector = load_detector(detector_weights or SHIPPED_DETECTOR)[0]
    frame = sun_frame(scene)
    views = views if views is not None else pick_views(scene, max_views)
    smps = [(v.id, s) for v in views
            if (s := _samples(scene, v, ctx, width, sigma, use_confidence, segments,
                              segment_angle, detector))]
    if not smps:
        raise InputError("--source-sun auto: no view shows enough proxy geometry and "
                         "contrast to estimate the sun; give --source-sun AZ,EL or "
                         "--source-from-shadow")
    off = offset * max(scene.extent(), 1e-12)
    memo: dict[tuple[float, float], float] = {}

    def score(az: float, el: float) -> float:
        el = min(max(el, min_elevation), 90.0)
        key = (round(az % 360.0, 6), round(el, 6))
        if key not in memo:
            d = direction_from_az_el(frame, *key)
            memo[key] = float(np.mean([_score_view(scene, s, d, off, sigma, lambert)
                                       for _, s in smps]))
        return memo[key]

    grid = fibonacci_hemisphere(coarse, min_elevation)
    scores = np.array([score(a, e) for a, e in grid])
    best = (float(grid[int(np.argmax(scores))][0]), float(grid[int(np.argmax(scores))][1]),
            float(scores.max()))
    for i in np.argsort(-scores)[:starts]:
        az, el = float(grid[i][0]), float(grid[i][1])
        cur = score(az, el)
        step = 4.0
        while step >= 0.25:
            moved = False
            daz = step / max(math.cos(math.radians(el)), 0.05)
            for da, de in ((daz, 0), (-daz, 0), (0, step), (0, -step),
                           (daz, step), (-daz, step), (daz, -step), (-daz, -step)):
                a2, e2 = (az + da) % 360.0, min(max(el + de, min_elevation), 90.0)
                sc = score(a2, e2)
                if sc > cur + 1e-9:
                    az, el, cur, moved = a2, e2, sc, True
                    break
            if not moved:
                step /= 2
        if cur > best[2]:
            best = (az, el, cur)
    d = direction_from_az_el(frame, best[0], best[1])
    az, el = az_el_from_direction(frame, d)
    return SunEstimate(direction=d, azimuth_deg=az, elevation_deg=el, score=best[2],
                       evaluations=len(memo), seconds=time.perf_counter() - t0,
                       views=tuple(i for i, _ in smps))
