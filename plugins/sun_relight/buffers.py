"""Image-space buffers the relighting network consumes (thesis 4.3.2-4.3.3), cast on the proxy.

Everything is float32, per view, (H, W) the view's camera size; ``sun`` is always a unit
(3,) world vector towards the sun (see :mod:`mvframe_sun_relight.sun`). All ray casting
goes through the core :class:`mvframe.Proxy` (Embree, batched), vectorised per view.

:func:`relight_inputs` returns the dict the network is built from:

===================  ===========  =========================================================
key                  shape        content
===================  ===========  =========================================================
``image``            (H, W, 3)    the view's image, linear RGB
``valid``            (H, W)       1 where the pixel sees the proxy, 0 elsewhere (sky)
``shadow_src``       (H, W)       source-sun shadow mask: 1 lit, 0 shadowed
``shadow_tgt``       (H, W)       target-sun shadow mask: 1 lit, 0 shadowed
``rgb_shadow_src``   (H, W, 5)    RGB shadow image of the source sun, RGB_SHADOW_CHANNELS
``rgb_shadow_tgt``   (H, W, 5)    RGB shadow image of the target sun
``illumination``     (H, W, 13)   illumination buffers, ILLUMINATION_CHANNELS
===================  ===========  =========================================================

Shadow masks (:class:`ShadowMaskBuffer`): a pixel is lit when its proxy point x faces the
sun (normal facing the camera, n . sun > 0) and the shadow ray from x (started
``offset * extent`` off the surface along the normal and along the ray) hits nothing.
Attached shadow (surfaces facing away) counts as shadow; pixels without geometry are lit.
This is the convention of the synthetic ground-truth masks (docs/synthetic.md).

RGB shadow images (:class:`RGBShadowBuffer`, eq. 4.1), channels ``RGB_SHADOW_CHANNELS``:

0-2. ``r g b``: for a pixel in cast shadow, the colour of its caster x_o (first proxy hit of
     the shadow ray) averaged over the other views i that have x_o in their image (the
     buffer's ``max_views``, :data:`RGB_SHADOW_MAX_VIEWS` by default, keeps the nearest
     cameras), streamed one image at a time, with
     weight ``1 / (||x_o - p_i(x_o)||^2 |1 + c_i . sun|^2 + eps)``, eps = 1e-5, where
     p_i(x_o) is the first proxy hit on camera i's ray towards x_o (so a view that sees
     x_o only through an occluder gets a tiny weight) and c_i the unit direction from
     camera i to x_o (a view on the sun's side of x_o weighs more). Distances are in
     metres (:func:`mvframe.units.scene_units`: the recorded metric scale, else
     estimated from the camera height). 0 on lit
     pixels, and on shadowed pixels with no caster (attached shadow whose shadow ray
     escapes) or whose caster no other view sees: use the masks to tell those apart.
3.   ``distance_ratio``: |x - x_o| / |camera - x| on pixels with a caster, else 0 (a hint
     of how soft the shadow is).
4.   ``confidence``: the proxy's per-vertex MVS confidence interpolated with the hit's
     barycentrics (1 everywhere when the proxy has none): at the caster x_o on pixels with
     a caster, at the visible point x on the other pixels with geometry, 0 without geometry.

Illumination buffers (:class:`IlluminationBuffer`, 4.3.3), channels ``ILLUMINATION_CHANNELS``:

0-1.   ``elevation_src``, ``elevation_tgt``: sun elevation above the scene horizon / 90 deg,
       constant planes (everywhere, sky included: they describe the light, not geometry).
2-4.   ``sun_src_x/y/z``: source sun direction in camera space, ``R @ sun`` (constant).
5-7.   ``sun_tgt_x/y/z``: target sun direction in camera space (constant).
8-10.  ``normal_x/y/z``: camera-space proxy normal ``R @ n`` (n facing the camera), 0
       where no geometry.
11-12. ``reflection_src``, ``reflection_tgt``: ``v . reflect(-sun, n)`` with v the unit
       direction from the camera to the surface point and reflect(l, n) = l - 2 (l . n) n
       the mirror reflection of the incoming sun ray (-sun) about the normal; -1 where the
       camera sees the sun's mirror highlight; 0 where no geometry.

With ``grey_shadows=True`` (the ablation of Table 4.1) both RGB shadow images are replaced
by the plain shadow mask repeated in all 5 channels.

:func:`apply_proxy_shadows` is the "proxy shadows" baseline of the benchmark.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING

import numpy as np
from pydantic import Field, field_validator

from mvframe import (
    BufferGenerator,
    Params,
    RequirementError,
    RunContext,
    Scene,
    View,
    geometry,
    imageio,
    units,
)

from .sun import check_above_horizon, elevation_of, sun_frame

if TYPE_CHECKING:
    from mvframe import Camera, Proxy

#: Channels of :class:`ViewGeometryBuffer`.
GEOMETRY_CHANNELS = ("x", "y", "z", "nx", "ny", "nz", "distance", "confidence", "valid")
#: Channels of the RGB shadow images (H, W, 5).
RGB_SHADOW_CHANNELS = ("r", "g", "b", "distance_ratio", "confidence")
#: Channels of the illumination buffers (H, W, 13).
ILLUMINATION_CHANNELS = (
    "elevation_src", "elevation_tgt",
    "sun_src_x", "sun_src_y", "sun_src_z",
    "sun_tgt_x", "sun_tgt_y", "sun_tgt_z",
    "normal_x", "normal_y", "normal_z",
    "reflection_src", "reflection_tgt",
)
#: eps of eq. 4.1.
EQ41_EPS = 1e-5
#: Default shadow-ray offset, relative to the scene extent (proxy bounding-box diagonal).
DEFAULT_OFFSET = 1e-4
#: Lit/shadow ratio used by :func:`apply_proxy_shadows` when the image cannot tell.
DEFAULT_LIT_SHADOW_RATIO = 4.0


# -- small helpers ------------------------------------------------------------------------
def _unit_sun(sun) -> np.ndarray:
    d = np.asarray(sun, dtype=np.float64).reshape(3)
    n = float(np.linalg.norm(d))
    if not np.all(np.isfinite(d)) or n < 1e-12:
        raise ValueError(f"sun direction {d.tolist()} must be a finite non-zero vector")
    return d / n


def _dot3(a: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``a @ v`` for (N, 3) and (3,) without BLAS (whose threads fight over shared cores)."""
    return a[:, 0] * v[0] + a[:, 1] * v[1] + a[:, 2] * v[2]


