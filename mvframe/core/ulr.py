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

from collections import deque

import numpy as np
from pydantic import Field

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
        Pf = np.ascontiguousarray(P, dtype=np.float32)
        to_novel = Pf - camera.center.astype(np.float32)
        dist_n = np.linalg.norm(to_novel, axis=1)
        dir_n = np.ascontiguousarray(to_novel / np.maximum(dist_n, 1e-12)[:, None])
        cache = ctx.buffers()
        skip = set(exclude)
        views = [v for v in scene.views if v.id not in skip]
        # Running k+1 best per pixel, sorted by penalty: (M, k+1) penalty, view index,
        # visibility and sample position; views stream through one at a time.
        keep = k + 1
        pen = np.full((m, keep), np.inf, dtype=np.float32)
        idx = np.full((m, keep), -1, dtype=np.int32)
        vis = np.zeros((m, keep), dtype=np.float32)
        su = np.zeros((m, keep), dtype=np.float32)
        sv = np.zeros((m, keep), dtype=np.float32)
        for vi, view in enumerate(views):
            cam = view.camera
            if not _sees_any(cam, Pf):
                continue
            depth = cache.get(DepthBuffer, scene, view).data[..., 0]
            _kernels().insert_view(
                Pf, dir_n, dist_n, cam.R.astype(np.float32), cam.t.astype(np.float32),
                cam.center.astype(np.float32), np.float32(cam.fx), np.float32(cam.fy),
                np.float32(cam.cx), np.float32(cam.cy), cam.width, cam.height,
                np.ascontiguousarray(depth), vi, np.float32(params.visibility_tolerance),
                np.float32(params.visibility_falloff), np.float32(params.resolution_weight),
                pen, idx, vis, su, sv)

        # ULR weights from the k best, threshold = the (k+1)-th penalty
        best, thr = pen[:, :k], pen[:, k]
        finite = np.isfinite(best)
        fallback = np.where(finite, best, 0).max(axis=1) * 2.0 + 1e-3
        thr = np.where(np.isfinite(thr), thr, fallback)
        wts = np.where(finite, 1.0 - best / np.maximum(thr, 1e-12)[:, None], 0.0) * vis[:, :k]
        wts = np.ascontiguousarray(np.maximum(wts, 0.0), dtype=np.float32)
        total = wts.sum(axis=1)

        color = np.zeros((m, 3), dtype=np.float32)
        top = np.ascontiguousarray(idx[:, :k])
        used = np.unique(top[wts > 0])
        from concurrent.futures import ThreadPoolExecutor

        su_k, sv_k = np.ascontiguousarray(su[:, :k]), np.ascontiguousarray(sv[:, :k])
        ahead = max(1, min(ctx.threads, 4))
        with ThreadPoolExecutor(ahead) as pool:
            for vi, img in _read_ahead(pool, lambda i: views[i].image(), used, ahead):
                _kernels().accumulate_view(img, int(vi), top, wts, su_k, sv_k, color)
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



def _read_ahead(pool, load, items, ahead: int):
    """``(item, load(item))`` in order, decoded in ``pool`` at most ``ahead`` items beyond
    the one handed out: the images of a 300-view scene are never all in memory."""
    pending: deque = deque()
    for item in items:
        pending.append((item, pool.submit(load, item)))
        if len(pending) > ahead:
            it, fut = pending.popleft()
            yield it, fut.result()
    while pending:
        it, fut = pending.popleft()
        yield it, fut.result()


def _sees_any(cam: Camera, P: np.ndarray, stride: int = 64) -> bool:
    """Cheap test on a subsample of P (M, 3): could this view see any of the points?"""
    uv, z = cam.project(P[::stride])
    return bool(((z > 0) & cam.in_image(uv)).any()) or len(P) <= stride


_KERNELS = None


def _kernels():
    """The numba kernels, compiled on first use (and cached on disk)."""
    global _KERNELS
    if _KERNELS is None:
        from . import _ulr_kernels

        _KERNELS = _ulr_kernels
    return _KERNELS
