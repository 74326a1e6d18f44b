"""Geometric-consistency filtering of per-view depth maps: a depth survives when enough
neighbouring views' depth maps agree with it (forward-backward reprojection)."""

from __future__ import annotations

import numpy as np

from mvframe import Camera


def pixel_grid(camera: Camera) -> np.ndarray:
    """Pixel centres (H, W, 2) float64 of a camera (integer + 0.5)."""
    u = np.arange(camera.width) + 0.5
    v = np.arange(camera.height) + 0.5
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], -1)


def sample_depth(depth: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Depth (N,) of a map (H, W) (0: none) at continuous pixel coordinates uv (N, 2):
    bilinear where the four surrounding pixels all have depth, else the nearest pixel's."""
    h, w = depth.shape
    x = np.clip(uv[:, 0] - 0.5, 0, w - 1)
    y = np.clip(uv[:, 1] - 0.5, 0, h - 1)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2 if w > 1 else 0)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2 if h > 1 else 0)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = x - x0, y - y0
    d00, d01, d10, d11 = depth[y0, x0], depth[y0, x1], depth[y1, x0], depth[y1, x1]
    bil = ((1 - fy) * ((1 - fx) * d00 + fx * d01) + fy * ((1 - fx) * d10 + fx * d11))
    near = depth[np.clip(np.floor(uv[:, 1]).astype(np.int64), 0, h - 1),
                 np.clip(np.floor(uv[:, 0]).astype(np.int64), 0, w - 1)]
    full = (d00 > 0) & (d01 > 0) & (d10 > 0) & (d11 > 0)
    return np.where(full, bil, near).astype(np.float64)


def consistent_views(ref_cam: Camera, ref_depth: np.ndarray, src_cams: list[Camera],
                     src_depths: list[np.ndarray], max_reproj_px: float = 1.0,
                     max_rel_depth: float = 0.015) -> np.ndarray:
    """How many source depth maps agree with each reference depth, (H, W) uint8.

    For a reference pixel with depth ``d`` (0: none): its 3D point is projected into source
    j, the source depth there (:func:`sample_depth`) is lifted to 3D and projected back into the
    reference; the views agree when the round trip lands within ``max_reproj_px`` pixels and
    its depth within ``max_rel_depth * d`` (the test of COLMAP's and MVSNet's fusion).
    ``ref_depth`` (H, W) at the size of ``ref_cam``; ``src_depths`` [(Hj, Wj)] at theirs.
    """
    h, w = ref_depth.shape
    if (w, h) != ref_cam.size:
        raise ValueError(f"ref_depth {ref_depth.shape} does not match the camera {ref_cam.size}")
    valid = ref_depth > 0
    count = np.zeros((h, w), np.uint8)
    if not valid.any():
        return count
    uv = pixel_grid(ref_cam)[valid]
    d = ref_depth[valid].astype(np.float64)
    X = ref_cam.unproject(uv, d)
    for cam, dep in zip(src_cams, src_depths, strict=True):
        uvj, zj = cam.project(X)
        inside = (zj > 0) & cam.in_image(uvj)
        ok = np.zeros(len(d), bool)
        if inside.any():
            dj = sample_depth(dep, uvj[inside])
            has = dj > 0
            back = cam.unproject(uvj[inside][has], dj[has])
            uvb, zb = ref_cam.project(back)
            err = np.linalg.norm(uvb - uv[inside][has], axis=1)
            agree = (err < max_reproj_px) & (np.abs(zb - d[inside][has]) < max_rel_depth
                                               * d[inside][has])
            sub = np.zeros(int(inside.sum()), bool)
            sub[has] = agree
            ok[inside] = sub
        count[valid] += ok.astype(np.uint8)
    return count