def _project(camera: Camera, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``camera.project`` for (N, 3) points, elementwise (no BLAS): uv (N, 2), z (N,)."""
    R, t = np.asarray(camera.R), np.asarray(camera.t)
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    pc = [R[k, 0] * x + R[k, 1] * y + R[k, 2] * z + t[k] for k in range(3)]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / pc[2]
    uv = np.stack([camera.fx * pc[0] * inv + camera.cx, camera.fy * pc[1] * inv + camera.cy],
                  axis=1)
    return uv, pc[2]


def _require_proxy(scene: Scene) -> Proxy:
    if not scene.has_proxy:
        raise RequirementError("relighting needs a proxy: the scene has none (run "
                               "`mvframe reconstruct` first)")
    return scene.proxy


def unit_length(scene: Scene) -> float:
    """Length unit (scene units) of the eq. 4.1 distances: 1 metre
    (:func:`mvframe.units.scene_units`: the recorded metric scale, else the camera height;
    until session 8 an unscaled scene took extent / 50, 0.65 units on lund where a metre
    is about 0.10)."""
    return units.scene_units(scene)(1.0)


def interpolate_confidence(proxy: Proxy, face: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Per-vertex confidence at hits (N,) face, (N, 2) Embree barycentrics (point =
    (1-u-v) v0 + u v1 + v v2): (N,) float32; 1 when the proxy has none, 0 where missed."""
    face = np.asarray(face)
    out = np.zeros(len(face), dtype=np.float32)
    hit = face >= 0
    if proxy.confidence is None:
        out[hit] = 1.0
        return out
    tri = proxy.faces[face[hit]]
    c = proxy.confidence[tri]  # (n, 3)
    u, v = uv[hit, 0], uv[hit, 1]
    out[hit] = (1 - u - v) * c[:, 0] + u * c[:, 1] + v * c[:, 2]
    return out


# -- per-view proxy geometry ----------------------------------------------------------------
def view_geometry(proxy: Proxy, camera: Camera) -> np.ndarray:
    """Proxy geometry seen through every pixel centre: (H, W, 9) float32 with
    GEOMETRY_CHANNELS: world point, world unit normal facing the camera, distance from the
    camera centre, interpolated confidence, valid (1 hit, 0 none); zeros where missed."""
    origin, d = camera.rays()
    h, w = camera.height, camera.width
    d = d.reshape(-1, 3)
    hits = proxy.intersect(origin, d)
    hit = hits.hit
    out = np.zeros((h * w, len(GEOMETRY_CHANNELS)), dtype=np.float32)
    t = np.where(hit, hits.t, 0).astype(np.float64)
    p = origin[None, :] + d * t[:, None]
    out[hit, 0:3] = p[hit]
    out[:, 3:6] = hits.normal
    out[hit, 6] = t[hit]
    out[:, 7] = interpolate_confidence(proxy, hits.face, hits.uv)
    out[hit, 8] = 1.0
    return out.reshape(h, w, -1)


class ViewGeometryBuffer(BufferGenerator):
    """Per-pixel proxy point, normal, distance, confidence and validity (see
    :func:`view_geometry`): what the other relighting buffers are built from."""

    name = "relight_geometry"
    summary = "proxy points, normals, distance and confidence per pixel (sun_relight)"
    channels = GEOMETRY_CHANNELS
    depends_on = ("camera", "proxy")

    def compute(self, scene: Scene, view: View, params: Params, ctx: RunContext) -> np.ndarray:
        return view_geometry(_require_proxy(scene), view.camera)


# -- shadow masks ---------------------------------------------------------------------------
def cast_shadows(proxy: Proxy, points: np.ndarray, normals: np.ndarray, valid: np.ndarray,
                 sun, offset: float) -> np.ndarray:
    """Sun visibility of surface points: (N,) bool, True = lit.

    ``points`` (N, 3), ``normals`` (N, 3) unit normals facing the viewer, ``valid`` (N,)
    bool (False: no geometry, counted lit), ``offset`` absolute (scene units): shadow rays
    start ``offset`` off the surface along the normal and skip ``offset`` along the ray.
    Points whose normal faces away from the sun are in (attached) shadow."""
    d = _unit_sun(sun).astype(np.float32)
    points = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    normals = np.asarray(normals, dtype=np.float32).reshape(-1, 3)
    valid = np.asarray(valid, dtype=bool).reshape(-1)
    facing = valid & (_dot3(normals, d) > 0)
    lit = ~valid
    idx = np.flatnonzero(facing)
    if len(idx):
        o = points[idx] + normals[idx] * np.float32(offset)
        occ = proxy.occluded(o, np.broadcast_to(d, o.shape), t_min=float(offset))
        lit[idx[~occ]] = True
    return lit


class SunParams(Params):
    sun: tuple[float, float, float] = Field(description="unit world vector towards the sun")
    offset: float = Field(DEFAULT_OFFSET, gt=0, lt=0.1,
                          description="shadow-ray offset relative to the scene extent")

    @field_validator("sun")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(float(x) for x in _unit_sun(v))  # type: ignore[return-value]


def _offset(scene: Scene, relative: float) -> float:
    return float(relative) * max(scene.extent(), 1e-12)


class ShadowMaskBuffer(BufferGenerator):
    """Shadow mask of a sun direction cast on the proxy: (H, W, 1), 1 lit, 0 shadowed."""

    name = "sun_shadow"
    summary = "proxy shadow mask for a sun direction, 1 lit (sun_relight)"
    channels = ("lit",)
    depends_on = ("camera", "proxy")
    Params = SunParams

    def compute(self, scene: Scene, view: View, params: SunParams,
                ctx: RunContext) -> np.ndarray:
        proxy = _require_proxy(scene)
        g = ctx.buffers().get(ViewGeometryBuffer, scene, view).data
        lit = cast_shadows(proxy, g[..., 0:3], g[..., 3:6], g[..., 8] > 0, params.sun,
                           _offset(scene, params.offset))
        return lit.reshape(g.shape[:2]).astype(np.float32)


# -- RGB shadow images ----------------------------------------------------------------------
def eq41_weights(x_o: np.ndarray, camera_center: np.ndarray, p_i: np.ndarray, sun,
                 unit: float = 1.0, eps: float = EQ41_EPS) -> np.ndarray:
    """Eq. 4.1: ``1 / (||x_o - p_i||^2 |1 + c_i . sun|^2 + eps)`` for (N, 3) caster points
    ``x_o``, first hits ``p_i`` (N, 3) on camera i's rays towards them, camera centre (3,);
    c_i = unit(x_o - camera_center); distances divided by ``unit``. Returns (N,) float64."""
    d = _unit_sun(sun)
    x_o = np.asarray(x_o, dtype=np.float64).reshape(-1, 3)
    c = x_o - np.asarray(camera_center, dtype=np.float64).reshape(1, 3)
    c /= np.maximum(np.linalg.norm(c, axis=1, keepdims=True), 1e-30)
    dist2 = np.sum((x_o - np.asarray(p_i, dtype=np.float64).reshape(-1, 3)) ** 2, axis=1)
    dist2 /= unit * unit
    return 1.0 / (dist2 * (1.0 + _dot3(c, d)) ** 2 + eps)


def rgb_shadow_image(scene: Scene, view: View, sun, ctx: RunContext, *,
                     offset: float = DEFAULT_OFFSET,
                     images: Callable[[View], np.ndarray] | None = None,
                     include_self: bool = False, eps: float = EQ41_EPS,
                     geometry_buffer: np.ndarray | None = None,
                     lit: np.ndarray | None = None,
                     max_views: int | None = None, channels: int = 3) -> np.ndarray:
    """The RGB shadow image (H, W, 5) of ``view`` for ``sun`` (channels RGB_SHADOW_CHANNELS,
    see the module docstring). Uncached: :class:`RGBShadowBuffer` caches it.

    ``images(view) -> (H_i, W_i, C)`` gives the colour source of each other view (default
    ``View.image``; training passes composited layers); images are decoded one at a time
    (one read ahead). ``offset`` is relative to the scene extent. ``geometry_buffer``
    (H, W, 9) and ``lit`` (H, W) default to the cached :class:`ViewGeometryBuffer` and
    :class:`ShadowMaskBuffer`. ``include_self``: also reproject into ``view`` itself.
    ``max_views``: use only the that many other views whose centres are nearest to this
    view's (default: all, as the thesis). ``channels``: colour channels C that ``images``
    returns (e.g. several layers stacked, 3 each, reprojected in one pass); the result is
    then (H, W, C + 2): the C colours, distance_ratio, confidence."""
    return rgb_shadow_images(scene, view, [sun], ctx, offset=offset, images=images,
                             include_self=include_self, eps=eps,
                             geometry_buffer=geometry_buffer,
                             lits=None if lit is None else [lit], max_views=max_views,
                             channels=channels)[0]


def rgb_shadow_images(scene: Scene, view: View, suns, ctx: RunContext, *,
                      offset: float = DEFAULT_OFFSET,
                      images: Callable[[View], np.ndarray] | None = None,
                      include_self: bool = False, eps: float = EQ41_EPS,
                      geometry_buffer: np.ndarray | None = None,
                      lits: list[np.ndarray] | None = None,
                      max_views: int | None = None, channels: int = 3) -> list[np.ndarray]:
    """:func:`rgb_shadow_image` for several suns (a list of (3,)) in one pass over the
    other views, so that each of their images is decoded once: a list of (H, W, C + 2).
    ``lits``: one (H, W) mask per sun (default: the cached shadow masks)."""
    proxy = _require_proxy(scene)
    cam = view.camera
    h, w = cam.height, cam.width
    cache = ctx.buffers()
    g = geometry_buffer if geometry_buffer is not None else \
        cache.get(ViewGeometryBuffer, scene, view).data
    g = g.reshape(h * w, -1)
    valid = g[:, 8] > 0
    nc = int(channels)
    off = _offset(scene, offset)
    unit = unit_length(scene)
    jobs = []
    for k, sun in enumerate(suns):
        d = _unit_sun(sun)
        lit = lits[k] if lits is not None else cache.get(
            ShadowMaskBuffer, scene, view, {"sun": tuple(d), "offset": offset}).data
        jobs.append(_caster_job(proxy, g, valid, np.asarray(lit).reshape(-1) > 0.5, d, off,
                                nc))
    others = [v for v in scene.views if include_self or v.id != view.id]
    if max_views is not None and len(others) > max_views:
        dist = [float(np.linalg.norm(v.camera.center - cam.center)) for v in others]
        others = [others[i] for i in sorted(np.argsort(dist, kind="stable")[:max_views])]
    load = images or (lambda v: v.image())

    # Rays of view k+1 are cast while image k decodes; one image in memory at a time.
    with ThreadPoolExecutor(1) as pool:
        pending = None
        for v in [*others, None]:
            preps = None
            if v is not None:
                preps = [_reproject(proxy, job, v.camera, off, unit, eps) if job else None
                         for job in jobs]
                if all(p is None for p in preps):
                    preps = None
            if pending is not None:
                fut, pv, pprev = pending
                img = np.asarray(fut.result(), dtype=np.float32)
                if img.ndim != 3 or img.shape[2] != nc:
                    raise ValueError(f"rgb_shadow_image: images({pv.id!r}) gave shape "
                                     f"{img.shape}, expected (H, W, {nc})")
                for job, prep in zip(jobs, pprev, strict=True):
                    if prep is not None:
                        ok, uv, wts = prep
                        job["acc"][ok] += wts[:, None] * geometry.bilinear_sample(img, uv)
                        job["wsum"][ok] += wts
                del img
                pending = None
            if preps is not None:
                pending = (pool.submit(load, v), v, preps)
    outs = []
    for job in jobs:
        out = np.zeros((h * w, nc + 2), dtype=np.float32)
        out[valid, nc + 1] = g[valid, 7]
        if job:
            cand, wsum = job["cand"], job["wsum"]
            out[cand, nc] = job["ratio"]
            out[cand, nc + 1] = job["conf"]
            seen = wsum > 0
            out[cand[seen], 0:nc] = job["acc"][seen] / wsum[seen, None]
        outs.append(out.reshape(h, w, -1))
    return outs


def _caster_job(proxy: Proxy, g: np.ndarray, valid: np.ndarray, lit: np.ndarray,
                d: np.ndarray, off: float, nc: int) -> dict | None:
    """Casters x_o of the shadowed pixels of a (H*W, 9) geometry buffer for sun d; None
    when there are none."""
    cand = np.flatnonzero(valid & ~lit)
    if len(cand) == 0:
        return None
    x = g[cand, 0:3].astype(np.float64)
    o = (x + g[cand, 3:6] * off).astype(np.float32)
    hits = proxy.intersect(o, np.broadcast_to(d.astype(np.float32), o.shape), t_min=off)
    has = hits.hit
    cand, x, o = cand[has], x[has], o[has]
    if len(cand) == 0:
        return None
    x_o = o.astype(np.float64) + d[None, :] * hits.t[has, None].astype(np.float64)
    return {
        "cand": cand, "d": d.astype(np.float32),
        "xo": [np.ascontiguousarray(x_o[:, k], dtype=np.float32) for k in range(3)],
        "ratio": (np.linalg.norm(x - x_o, axis=1)
                  / np.maximum(g[cand, 6].astype(np.float64), 1e-30)),
        "conf": interpolate_confidence(proxy, hits.face[has], hits.uv[has]),
        "acc": np.zeros((len(cand), nc), dtype=np.float32),
        "wsum": np.zeros(len(cand), dtype=np.float32),
    }


def _reproject(proxy: Proxy, job: dict, c: Camera, off: float, unit: float, eps: float):
    """Where the casters of ``job`` fall in camera ``c`` and their eq. 4.1 weights:
    ``(indices (M,), uv (M, 2), weights (M,))`` or None when none is in its image."""
    xo, d32 = job["xo"], job["d"]
    centre = c.center
    # float32 componentwise: x_o relative to the camera centre, then camera coordinates
    rel = [xo[k] - np.float32(centre[k]) for k in range(3)]
    R = np.asarray(c.R, dtype=np.float32)
    pc = [R[k, 0] * rel[0] + R[k, 1] * rel[1] + R[k, 2] * rel[2] for k in range(3)]
    front = pc[2] > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.float32(c.fx) * pc[0] / pc[2] + np.float32(c.cx)
        vv = np.float32(c.fy) * pc[1] / pc[2] + np.float32(c.cy)
    ok = np.flatnonzero(front & (u >= 0) & (u < c.width) & (vv >= 0) & (vv < c.height))
    if len(ok) == 0:
        return None
    ray = np.stack([rel[k][ok] for k in range(3)], axis=1)
    length = np.sqrt(np.einsum("ij,ij->i", ray, ray))
    ray /= np.maximum(length, np.float32(1e-30))[:, None]
    # an any-hit query first (several times cheaper); the first hit only where blocked
    blocked = np.flatnonzero(proxy.occluded(np.broadcast_to(centre, ray.shape), ray,
                                            t_max=np.maximum(length - off, 0)))
    occ = np.zeros(len(ok), dtype=np.float32)
    if len(blocked):
        hi = proxy.intersect(centre, ray[blocked])
        t = np.where(hi.hit, hi.t, length[blocked])
        occ[blocked] = np.maximum(length[blocked] - t, 0)
    # eq. 4.1 with p_i(x_o) on the same ray: ||x_o - p_i|| = |x_o - C_i| - t_i
    cos = _dot3(ray, d32)
    wts = 1.0 / ((occ.astype(np.float64) / unit) ** 2 * (1.0 + cos) ** 2 + eps)
    return ok, np.stack([u[ok], vv[ok]], axis=1), wts.astype(np.float32)


#: the other views an RGB shadow image reads by default: the nearest cameras. The thesis
#: reads all. The bench and training scenes have at most 16 views and lund 29, so their
#: figures are the same either way; a 300-view capture would otherwise decode 299 images
#: for each view it relights
RGB_SHADOW_MAX_VIEWS = 32


class RGBShadowParams(SunParams):
    include_self: bool = Field(False, description="also reproject into the view itself")
    max_views: int | None = Field(RGB_SHADOW_MAX_VIEWS, ge=1, description="reproject into "
                                  "only this many other views nearest to the view "
                                  "(None: all)")


class RGBShadowBuffer(BufferGenerator):
    """RGB shadow image of eq. 4.1 for a sun direction: (H, W, 5), RGB_SHADOW_CHANNELS.
    Depends on every view's camera and image (the whole scene)."""

    name = "rgb_shadow"
    summary = "RGB shadow image (eq. 4.1) with distance-ratio and confidence (sun_relight)"
    channels = RGB_SHADOW_CHANNELS
    depends_on = ("camera", "proxy", "scene")
    # 2: the eq. 4.1 distances in metres from mvframe.units (unscaled scenes: the camera
    # height, not extent / 50), so images cached by version 1 are not reused
    version = "2"
    Params = RGBShadowParams

    def __init__(self, companions: tuple[tuple[float, float, float], ...] = ()):
        # Suns whose images are computed in the same pass as the one asked for (their
        # other views are then decoded once) and handed out on their own ``get``.
        self._companions = tuple(RGBShadowParams(sun=c).sun for c in companions)
        self._stash: dict[tuple, np.ndarray] = {}

    def compute(self, scene: Scene, view: View, params: RGBShadowParams,
                ctx: RunContext) -> np.ndarray:
        def key(sun):
            return (id(scene), view.id, sun, params.offset, params.include_self,
                    params.max_views)

        done = self._stash.pop(key(params.sun), None)
        if done is not None:
            return done
        suns = [params.sun, *(c for c in self._companions if c != params.sun)]
        outs = rgb_shadow_images(scene, view, suns, ctx, offset=params.offset,
                                 include_self=params.include_self,
                                 max_views=params.max_views)
        for sun, out in zip(suns[1:], outs[1:], strict=True):
            self._stash[key(sun)] = out
        return outs[0]


# -- illumination buffers -------------------------------------------------------------------
def illumination_buffers(camera: Camera, geometry_buffer: np.ndarray, source_sun, target_sun,
                         up) -> np.ndarray:
    """Illumination buffers (H, W, 13), ILLUMINATION_CHANNELS (module docstring), from a
    geometry buffer (H, W, 9), two unit sun vectors (3,) and the scene up (3,)."""
    h, w = camera.height, camera.width
    g = geometry_buffer.reshape(h * w, -1)
    valid = g[:, 8] > 0
    R = np.asarray(camera.R, dtype=np.float64)
    frame = (np.asarray(up, dtype=np.float64),)
    out = np.zeros((h * w, len(ILLUMINATION_CHANNELS)), dtype=np.float32)
    n = g[:, 3:6]
    for k in range(3):
        out[:, 8 + k] = _dot3(n, R[k].astype(np.float32))
    v = g[:, 0:3] - np.asarray(camera.center, dtype=np.float32)[None, :]
    v /= np.maximum(np.sqrt(np.einsum("ij,ij->i", v, v)), np.float32(1e-30))[:, None]
    vn = np.einsum("ij,ij->i", v, n)
    for k, sun in enumerate((source_sun, target_sun)):
        sd = _unit_sun(sun)
        out[:, k] = elevation_of(frame, sd) / 90.0
        out[:, 2 + 3 * k: 5 + 3 * k] = R @ sd
        # v . (l - 2 (l . n) n) with l = -sun, the incoming sun ray
        l_in = (-sd).astype(np.float32)
        out[:, 11 + k] = _dot3(v, l_in) - 2.0 * _dot3(n, l_in) * vn
    out[~valid, 8:] = 0.0
    return out.reshape(h, w, -1)


class IlluminationParams(Params):
    source_sun: tuple[float, float, float] = Field(description="unit world vector, source sun")
    target_sun: tuple[float, float, float] = Field(description="unit world vector, target sun")
    up: tuple[float, float, float] | None = Field(
        None, description="scene up for the elevations (default: scene.up; "
        "relight_inputs passes it so it is part of the cache key)")

    @field_validator("source_sun", "target_sun")
    @classmethod
    def _unit(cls, v: tuple[float, float, float]) -> tuple[float, float, float]:
        return tuple(float(x) for x in _unit_sun(v))  # type: ignore[return-value]


class IlluminationBuffer(BufferGenerator):
    """Illumination buffers of 4.3.3 for a source/target sun pair: (H, W, 13)."""

    name = "relight_illumination"
    summary = "sun elevations and directions, normals, reflection buffers (sun_relight)"
    channels = ILLUMINATION_CHANNELS
    depends_on = ("camera", "proxy")
    Params = IlluminationParams

    def compute(self, scene: Scene, view: View, params: IlluminationParams,
                ctx: RunContext) -> np.ndarray:
        _require_proxy(scene)
        g = ctx.buffers().get(ViewGeometryBuffer, scene, view).data
        up = params.up if params.up is not None else scene.up
        return illumination_buffers(view.camera, g, params.source_sun, params.target_sun, up)


#: The generators this module contributes (for the plugin's ``mvframe_buffer_generators``).
BUFFER_GENERATORS = (ViewGeometryBuffer, ShadowMaskBuffer, RGBShadowBuffer, IlluminationBuffer)


# -- what the network consumes ----------------------------------------------------------------
def relight_inputs(scene: Scene, view: View, source_sun, target_sun, ctx: RunContext, *,
                   grey_shadows: bool = False, image: np.ndarray | None = None,
                   offset: float = DEFAULT_OFFSET) -> dict[str, np.ndarray]:
    """Every input of the relighting network for one view (keys, shapes and channels in the
    module docstring), each buffer through the run's buffer cache.

    ``source_sun``, ``target_sun``: (3,) world vectors towards the sun, above the horizon.
    ``image`` overrides ``view.image()`` (a novel view rendered by IBR). ``grey_shadows``:
    the RGB shadow images are the plain masks repeated over their 5 channels."""
    _require_proxy(scene)
    frame = sun_frame(scene)
    src = check_above_horizon(frame, source_sun, "source sun")
    tgt = check_above_horizon(frame, target_sun, "target sun")
    cache = ctx.buffers()
    g = cache.get(ViewGeometryBuffer, scene, view).data
    img = view.image() if image is None else np.asarray(image, dtype=np.float32)
    rgb_gen = RGBShadowBuffer(companions=(tuple(tgt),))  # both suns in one pass
    out: dict[str, np.ndarray] = {"image": img, "valid": g[..., 8].copy()}
    for key, s in (("src", src), ("tgt", tgt)):
        p = {"sun": tuple(s), "offset": offset}
        mask = cache.get(ShadowMaskBuffer, scene, view, p).data[..., 0]
        out[f"shadow_{key}"] = mask
        if grey_shadows:
            out[f"rgb_shadow_{key}"] = np.repeat(mask[..., None], len(RGB_SHADOW_CHANNELS),
                                                 axis=-1)
        else:
            out[f"rgb_shadow_{key}"] = cache.get(rgb_gen, scene, view, p).data
    out["illumination"] = cache.get(
        IlluminationBuffer, scene, view,
        {"source_sun": tuple(src), "target_sun": tuple(tgt), "up": tuple(frame.up)}).data
    return out


# -- the "proxy shadows" baseline ---------------------------------------------------------------
def lit_shadow_ratio(image: np.ndarray, shadow_src: np.ndarray,
                     valid: np.ndarray | None = None, min_pixels: int = 16) -> float:
    """Global lit/shadow luminance ratio of an image (H, W, 3) from its source shadow mask
    (H, W; 1 lit): median luminance of lit pixels over that of shadowed pixels (only where
    ``valid``, when given), at least 1. ``DEFAULT_LIT_SHADOW_RATIO`` when either set has
    fewer than ``min_pixels`` pixels or the shadowed median is 0."""
    lum = imageio.luminance(image)
    m = np.asarray(shadow_src) > 0.5
    ok = np.ones_like(m) if valid is None else (np.asarray(valid) > 0.5)
    lit, sh = lum[m & ok], lum[~m & ok]
    if len(lit) < min_pixels or len(sh) < min_pixels:
        return DEFAULT_LIT_SHADOW_RATIO
    ms = float(np.median(sh))
    if ms <= 0:
        return DEFAULT_LIT_SHADOW_RATIO
    return max(1.0, float(np.median(lit)) / ms)


def apply_proxy_shadows(image: np.ndarray, shadow_src: np.ndarray, shadow_tgt: np.ndarray,
                        ratio: float | None = None,
                        valid: np.ndarray | None = None) -> np.ndarray:
    """The "proxy shadows" baseline: brighten source-shadow pixels and darken target-shadow
    pixels by a global lit/shadow ratio r (default :func:`lit_shadow_ratio` of the image).

    With irradiance sky + s * sun (s = mask value, 1 lit) and r = (sky + sun) / sky, a pixel
    is multiplied by ``(1 + t (r - 1)) / (1 + s (r - 1))`` (s source, t target mask, soft
    masks allowed): x r where only the source shadows it, / r where only the target does.
    image (H, W, 3), masks (H, W) 1 lit; returns (H, W, 3) float32."""
    img = np.asarray(image, dtype=np.float32)
    if ratio is None:
        ratio = lit_shadow_ratio(img, shadow_src, valid)
    if not math.isfinite(ratio) or ratio <= 0:
        raise ValueError(f"ratio must be positive, got {ratio}")
    s = np.clip(np.asarray(shadow_src, dtype=np.float32), 0, 1)
    t = np.clip(np.asarray(shadow_tgt, dtype=np.float32), 0, 1)
    r = np.float32(ratio - 1.0)
    return img * ((1 + t * r) / (1 + s * r))[..., None]
