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
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import mvframe

#: relative depth tolerance of the visibility test (as the proxy cleaning's)
REL_TOL = 0.02
#: nearest sources seeing a point whose colours are compared (3 or more needed)
CONSENSUS = 5
#: most a lent colour may differ from the sources' median (mean over channels, sRGB)
COLOUR_TOL = 0.1


@dataclass
class Source:
    """A view that may lend its pixels: its camera, its cleaned-proxy depth (H, W; 0 or
    inf where no surface), its target mask (H, W; None: no target) and its image (H, W, C),
    fetched only when one of its pixels is used."""

    id: str
    camera: mvframe.Camera
    depth: np.ndarray
    target: np.ndarray | None
    image: Callable[[], np.ndarray]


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
        cand[count[p], p] = mvframe.geometry.bilinear_sample(img, uv)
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


def visible(src: Source, X: np.ndarray, rel_tol: float = REL_TOL
            ) -> tuple[np.ndarray, np.ndarray]:
    """Which points X (N, 3) the source sees: in its image, outside its target, its
    cleaned proxy at the point's depth within ``rel_tol``. Returns their indices (M,) and
    their image coordinates there (M, 2)."""
    cam = src.camera
    uv, z = cam.project(X)
    inside = np.flatnonzero((z > 0) & cam.in_image(uv))
    uv, z = uv[inside], z[inside]
    c = np.clip(uv[:, 0].astype(int), 0, cam.width - 1)
    r = np.clip(uv[:, 1].astype(int), 0, cam.height - 1)
    dk = src.depth[r, c]
    seen = np.isfinite(dk) & (np.abs(dk - z) < rel_tol * z)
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


def cleaned_depth(proxy: mvframe.Proxy, camera: mvframe.Camera) -> np.ndarray:
    """Depth (H, W) of the cleaned proxy, 0 where it has no surface."""
    d = proxy.render_depth(camera)
    return np.where(np.isfinite(d), d, 0.0).astype(np.float32)
