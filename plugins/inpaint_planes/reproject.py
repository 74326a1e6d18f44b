"""Filling target pixels from other views through the cleaned proxy (thesis 3.4.4, the
propagation of structures seen in other views).

A target pixel whose point on the cleaned proxy (the proxy without the removed objects)
is seen by another view, unoccluded and outside that view's own target, takes that view's
colour: the background is known there, nothing needs synthesising. It works for every
surface the proxy has, planar or not (bushes, poles, kerbs), and it is consistent between
views by construction. The source is the nearest view (camera centres) that sees the
point; what no view sees is left to the rectified-plane inpainting.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

import mvframe

#: relative depth tolerance of the visibility test (as the proxy cleaning's)
REL_TOL = 0.02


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
                   sources: list[Source], rel_tol: float = REL_TOL
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Colours for the ``target`` pixels (H, W bool) of the view seen by ``camera`` whose
    cleaned-proxy ``depth`` (H, W) point is seen by a source.

    Returns ``values`` (N, C) float32 and ``ok`` (N,) bool for the N target pixels in
    row-major order (``np.nonzero(target)``); ``values`` is NaN where not ``ok``."""
    rows, cols = np.nonzero(target)
    d = depth[rows, cols]
    has = np.isfinite(d) & (d > 0)
    idx = np.flatnonzero(has)
    X = camera.unproject(np.stack([cols[idx] + 0.5, rows[idx] + 0.5], -1), d[idx])
    values: np.ndarray | None = None
    ok = np.zeros(len(rows), bool)
    todo = np.ones(len(idx), bool)
    order = sorted(sources, key=lambda s: float(np.linalg.norm(s.camera.center
                                                                 - camera.center)))
    for src in order:
        if not todo.any():
            break
        cam = src.camera
        pend = np.flatnonzero(todo)
        uv, z = cam.project(X[pend])
        inside = (z > 0) & cam.in_image(uv)
        if not inside.any():
            continue
        pend, uv, z = pend[inside], uv[inside], z[inside]
        c = np.clip(uv[:, 0].astype(int), 0, cam.width - 1)
        r = np.clip(uv[:, 1].astype(int), 0, cam.height - 1)
        dk = src.depth[r, c]
        seen = np.isfinite(dk) & (np.abs(dk - z) < rel_tol * z)
        if src.target is not None:
            seen &= ~src.target[r, c]
        if not seen.any():
            continue
        img = src.image()
        vals = mvframe.geometry.bilinear_sample(img, uv[seen])
        if values is None:
            values = np.full((len(rows), img.shape[-1]), np.nan, np.float32)
        hit = idx[pend[seen]]
        values[hit] = vals
        ok[hit] = True
        todo[pend[seen]] = False
    if values is None:
        values = np.full((len(rows), 3), np.nan, np.float32)
    return values, ok


def cleaned_depth(proxy: mvframe.Proxy, camera: mvframe.Camera) -> np.ndarray:
    """Depth (H, W) of the cleaned proxy, 0 where it has no surface."""
    d = proxy.render_depth(camera)
    return np.where(np.isfinite(d), d, 0.0).astype(np.float32)
