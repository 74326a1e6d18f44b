"""Filling target pixels from other views through the cleaned proxy (thesis 3.4.4, the
propagation of structures seen in other views).

A target pixel whose point on the cleaned proxy (the proxy without the removed objects)
is seen by another view, unoccluded and outside that view's own target, takes that view's
colour: the background is known there, nothing needs synthesising. It works for every
surface the proxy has, planar or not (bushes, poles, kerbs), and it is consistent between
views by construction. The source is the nearest view (camera centres) that sees the
point and whose colour agrees with the other views that see it (:func:`agreeing`: a
trunk the proxy lacks, in front of the surface in one view, is outvoted); what no view
sees is left to the rectified-plane inpainting.

Beyond the thesis, :func:`consensus_fill` lends through the plane where the proxy has no
surface, and lets the sources' agreement, not the proxy, say whether they see the point.
On the synthetic streets MVS fails first on the dark, noisy ground, and the cleaned proxy
has surface behind few of a removed car's pixels (16 % on street24_rec); the rest can only
go through the pixel's assigned plane, whose depth is a few per cent off, and through
sources whose proxy has no surface there either, which :func:`visible` never counts as
seeing. Given the truth's depth, the fill would gain 0.6-1.0 dB (docs/benchmarks.md,
issue 6, session 31). So each target pixel's point, at the cleaned proxy's depth or else
its plane's, is looked up in the nearest sources that do not hide it behind their own
proxy; where they agree (images smoothed against the render noise, their disagreement
averaged over a window of target pixels) it takes their mean colour, which averages their
noise too. Searching depths around that point for the best agreement was tried and dropped:
on these renders the best-agreeing depth was further from the truth than the plane's.

A real capture's views are exposed one by one, so what a view lends is brought to the
edited view's exposure and white balance (:func:`exposure_gains`, :meth:`Source.sample`),
and the rectified planes, which piece together several views, sample them at one
exposure, the cluster's (:func:`view_exposures`, :func:`at_gain`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

import mvframe

#: relative depth tolerance of the visibility test (as the proxy cleaning's)
REL_TOL = 0.02
#: nearest sources seeing a point whose colours are compared (3 or more needed)
CONSENSUS = 5
#: most a lent colour may differ from the sources' median (mean over channels, sRGB)
COLOUR_TOL = 0.1

# -- the sources' consensus (consensus_fill) --
#: the nearest sources (camera centres) a point is looked up in
CONSENSUS_SOURCES = 6
#: Gaussian smoothing of the images before they are compared, pixels
CONSENSUS_SIGMA = 1.0
#: side of the square window of target pixels the sources' disagreement is averaged over
CONSENSUS_WINDOW = 7
#: the most the sources may disagree (the window's mean absolute deviation from their
#: mean, sRGB) for them to lend
CONSENSUS_TOL = 0.04
#: a source pixel whose proxy lies nearer than the point by this share of its depth hides it
HIDE_TOL = 0.03

# -- the sources' exposure (exposure_gains) --
#: how far around the target the view's own pixels measure each source's exposure, pixels
GAIN_RING = 40
#: the fewest surface pixels a source must share with that ring for its gain to be measured
GAIN_MIN_PIXELS = 200
#: linear values outside [GAIN_DARK, GAIN_BRIGHT] (noise, clipping) do not count
GAIN_DARK, GAIN_BRIGHT = 0.01, 0.95
#: the most a source's gain may differ from 1 (either way)
GAIN_MAX = 4.0
#: about how many of each view's pixels :func:`view_exposures` samples (on a regular grid)
EXPOSURE_SAMPLES = 12_000
#: a view whose exposure is within this factor of the common one in every channel is
#: taken to have it (1): views rendered alike measure 0.984-1.010 (street7_rec, street24_rec),
#: and correcting by so little only sends PatchMatch down another path (street7_rec,
#: seeds 0-2: -0.23, -0.01, +0.83 dB; docs/benchmarks.md, issue 6, session 33)
EXPOSURE_ALIKE = 1.03


@dataclass
class Source:
    """A view that may lend its pixels: its camera, its cleaned-proxy depth (H, W; 0 or
    inf where no surface), its target mask (H, W; None: no target) and its image (H, W, C),
    fetched only when one of its pixels is used; ``gain`` (3,), linear, how much brighter
    it shows the surface than the view it lends to (:func:`exposure_gains`; None: lent as
    it is)."""

    id: str
    camera: mvframe.Camera
    depth: np.ndarray
    target: np.ndarray | None
    image: Callable[[], np.ndarray]
    gain: np.ndarray | None = None

    def sample(self, image: np.ndarray, uv: np.ndarray) -> np.ndarray:
        """Colours (M, C) of ``image`` (this source's, sRGB, perhaps smoothed) at ``uv``
        (M, 2), brought to the exposure of the view it lends to: only the lent colours are
        converted, not the whole image."""
        return at_gain(mvframe.geometry.bilinear_sample(image, uv), self.gain)


def at_gain(colours: np.ndarray, gain: np.ndarray | None) -> np.ndarray:
    """sRGB ``colours`` (..., C) of a view that shows the surface ``gain`` (3,) times as
    bright (linear, per channel) as the exposure wanted, brought to that exposure: linear
    values divided by ``gain`` (channels past the third as they are; None: unchanged)."""
    if gain is None or np.all(np.asarray(gain) == 1):
        return colours
    lin = mvframe.imageio.srgb_to_linear(colours[..., :3]) / np.asarray(gain, np.float32)
    return np.concatenate([mvframe.imageio.linear_to_srgb(lin), colours[..., 3:]], -1)


def reproject_fill(camera: mvframe.Camera, target: np.ndarray, depth: np.ndarray,
                   sources: list[Source], rel_tol: float = REL_TOL,
                   consensus: int = CONSENSUS, colour_tol: float = COLOUR_TOL
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Colours for the ``target`` pixels (H, W bool) of the view seen by ``camera`` whose
    cleaned-proxy ``depth`` (H, W) point is seen by a source.

    Each point takes the colour of the nearest source (camera centres) that sees it,
    unless the ``consensus`` nearest sources that see it are three or more and that colour
    is more than ``colour_tol`` (mean absolute difference over the channels, in the
    sources' encoding: sRGB in [0, 1] for the editor) from their per-channel median: then
    the nearest source within ``colour_tol`` of the median lends it, or the one nearest the
    median where none is. The proxy cannot tell a view that sees the point from one where
    something it lacks (a tree trunk near the camera, a pole) stands in front; the other
    views can.

    Returns ``values`` (N, C) float32 and ``ok`` (N,) bool for the N target pixels in
    row-major order (``np.nonzero(target)``); ``values`` is NaN where not ``ok``."""
    rows, cols = np.nonzero(target)
    d = depth[rows, cols]
    has = np.isfinite(d) & (d > 0)
    idx = np.flatnonzero(has)
    X = camera.unproject(np.stack([cols[idx] + 0.5, rows[idx] + 0.5], -1), d[idx])
    k = max(1, int(consensus))
    cand: np.ndarray | None = None  # (k, M, C) the colours of the nearest sources seeing
    count = np.zeros(len(idx), np.int64)
    order = sorted(sources, key=lambda s: float(np.linalg.norm(s.camera.center
                                                                 - camera.center)))
    for src in order:
        pend = np.flatnonzero(count < k)
        if not len(pend):
            break
        seen, uv = visible(src, X[pend], rel_tol)
        if not len(seen):
            continue
        img = src.image()
        if cand is None:
            cand = np.full((k, len(idx), img.shape[-1]), np.nan, np.float32)
        p = pend[seen]
        cand[count[p], p] = src.sample(img, uv)
        count[p] += 1
    values = np.full((len(rows), 3 if cand is None else cand.shape[-1]), np.nan, np.float32)
    ok = np.zeros(len(rows), bool)
    if cand is None:
        return values, ok
    agree = agreeing(cand, np.arange(k)[:, None] < count, colour_tol)
    chosen = cand[np.argmax(agree, 0), np.arange(len(idx))]  # the nearest that agrees
    lent = count > 0
    values[idx[lent]] = chosen[lent]
    ok[idx[lent]] = True
    return values, ok


def visible(src: Source, X: np.ndarray, rel_tol: float = REL_TOL,
            hide_tol: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Which points X (N, 3) the source sees: in its image, outside its target, its
    cleaned proxy at the point's depth within ``rel_tol``; with ``hide_tol``, its proxy
    not nearer than the point by more than that share of its depth (no surface there
    counts as seen: :func:`consensus_fill`'s test). Returns their indices (M,) and their
    image coordinates there (M, 2)."""
    cam = src.camera
    uv, z = cam.project(X)
    inside = np.flatnonzero((z > 0) & cam.in_image(uv))
    uv, z = uv[inside], z[inside]
    c = np.clip(uv[:, 0].astype(int), 0, cam.width - 1)
    r = np.clip(uv[:, 1].astype(int), 0, cam.height - 1)
    dk = src.depth[r, c]
    if hide_tol is None:
        seen = np.isfinite(dk) & (np.abs(dk - z) < rel_tol * z)
    else:
        seen = ~((dk > 0) & (dk < z * (1.0 - hide_tol)))
    if src.target is not None:
        seen &= ~src.target[r, c]
    return inside[seen], uv[seen]


def agreeing(colours: np.ndarray, valid: np.ndarray, tol: float = COLOUR_TOL,
             least: int = 3, chunk: int = 1 << 16) -> np.ndarray:
    """Which candidate colours agree with the others: ``colours`` (K, N, C) of K candidate
    sources for N points, ``valid`` (K, N) where a source has one. Where a point has at
    least ``least`` candidates, those within ``tol`` of their per-channel median (mean
    absolute difference over the channels) agree, or the one nearest the median where
    none is; elsewhere every valid candidate does. Returns (K, N) bool."""
    agree = valid.copy()
    check = np.flatnonzero(valid.sum(0) >= least)
    for i in range(0, len(check), chunk):
        sel = check[i:i + chunk]
        c = np.where(valid[:, sel, None], colours[:, sel], np.nan)
        dev = np.abs(c - np.nanmedian(c, axis=0)).mean(-1)  # (K, n), NaN where invalid
        dev = np.where(np.isfinite(dev), dev, np.inf)
        ok = dev <= tol
        none = ~ok.any(0)
        ok[np.argmin(dev[:, none], 0), np.flatnonzero(none)] = True
        agree[:, sel] = ok
    return agree


def _sample_sources(sources: list[Source], images: list[np.ndarray], X: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Colours (K, N, C) of points X (N, 3) in each source's image and where the source
    lends them (K, N): :func:`visible` with :data:`HIDE_TOL`."""
    colours = np.zeros((len(sources), len(X), images[0].shape[-1]), np.float32)
    valid = np.zeros((len(sources), len(X)), bool)
    for k, (src, img) in enumerate(zip(sources, images, strict=True)):
        idx, uv = visible(src, X, hide_tol=HIDE_TOL)
        if len(idx):
            colours[k, idx] = src.sample(img, uv)
        valid[k, idx] = True
    return colours, valid


def consensus_fill(camera: mvframe.Camera, target: np.ndarray, bases: list[np.ndarray],
                   sources: list[Source]) -> tuple[np.ndarray, np.ndarray]:
    """Colours for the ``target`` pixels (H, W bool) where the sources agree on the point
    (the module's docstring).

    ``bases`` are depths (N,) of the N target pixels in row-major order (NaN or 0 where a
    base has none), in order of trust: the cleaned proxy's, then the assigned plane's; each
    pixel's point is at the first that has one. The :data:`CONSENSUS_SOURCES` nearest
    sources lend it unless it falls in their target or behind their own proxy
    (:data:`HIDE_TOL`). Their disagreement is the mean absolute deviation of their smoothed
    colours from their mean (two or more lending), averaged over a
    :data:`CONSENSUS_WINDOW` window of target pixels; under :data:`CONSENSUS_TOL` the pixel
    takes the mean of their colours.

    Returns ``values`` (N, C) float32 and ``ok`` (N,) bool as :func:`reproject_fill`."""
    import cv2

    rows, cols = np.nonzero(target)
    n, (h, w) = len(rows), target.shape
    z = np.full(n, np.nan)
    for b in reversed(bases):
        b = np.asarray(b, np.float64)
        z = np.where(b > 0, b, z)
    srcs = sorted(sources, key=lambda s: float(np.linalg.norm(s.camera.center
                                                                - camera.center)))
    srcs = srcs[:CONSENSUS_SOURCES]
    has = np.flatnonzero(np.isfinite(z))
    ok = np.zeros(n, bool)
    if not srcs or not len(has):
        return np.full((n, 3), np.nan, np.float32), ok
    images = [s.image() for s in srcs]
    values = np.full((n, images[0].shape[-1]), np.nan, np.float32)
    X = camera.unproject(np.stack([cols[has] + 0.5, rows[has] + 0.5], -1), z[has])
    smooth = [cv2.GaussianBlur(im, (0, 0), CONSENSUS_SIGMA) for im in images]
    colours, valid = _sample_sources(srcs, smooth, X)
    k = valid.sum(0)
    mean = (colours * valid[..., None]).sum(0) / np.maximum(k, 1)[:, None]
    dev = (np.abs(colours - mean).mean(-1) * valid).sum(0) / np.maximum(k, 1)
    two = has[k >= 2]
    total, count = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
    total[rows[two], cols[two]] = dev[k >= 2]
    count[rows[two], cols[two]] = 1.0
    win = (CONSENSUS_WINDOW, CONSENSUS_WINDOW)
    spread = cv2.boxFilter(total, -1, win, normalize=False) / np.maximum(
        cv2.boxFilter(count, -1, win, normalize=False), 1e-6)
    agree = (k >= 2) & (spread[rows[has], cols[has]] < CONSENSUS_TOL)
    if agree.any():
        colours, valid = _sample_sources(srcs, images, X[agree])
        values[has[agree]] = (colours * valid[..., None]).sum(0) / valid.sum(0)[:, None]
        ok[has[agree]] = True
    return values, ok


def exposure_gains(camera: mvframe.Camera, target: np.ndarray, depth: np.ndarray,
                   image: np.ndarray, sources: list[Source], ring: int = GAIN_RING
                   ) -> dict[str, np.ndarray]:
    """How much brighter each source shows the surface than the view does: per channel
    (3,), linear, the median ratio over the view's own pixels within ``ring`` of its
    ``target`` (outside it, with cleaned-proxy ``depth``) that the source sees
    (:func:`visible`, strict). 1 where fewer than :data:`GAIN_MIN_PIXELS` are shared;
    clipped to [1 / :data:`GAIN_MAX`, :data:`GAIN_MAX`]. ``image`` and the sources' images
    are sRGB-encoded.

    A real capture's views are exposed one by one (lund's differ by up to 3 times in
    linear value): a colour lent from another view, as it is, is a patch of that view's
    exposure in this one (docs/inpaint.md, lund, session 32). Measured where both see the
    same surface around what is filled, the ratio is the two exposures' and white balances'
    (a synthetic scene's views, rendered alike, give 1)."""
    import cv2

    k = 2 * int(ring) + 1
    near = cv2.dilate(target.astype(np.uint8), np.ones((k, k), np.uint8)).astype(bool)
    rows, cols = np.nonzero(near & ~target & np.isfinite(depth) & (depth > 0))
    gains = {s.id: np.ones(3, np.float32) for s in sources}
    if len(rows) < GAIN_MIN_PIXELS:
        return gains
    own = mvframe.imageio.srgb_to_linear(image[rows, cols, :3])
    X = camera.unproject(np.stack([cols + 0.5, rows + 0.5], -1), depth[rows, cols])
    for src in sources:
        found = _log_ratio(own, X, src)
        if found is not None:
            g = np.exp(found[0])
            gains[src.id] = np.clip(g, 1.0 / GAIN_MAX, GAIN_MAX).astype(np.float32)
    return gains


def _log_ratio(own: np.ndarray, X: np.ndarray, src: Source
               ) -> tuple[np.ndarray, int] | None:
    """How much brighter ``src`` shows points X (N, 3) than a view whose linear colours
    there are ``own`` (N, 3): the per-channel median log ratio (3,) over the points the
    source sees (:func:`visible`, strict) with values in [:data:`GAIN_DARK`,
    :data:`GAIN_BRIGHT`] in both, and how many those are; None under
    :data:`GAIN_MIN_PIXELS` (what :func:`exposure_gains` and :func:`view_exposures`
    measure each pair by)."""
    idx, uv = visible(src, X)
    if len(idx) < GAIN_MIN_PIXELS:
        return None
    b = mvframe.imageio.srgb_to_linear(mvframe.geometry.bilinear_sample(src.image(), uv)[:, :3])
    a = own[idx]
    good = ((a > GAIN_DARK) & (a < GAIN_BRIGHT) & (b > GAIN_DARK) & (b < GAIN_BRIGHT)).all(-1)
    n = int(good.sum())
    if n < GAIN_MIN_PIXELS:
        return None
    return np.median(np.log(b[good]) - np.log(a[good]), axis=0), n


def view_exposures(sources: list[Source], samples: int = EXPOSURE_SAMPLES
                   ) -> dict[str, np.ndarray]:
    """Each view's exposure and white balance against the views' common one: per channel
    (3,), linear, how much brighter the view shows the scene than the geometric mean of
    the views (of each connected set of views: those linked by shared surface).

    What :func:`exposure_gains` measures between two views around a target, here over
    every pair's shared surface: each view's cleaned-proxy pixels (about ``samples`` of
    them on a regular grid, outside its target) that another sees (:func:`visible`,
    strict) give the pair's median log ratio per channel, when at least
    :data:`GAIN_MIN_PIXELS` have values in [:data:`GAIN_DARK`, :data:`GAIN_BRIGHT`] in
    both; the log exposures are the weighted least-squares fit of those differences
    (weights the square roots of the pixel counts), the minimum-norm one, so that each
    connected set's mean log exposure is 0 and a view that shares no measured surface
    keeps 1. Clipped to [1 / :data:`GAIN_MAX`, :data:`GAIN_MAX`]; within
    :data:`EXPOSURE_ALIKE` of 1 in every channel, exactly 1. The rectified planes piece a
    region together from several views; each view's colours divided by its exposure there
    (:func:`at_gain`) and the result multiplied by the edited view's, the pieces agree
    with each other and with the view (docs/inpaint.md, the sources' exposure)."""
    ids = [s.id for s in sources]
    n = len(sources)
    points, own = [], []
    for src in sources:
        h, w = src.depth.shape
        step = max(1, int(np.sqrt(h * w / samples)))
        r, c = np.mgrid[step // 2:h:step, step // 2:w:step]
        r, c = r.ravel(), c.ravel()
        d = src.depth[r, c]
        keep = np.isfinite(d) & (d > 0)
        if src.target is not None:
            keep &= ~src.target[r, c]
        r, c, d = r[keep], c[keep], d[keep]
        points.append(src.camera.unproject(np.stack([c + 0.5, r + 0.5], -1), d))
        own.append(mvframe.imageio.srgb_to_linear(src.image()[r, c, :3]))
    rows, rhs, weights = [], [], []
    for j, src in enumerate(sources):
        for i in range(n):
            found = None if i == j else _log_ratio(own[i], points[i], src)
            if found is not None:
                rows.append((i, j))
                rhs.append(found[0])
                weights.append(np.sqrt(float(found[1])))
    log_e = np.zeros((n, 3))
    if rows:
        A = np.zeros((len(rows), n))
        for k, (i, j) in enumerate(rows):
            A[k, i], A[k, j] = -1.0, 1.0  # log e_j - log e_i = log(b / a)
        sw = np.asarray(weights)[:, None]
        log_e = np.linalg.lstsq(A * sw, np.asarray(rhs) * sw, rcond=None)[0]
    lim = np.log(GAIN_MAX)
    log_e = np.clip(log_e, -lim, lim)
    log_e[(np.abs(log_e) < np.log(EXPOSURE_ALIKE)).all(-1)] = 0.0
    return {k: np.exp(g).astype(np.float32) for k, g in zip(ids, log_e, strict=True)}


def with_gain(src: Source, gain: np.ndarray) -> Source:
    """``src`` lending at the exposure of the view that measured ``gain``
    (:func:`exposure_gains`): each colour it lends, linear, divided by it
    (:meth:`Source.sample`)."""
    return replace(src, gain=np.asarray(gain, np.float32))


def cleaned_depth(proxy: mvframe.Proxy, camera: mvframe.Camera) -> np.ndarray:
    """Depth (H, W) of the cleaned proxy, 0 where it has no surface."""
    d = proxy.render_depth(camera)
    return np.where(np.isfinite(d), d, 0.0).astype(np.float32)
