"""The reference image-based renderer: per-pixel Unstructured Lumigraph Rendering (Buehler
et al. 2001) with soft visibility, the IBR baseline the thesis uses throughout (3.6, 4.5.6.3,
5.5, 6.6.3).

For every pixel of the novel view the proxy point P is found by ray casting. Each input
view i gets the ULR penalty

    p_i = p_ang + alpha * p_res,   p_ang = angle(P - C_i, P - C_novel),
    p_res = max(0, |P - C_i| - |P - C_novel|) / |P - C_novel|,

infinite when P projects outside view i (the field-of-view penalty) or is hidden in it.
The k best views are blended with the ULR weights w_i = 1 - p_i / p_(k+1) (p_(k+1) the
(k+1)-th smallest penalty), normalised, times a soft visibility factor that falls from 1
to 0 as the relative difference between P's depth in view i and view i's proxy depth map
grows from ``visibility_tolerance`` to ``visibility_tolerance + visibility_falloff``.
Input images stream: each is decoded once, only if some pixel uses it.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from . import geometry
from .camera import Camera
from .components import BufferGenerator, Params, Renderer
from .context import RunContext
from .scene import Scene, View


class DepthBuffer(BufferGenerator):
    """Proxy z-depth seen by a view; 0 where the proxy is not hit."""

    name = "depth"
    summary = "proxy z-depth per view (0 = no geometry)"
    channels = ("depth",)
    depends_on = ("camera", "proxy")

    def compute(self, scene: Scene, view: View, params: Params, ctx: RunContext) -> np.ndarray:
        d = scene.proxy.render_depth(view.camera)
        return np.where(np.isfinite(d), d, 0.0).astype(np.float32)


class NormalBuffer(BufferGenerator):
    """World-space proxy normals facing the view; 0 where the proxy is not hit."""

    name = "normals"
    summary = "proxy world-space normals per view"
    channels = ("nx", "ny", "nz")
    depends_on = ("camera", "proxy")

    def compute(self, scene: Scene, view: View, params: Params, ctx: RunContext) -> np.ndarray:
        return scene.proxy.render_normals(view.camera)


class ULRParams(Params):
    k: int = Field(4, ge=1, le=32, description="input views blended per pixel")
    resolution_weight: float = Field(0.2, ge=0, description="alpha: weight of the resolution "
                                     "penalty against the angular one (radians)")
    visibility_tolerance: float = Field(0.01, ge=0, description="relative depth difference "
                                        "below which a sample is fully visible")
    visibility_falloff: float = Field(0.04, gt=0, description="relative depth range over "
                                      "which soft visibility falls to zero")


class ULR(Renderer):
    """Per-pixel Unstructured Lumigraph with soft visibility."""

    name = "ulr"
    summary = "per-pixel Unstructured Lumigraph with soft visibility (Buehler et al. 2001)"
    requires = ("proxy",)
    Params = ULRParams

    def render(self, scene: Scene, camera: Camera, params: ULRParams, ctx: RunContext,
               exclude: tuple[str, ...] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        h, w = camera.height, camera.width
        proxy = scene.proxy
        origin, dirs = camera.rays()
        dirs = dirs.reshape(-1, 3)
        hits = proxy.intersect(origin, dirs)
        valid = np.flatnonzero(hits.hit)
        P = (origin + dirs[valid] * hits.t[valid, None].astype(np.float64))
        m = len(valid)
        k = params.k
        keep = k + 1
        Pf = P.astype(np.float32)
        to_novel = Pf - camera.center.astype(np.float32)
        dist_n = np.linalg.norm(to_novel, axis=1)
        dir_n = to_novel / np.maximum(dist_n, 1e-12)[:, None]
        cache = ctx.buffers()
        skip = set(exclude)
        views = [v for v in scene.views if v.id not in skip]
        # Running k+1 best per pixel: penalty, view index, visibility, sample position.
        pen = np.full((keep, m), np.inf, dtype=np.float32)
        idx = np.full((keep, m), -1, dtype=np.int32)
        vis = np.zeros((keep, m), dtype=np.float32)
        su = np.zeros((keep, m), dtype=np.float32)
        sv = np.zeros((keep, m), dtype=np.float32)
        block = max(1, min(16, (64 << 20) // max(1, 16 * m)))  # views merged at once
        cols = np.arange(m)[None, :]
        for b0 in range(0, len(views), block):
            rows = [_view_penalties(cache, scene, views[vi], vi, Pf, dir_n, dist_n, params)
                    for vi in range(b0, min(len(views), b0 + block))]
            rows = [r for r in rows if r is not None]
            if not rows:
                continue
            allp = np.concatenate([pen] + [r[0][None] for r in rows])
            order = np.argpartition(allp, keep - 1, axis=0)[:keep]
            pen = allp[order, cols]
            idx = np.concatenate([idx] + [np.full((1, m), r[1], np.int32) for r in rows])[
                order, cols]
            vis = np.concatenate([vis] + [r[2][None] for r in rows])[order, cols]
            su = np.concatenate([su] + [r[3][None] for r in rows])[order, cols]
            sv = np.concatenate([sv] + [r[4][None] for r in rows])[order, cols]
        uvs = np.stack([su, sv], axis=-1)

        # ULR weights from the k best, threshold = the (k+1)-th penalty
        srt = np.argsort(pen, axis=0)
        cols = np.arange(m)[None, :]
        pen, idx, vis, uvs = pen[srt, cols], idx[srt, cols], vis[srt, cols], uvs[srt, cols]
        best, thr = pen[:k], pen[k]
        finite = np.isfinite(best)
        fallback = np.where(finite, best, 0).max(axis=0) * 2.0 + 1e-3
        thr = np.where(np.isfinite(thr), thr, fallback)
        wts = np.where(finite, 1.0 - best / np.maximum(thr, 1e-12), 0.0) * vis[:k]
        wts = np.maximum(wts, 0.0).astype(np.float32)
        total = wts.sum(axis=0)

        color = np.zeros((m, 3), dtype=np.float32)
        top = idx[:k]
        used = np.unique(top[wts > 0])
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(max(1, min(ctx.threads, 4))) as pool:
            images = pool.map(lambda i: views[i].image(), used)  # decode ahead, in order
            for vi, img in zip(used, images, strict=True):
                sel = (top == vi) & (wts > 0)
                rows_k, px = np.nonzero(sel)
                samples = geometry.bilinear_sample(img, uvs[rows_k, px])
                color[px] += samples * wts[rows_k, px, None]  # one slot per pixel per view
        covered = total > 0
        color[covered] /= total[covered, None]

        image = np.zeros((h * w, 3), dtype=np.float32)
        image[valid] = color
        coverage = np.zeros(h * w, dtype=np.float32)
        coverage[valid] = covered
        depth_n = np.zeros(h * w, dtype=np.float32)
        depth_n[valid] = (hits.t[valid] * (dirs[valid] @ camera.R[2])).astype(np.float32)
        return image.reshape(h, w, 3), {"coverage": coverage.reshape(h, w),
                                        "depth": depth_n.reshape(h, w)}


def _view_penalties(cache, scene: Scene, view: View, vi: int, P: np.ndarray, dir_n: np.ndarray,
                    dist_n: np.ndarray, params: ULRParams):
    """ULR penalty (inf where unusable), soft visibility and sample position of the
    points P (M, 3) float32 in one input view; None when the view sees none of them."""
    cam = view.camera
    R = cam.R.astype(np.float32)
    pc = P @ R.T + cam.t.astype(np.float32)
    z = pc[:, 2]
    front = z > 1e-6
    if not front.any():
        return None
    zs = np.where(front, z, 1.0)
    u = cam.fx * pc[:, 0] / zs + cam.cx
    v = cam.fy * pc[:, 1] / zs + cam.cy
    inside = front & (u >= 0) & (u < cam.width) & (v >= 0) & (v < cam.height)
    if not inside.any():
        return None
    depth = cache.get(DepthBuffer, scene, view).data[..., 0]
    col = np.clip(u.astype(np.int32), 0, cam.width - 1)
    row = np.clip(v.astype(np.int32), 0, cam.height - 1)
    d = depth[row, col]
    rel = np.abs(zs - d) / zs
    vis = np.clip(1.0 - (rel - params.visibility_tolerance) / params.visibility_falloff, 0, 1)
    vis[(d <= 0) | ~inside] = 0.0
    to_in = P - cam.center.astype(np.float32)
    dist_i = np.linalg.norm(to_in, axis=1)
    cosang = np.einsum("ij,ij->i", to_in, dir_n) / np.maximum(dist_i, 1e-12)
    p = np.arccos(np.clip(cosang, -1.0, 1.0))
    p += params.resolution_weight * np.maximum(0.0, dist_i - dist_n) / np.maximum(dist_n, 1e-12)
    p[vis <= 0] = np.inf
    return p.astype(np.float32), vi, vis.astype(np.float32), u, v
