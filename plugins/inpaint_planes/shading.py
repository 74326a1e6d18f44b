"""What the removed objects did to the light around them, undone (beyond chapter 3).

A parked car darkens the road around it: it hides part of the sky from the ground near
it, and in the sun it casts a shadow. Chapter 3 removes the car and keeps both, so every
view still shows a dark halo and every fill copies it: the road under the car is
synthesised from the darkened road beside it. The object-free truth our benches score
against has neither, and a user expects neither.

The model is Lambertian. A surface of albedo a, with sun visibility s in {0, 1}, cosine
c = max(0, n . l) and light E from its hemisphere (in units of the sky's), has radiance

    I = a (k s c + E)

where k is the ratio of the sun's irradiance to the sky's, per colour channel. Over
cosine-weighted rays, E counts 1 for a ray that reaches the sky, beta for one that meets
the scene (the light its surfaces send back, :func:`bounce_ratio`), and 0 for one that
meets a removed object first. Removing the object changes s and E but not a, so each
source pixel outside the masks is multiplied by

    G = (k s' c + E') / (k s c + E)

with s, E computed with the proxy (the object in it) and s', E' with the cleaned proxy of
3.4.3.3 (the object's faces removed). E and E' come from the same rays, on a grid of
every :data:`AO_STRIDE`-th pixel within :data:`AO_REACH_M` of the removed faces, smoothed
and interpolated; s and s' are per pixel. G is clipped to [1, :data:`MAX_GAIN`], since
removing an occluder only adds light. Where G would exceed :data:`FILL_GAIN`, the object
took too much of the light for the correction to be trusted, and the pixel is filled with
the selection instead. k is estimated once per scene from sunlit and shadowed ground
outside the masks (:func:`sun_sky_ratio`).

The fill is only as good as the proxy's picture of the scene's light, and k tests it: where
the ground the proxy lets the sun reach is hardly brighter than the ground it shades (k
below :data:`TRUST_K` in luminance, or not measurable), something the proxy lacks shades
the scene (street23_rec: the road lies in the shadow of houses behind the cameras, which no
view shows, and the proxy lets the sun through them): the object's predicted shadow falls
on ground the sun does not reach anyway, and the fill there cost about 1 dB
(docs/benchmarks.md, issue 6, session 25). There G is applied, clipped, and nothing is
filled.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np

import mvframe

from .planes import Plane
from .resampling import masked_gaussian

#: the editor's --shadows: what is done about the removed objects' shadows ('auto':
#: 'remove' where the scene's lighting has a sun, 'contact' otherwise)
Shadows = Literal["auto", "keep", "contact", "remove"]

#: how far from the removed geometry the sky occlusion is recomputed, metres
AO_REACH_M = 2.5
#: the sky occlusion is sampled every AO_STRIDE pixels, then interpolated
AO_STRIDE = 4
#: cosine-weighted rays per sample
AO_RAYS = 96
#: ray origins leave the surface by this much, metres
OFFSET_M = 0.02
#: the most a pixel is brightened
MAX_GAIN = 4.0
#: pixels the model would brighten more than this are filled with the selection instead
FILL_GAIN = 1.5
#: ... only where the sun-to-sky ratio measured from the images is at least this (in
#: luminance): the sun, where the proxy says it reaches, brighter than the sky
TRUST_K = 1.0
#: sun-to-sky ratio where the scene shows no sunlit and shadowed ground to measure it
DEFAULT_K = 3.0
#: surfaces-to-sky radiance ratio where the views show too little sky to measure it
DEFAULT_BOUNCE = 0.3


def _hemisphere(n_rays: int) -> np.ndarray:
    """``n_rays`` cosine-weighted directions about +z (Hammersley points, (N, 3))."""
    i = np.arange(n_rays)
    u1 = (i + 0.5) / n_rays
    bits = i.copy().astype(np.uint32)
    bits = ((bits << 16) | (bits >> 16)) & 0xFFFFFFFF
    bits = ((bits & 0x55555555) << 1) | ((bits & 0xAAAAAAAA) >> 1)
    bits = ((bits & 0x33333333) << 2) | ((bits & 0xCCCCCCCC) >> 2)
    bits = ((bits & 0x0F0F0F0F) << 4) | ((bits & 0xF0F0F0F0) >> 4)
    bits = ((bits & 0x00FF00FF) << 8) | ((bits & 0xFF00FF00) >> 8)
    u2 = bits.astype(np.float64) / 2.0 ** 32
    r = np.sqrt(u1)
    phi = 2 * np.pi * u2
    return np.stack([r * np.cos(phi), r * np.sin(phi), np.sqrt(1 - u1)], -1)


def sky_light(points: np.ndarray, normals: np.ndarray, cleaned: mvframe.Proxy,
              removed: mvframe.Proxy | None, offset: float, bounce: float,
              n_rays: int = AO_RAYS, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Light from the hemisphere of ``points`` (N, 3), normals (N, 3), without and with
    the removed objects, in units of the sky's: the mean over cosine-weighted rays of 1
    for a ray that reaches the sky, ``bounce`` for one that meets the scene (the light
    its surfaces send back, relative to the sky's), 0 for one that meets a removed object
    first (a dark occluder). The same rays for both, each sample's set turned about its
    normal at random (seeded)."""
    n = len(points)
    e_clean, e_obj = np.zeros(n), np.zeros(n)
    if not n:
        return e_clean, e_obj
    rng = np.random.default_rng(seed)
    local = _hemisphere(n_rays)
    t = np.where(np.abs(normals[:, :1]) < 0.9, np.array([[1.0, 0, 0]]), np.array([[0, 1.0, 0]]))
    b1 = np.cross(normals, t)
    b1 /= np.linalg.norm(b1, axis=1, keepdims=True)
    b2 = np.cross(normals, b1)
    ang = rng.uniform(0, 2 * np.pi, n)
    c, s = np.cos(ang)[:, None], np.sin(ang)[:, None]
    b1, b2 = c * b1 + s * b2, -s * b1 + c * b2
    origins = points + offset * normals
    chunk = max(1, 400_000 // n_rays)
    for a in range(0, n, chunk):
        sl = slice(a, min(n, a + chunk))
        d = (local[None, :, 0:1] * b1[sl, None] + local[None, :, 1:2] * b2[sl, None]
             + local[None, :, 2:3] * normals[sl, None]).reshape(-1, 3)
        o = np.repeat(origins[sl], n_rays, axis=0)
        t_c = cleaned.intersect(o, d).t
        light = np.where(np.isfinite(t_c), bounce, 1.0)
        e_clean[sl] = light.reshape(-1, n_rays).mean(axis=1)
        if removed is not None:
            t_o = removed.intersect(o, d).t
            light = np.where(t_o < t_c, 0.0, light)
        e_obj[sl] = light.reshape(-1, n_rays).mean(axis=1)
    return e_clean, e_obj


def sun_visible(points: np.ndarray, normals: np.ndarray, sun: np.ndarray,
                occluder: mvframe.Proxy | None, offset: float) -> np.ndarray:
    """Whether each point sees the sun past ``occluder`` (all True for None)."""
    if occluder is None or not len(points):
        return np.ones(len(points), bool)
    o = points + offset * normals
    return ~occluder.occluded(o, np.broadcast_to(sun, o.shape).copy())


@dataclass(frozen=True)
class Correction:
    """What every view's correction shares: the sun direction (towards the sun, world),
    the sun-to-sky ratio per channel, the geometry with and without the objects."""

    sun: np.ndarray
    k: np.ndarray
    cleaned: mvframe.Proxy
    removed: mvframe.Proxy
    offset: float
    reach: float
    bounce: float
    fill: bool = True  # whether pixels over FILL_GAIN are filled (else only brightened)


def _view_points(cleaned: mvframe.Proxy, cam: mvframe.Camera):
    depth, normals = cleaned.render_depth(cam, with_normals=True)
    h, w = depth.shape
    ok = np.isfinite(depth)
    cols, rows = np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5)
    uv = np.stack([cols, rows], -1).reshape(-1, 2)
    X = cam.unproject(uv, np.where(ok, depth, 1.0).reshape(-1)).reshape(h, w, 3)
    return X, normals.astype(np.float64), ok


@dataclass(frozen=True)
class ViewSample:
    """A view seen through the cleaned proxy: its points X (H, W, 3), normals N (H, W, 3),
    where it has surface (H, W) and its image (linear RGB), for the scene-wide ratios."""

    view: mvframe.View
    X: np.ndarray
    N: np.ndarray
    ok: np.ndarray
    image: np.ndarray


def sample_views(scene: mvframe.Scene, cleaned: mvframe.Proxy, views: int = 6) -> list[ViewSample]:
    """Up to ``views`` views, evenly spread, each rendered once through the cleaned proxy
    (both :func:`bounce_ratio` and :func:`sun_sky_ratio` read them)."""
    step = max(1, len(scene) // views)
    out = []
    for v in scene.views[::step][:views]:
        X, N, ok = _view_points(cleaned, v.camera)
        out.append(ViewSample(v, X.astype(np.float32), N.astype(np.float32), ok, v.image()))
    return out


def bounce_ratio(scene: mvframe.Scene, samples: list[ViewSample]) -> float:
    """The light the scene's surfaces send back relative to the sky's, from the images:
    the median luminance of the pixels where the cleaned proxy has surface over the median
    luminance of the sky (pixels without surface whose ray points above the horizon), in
    [0, 1]; :data:`DEFAULT_BOUNCE` where the views show too little of either."""
    up = np.asarray(scene.up, float) / np.linalg.norm(scene.up)
    geo, sky = [], []
    for smp in samples:
        _, d = smp.view.camera.rays()
        lum = mvframe.imageio.luminance(smp.image)
        above = (d.reshape(smp.ok.shape + (3,)) @ up) > 0.05
        geo.append(lum[smp.ok]), sky.append(lum[~smp.ok & above])
    g, k = np.concatenate(geo), np.concatenate(sky)
    if len(g) < 1000 or len(k) < 1000:
        return DEFAULT_BOUNCE
    return float(np.clip(np.median(g) / max(np.median(k), 1e-6), 0.0, 1.0))


def sun_sky_ratio(scene: mvframe.Scene, masks: dict[str, np.ndarray], cleaned: mvframe.Proxy,
                  sun: np.ndarray, offset: float, bounce: float,
                  samples: list[ViewSample] | None = None, per_view: int = 1500,
                  seed: int = 0) -> tuple[np.ndarray, bool]:
    """k of the module's model, per channel, from the ground of the sampled views
    (:func:`sample_views`, made here if not given): a sample of ``per_view`` pixels outside
    the masks whose cleaned-proxy normal is within 25 degrees of up, sunlit ones
    (c > 0.3) against shadowed ones. Both sets have the same albedos on the whole, so k is
    where median(I / (k c + E)) over the sunlit equals median(I / E) over the shadowed
    (bisection; monotone in k). Returns k and whether it was measured: :data:`DEFAULT_K`
    and False where either set has under 100 pixels."""
    rng = np.random.default_rng(seed)
    up = np.asarray(scene.up, float) / np.linalg.norm(scene.up)
    if samples is None:
        samples = sample_views(scene, cleaned)
    I_all, c_all, V_all, s_all = [], [], [], []
    for smp in samples:
        X, N, ok = smp.X, smp.N, smp.ok
        m = masks.get(smp.view.id)
        sel = ok & (N @ up > np.cos(np.radians(25)))
        if m is not None:
            sel &= ~m
        idx = np.flatnonzero(sel.reshape(-1))
        if not len(idx):
            continue
        idx = rng.choice(idx, min(per_view, len(idx)), replace=False)
        P, Nn = X.reshape(-1, 3)[idx], N.reshape(-1, 3)[idx]
        img = smp.image.reshape(-1, 3)[idx]
        c = np.maximum(0.0, Nn @ sun)
        s = sun_visible(P, Nn, sun, cleaned, offset) & (c > 0)
        V, _ = sky_light(P, Nn, cleaned, None, offset, bounce, n_rays=48, seed=seed)
        I_all.append(img), c_all.append(c), V_all.append(V), s_all.append(s)
    if not I_all:
        return np.full(3, DEFAULT_K), False
    img, c, V, s = (np.concatenate(a) for a in (I_all, c_all, V_all, s_all))
    lit = s & (c > 0.3) & (V > 0.05)
    sh = ~s & (V > 0.05)
    if lit.sum() < 100 or sh.sum() < 100:
        return np.full(3, DEFAULT_K), False
    k = np.empty(3)
    for ch in range(3):
        target = np.median(img[sh, ch] / V[sh])
        lo, hi = 0.0, 50.0
        for _ in range(40):
            mid = 0.5 * (lo + hi)
            if np.median(img[lit, ch] / (mid * c[lit] + V[lit])) > target:
                lo = mid
            else:
                hi = mid
        k[ch] = 0.5 * (lo + hi)
    return k, True


def fill_trusted(k: np.ndarray, measured: bool) -> bool:
    """Whether the model's fill (:data:`FILL_GAIN`) may be used with the sun-to-sky ratio
    ``k`` (per channel; ``measured``: from the images, not :data:`DEFAULT_K`): the module's
    docstring."""
    return measured and float(mvframe.imageio.luminance(np.asarray(k, np.float32))) >= TRUST_K


def view_gain(view: mvframe.View, mask: np.ndarray | None, light: Correction,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray] | None:
    """The gain G (H, W, 3) of the module's model for one view, and where it would exceed
    :data:`FILL_GAIN` (H, W) bool: there the object took too much of the light (the road
    seen under a car) for the correction to be trusted, and the pixels are better filled
    (none with ``light.fill`` False). None where G is 1 everywhere (no removed geometry
    near anything the view sees)."""
    cam = view.camera
    X, N, ok = _view_points(light.cleaned, cam)
    h, w = ok.shape
    src = ok if mask is None else ok & ~mask
    if not src.any():
        return None
    from scipy.spatial import cKDTree

    tree = cKDTree(light.removed.vertices)
    # the object's cast shadow: sun rays from every source point against its faces
    idx = np.flatnonzero(src.reshape(-1))
    P, Nn = X.reshape(-1, 3)[idx], N.reshape(-1, 3)[idx]
    cos = np.maximum(0.0, Nn @ light.sun)
    facing = cos > 0
    shadowed_by_obj = np.zeros(len(idx), bool)
    if facing.any():
        f = np.flatnonzero(facing)
        shadowed_by_obj[f] = ~sun_visible(P[f], Nn[f], light.sun, light.removed, light.offset)
    near = np.isfinite(tree.query(P, distance_upper_bound=light.reach)[0])
    zone = near | shadowed_by_obj
    if not zone.any():
        return None
    # sun visibility without the object, where it matters
    s_clean = np.zeros(len(idx), bool)
    zf = np.flatnonzero(zone & facing)
    s_clean[zf] = sun_visible(P[zf], Nn[zf], light.sun, light.cleaned, light.offset)
    s_obj = s_clean & ~shadowed_by_obj
    # the hemisphere's light on a coarse grid of the zone, with and without the object
    zone_img = np.zeros(h * w, bool)
    zone_img[idx[zone]] = True
    zone_img = zone_img.reshape(h, w)
    st = AO_STRIDE
    gh, gw = (h + st - 1) // st, (w + st - 1) // st
    gr, gc = np.meshgrid(np.minimum(np.arange(gh) * st + st // 2, h - 1),
                         np.minimum(np.arange(gw) * st + st // 2, w - 1), indexing="ij")
    gsel = zone_img[gr, gc]
    V_clean_g = np.ones((gh, gw))
    V_obj_g = np.ones((gh, gw))
    if gsel.any():
        pr, pc = gr[gsel], gc[gsel]
        Vc, Vo = sky_light(X[pr, pc], N[pr, pc], light.cleaned, light.removed,
                           light.offset, light.bounce, seed=seed)
        V_clean_g[gsel], V_obj_g[gsel] = Vc, Vo
    ratio_g = np.where(gsel, V_obj_g / np.maximum(V_clean_g, 1e-3), 1.0)
    # smoothed from the sampled cells, NaN where none is near
    ratio_g = masked_gaussian(ratio_g, gsel, 1.0, min_weight=1e-3)
    Vc_g = masked_gaussian(V_clean_g, gsel, 1.0, min_weight=1e-3)
    ratio = cv2.resize(np.nan_to_num(ratio_g, nan=1.0).astype(np.float32), (w, h),
                       interpolation=cv2.INTER_LINEAR)
    Vc_full = cv2.resize(np.nan_to_num(Vc_g, nan=1.0).astype(np.float32), (w, h),
                         interpolation=cv2.INTER_LINEAR)
    # per pixel: G = (k s' c + E') / (k s c + E), E = E' * ratio (Vc is E', Vo is E)
    zi = idx[zone]
    Vc = np.maximum(Vc_full.reshape(-1)[zi].astype(np.float64), 0.02)
    Vo = Vc * np.clip(ratio.reshape(-1)[zi], 0.0, 1.0)
    c = cos[zone]
    sc = s_clean[zone].astype(np.float64)
    so = s_obj[zone].astype(np.float64)
    k = light.k[None, :]
    num = k * (sc * c)[:, None] + Vc[:, None]
    den = k * (so * c)[:, None] + Vo[:, None]
    g = num / np.maximum(den, 1e-3)
    over = np.zeros(h * w, bool)
    if light.fill:
        over[zi] = g.max(axis=1) > FILL_GAIN
    G = np.ones((h * w, 3))
    G[zi] = np.clip(g, 1.0, MAX_GAIN)
    G = G.reshape(h, w, 3)
    # a hard proxy shadow edge against a soft real one: soften the gain a little
    G = np.stack([cv2.GaussianBlur(G[..., ch].astype(np.float32), (0, 0), 1.5)
                  for ch in range(3)], -1)
    G = np.where(src[..., None], G, 1.0)
    over = over.reshape(h, w) & src
    if not (G > 1.01).any() and not over.any():
        return None
    return G, over


@dataclass(frozen=True)
class ShadeTask:
    """One view's correction, for the executor."""

    view: mvframe.View
    mask: np.ndarray | None
    light: Correction
    seed: int


def shade_view(t: ShadeTask) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The view's image with the removed objects' shadow and sky occlusion undone (linear
    RGB), the pixels it brightened by more than 2 %, and those too dark to brighten
    (to be filled with the selection); None if unchanged."""
    res = view_gain(t.view, t.mask, t.light, t.seed)
    if res is None:
        return None
    G, over = res
    return (t.view.image() * G).astype(np.float32), (G > 1.02).any(-1) & ~over, over


# -- the contact shadow --------------------------------------------------------------------
#
# Under and beside a parked car the road gets almost no light: the body hides the sky a
# hand's breadth above it. Every view shows a black band below the car, outside its mask;
# chapter 3 keeps it, and it is what the fill copies into the hole and what the other
# views lend to it. An MVS proxy has the car's shape too poorly for the model above to
# see it: on street16_rec4's v004, within 0.3 m of the cars, the road is 0.54 times as
# bright in the input as in the object-free truth, and the model on the reconstructed
# proxy predicts 0.92 (docs/inpaint.md).
#
# The band is found from the images, where the geometry only says where to look: ground
# (the ground plane, or no cleaned surface at all where the ray meets the ground) within
# CONTACT_REACH_M of the removed objects' footprint, darker than CONTACT_RATIO of the
# darkest ground (CONTACT_PERCENTILE) around it, between 2 and 4 reaches away. The
# reference is the ring's darkest ground, not its typical one, so a shadow the scene casts
# anyway is never taken for the object's: only what is darker than any shadow there is.
# Those pixels, in the regions that touch the view's target, join it and are filled with
# the rest.

#: how far from the removed objects' footprint (on the ground) the contact shadow is sought
CONTACT_REACH_M = 0.75
#: a pixel is the objects' contact shadow below this share of the reference (linear light)
CONTACT_RATIO = 0.45
#: the reference: this percentile of the ground's luminance 2 to 4 reaches from the objects
CONTACT_PERCENTILE = 2.0
#: the removed vertices that make the footprint: at most this high above the ground
CONTACT_HEIGHT_M = 1.5
#: the ground off the plane by at most this much still counts as ground, metres
CONTACT_NEAR_M = 0.2
#: fewer reference pixels than this: no contact shadow is sought in the view
CONTACT_MIN_RING = 500


@dataclass(frozen=True)
class ContactTask:
    """One view's contact-shadow search, for the executor: the view (its image as the
    later stages read it), its target, the ground plane, the cleaned proxy, the removed
    objects' footprint (:func:`footprint`) and the lengths of the module's constants in
    scene units."""

    view: mvframe.View
    mask: np.ndarray | None
    ground: Plane
    cleaned: mvframe.Proxy
    footprint: np.ndarray
    reach: float
    near: float


def footprint(removed: mvframe.Proxy, ground: Plane, height: float) -> np.ndarray:
    """The removed objects' vertices within ``height`` of the ground plane, in its plane
    coordinates (K, 2) (:meth:`Plane.to_plane_coords`)."""
    V = removed.vertices
    return ground.to_plane_coords(V[np.abs(ground.distance(V)) <= height])


def _ground_pixels(cam: mvframe.Camera, g: Plane, cleaned: mvframe.Proxy,
                   mask: np.ndarray | None, near: float):
    """The view's pixels that see the ground: the ray meets the plane ``g`` and the cleaned
    proxy's point is within ``near`` of it or missing, outside ``mask``. Returns (rows,
    cols, G (N, 3) the rays' ground points, X (H, W, 3) the proxy points, ok (H, W) where
    the proxy has one) or None (no such pixel); the contact and cast rules' shared start."""
    h, w = cam.height, cam.width
    origin, dirs = cam.rays()
    s = g.intersect_rays(origin, dirs)  # inf where the ray misses the ground
    depth = cleaned.render_depth(cam)
    ok = np.isfinite(depth)
    uv = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), -1)
    X = cam.unproject(uv, np.where(ok, depth, 1.0))
    ground = np.isfinite(s) & (~ok | (np.abs(g.distance(X)) < near))
    if mask is not None:
        ground &= ~mask
    if not ground.any():
        return None
    rows, cols = np.nonzero(ground)
    return rows, cols, origin + s[rows, cols, None] * dirs[rows, cols], X, ok


def contact_shadow(t: ContactTask) -> np.ndarray | None:
    """The pixels (H, W) bool of the view, outside its target, that the module's contact
    rule gives to the removed objects; None where there are none (or no reference).
    Only the dark regions that touch the target count: the band beside an object is seen
    below it, next to its silhouette, and a dark patch elsewhere near a stray removed
    vertex (an MVS proxy's cleaning drops a few along lund's street) is not its shadow."""
    from scipy.spatial import cKDTree

    if not len(t.footprint) or t.mask is None or not t.mask.any():
        return None
    cam, g = t.view.camera, t.ground
    h, w = cam.height, cam.width
    gp = _ground_pixels(cam, g, t.cleaned, t.mask, t.near)
    if gp is None:
        return None
    rows, cols, G, _, ok = gp
    dist = cKDTree(t.footprint).query(g.to_plane_coords(G),
                                      distance_upper_bound=4 * t.reach)[0]
    lum = cv2.GaussianBlur(mvframe.imageio.luminance(t.view.image()), (0, 0), 2.0)[rows, cols]
    ring = ok[rows, cols] & (dist > 2 * t.reach) & np.isfinite(dist)
    if ring.sum() < CONTACT_MIN_RING:
        return None
    ref = np.percentile(lum[ring], CONTACT_PERCENTILE)
    dark = (dist < t.reach) & (lum < CONTACT_RATIO * ref)
    if not dark.any():
        return None
    out = np.zeros((h, w), np.uint8)
    out[rows[dark], cols[dark]] = 1
    n, labels = cv2.connectedComponents(out, connectivity=8)
    touching = cv2.dilate(t.mask.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
    keep = np.zeros(n, bool)
    keep[np.unique(labels[touching & (out > 0)])] = True
    keep[0] = False
    out = keep[labels]
    return out if out.any() else None


# -- the removed objects' cast shadow, found in the images (with --shadows remove) ---------
# The proxy of a removed object is what MVS made of it: often its lower part and one side.
# Its sun rays then miss part of the shadow the object casts (on court32_rec about half of
# the cast-shadow pixels outside the masks, docs/benchmarks.md session 24), and those
# pixels, dark in every view that sees them, are lent to the hidden ground as they are.
# The geometry says where to look: each removed vertex stands for a column from the ground
# up to it, whose shadow is the segment from its foot to where its sun ray meets the
# ground; the union of these segments, widened by a margin, is where the objects' shadow
# can be. The images say which pixels: ground there that the object-free proxy lets the
# sun reach, darker than a share of the sunlit ground around it. Those pixels join the
# view's target and are filled with the rest.

#: the region widened by this much around the columns' shadows, metres
CAST_MARGIN_M = 0.3
#: removed vertices up to this high above the ground make columns, metres
CAST_HEIGHT_M = 4.0
#: the reference: sunlit ground within this distance of the region (outside it), metres
CAST_RING_M = 3.0
#: a pixel of the region is the objects' shadow below this share of the reference
CAST_RATIO = 0.6
#: fewer reference pixels than this: no cast shadow is sought in the view
CAST_MIN_RING = 200
#: the region's grid cell, metres (coarser where the region would need over
#: CAST_MAX_CELLS cells a side)
CAST_CELL_M = 0.05
CAST_MAX_CELLS = 4000


@dataclass(frozen=True)
class CastTask:
    """One view's cast-shadow search, for the executor: the view (its image as the later
    stages read it), its target (None: none), the ground plane, the cleaned proxy, the
    removed objects' vertices, the sun direction and the lengths of the module's constants
    (and the grid cell, the ground tolerance and the ray offset) in scene units."""

    view: mvframe.View
    mask: np.ndarray | None
    ground: Plane
    cleaned: mvframe.Proxy
    removed: np.ndarray
    sun: np.ndarray
    margin: float
    height: float
    ring: float
    cell: float
    near: float
    offset: float


def cast_region(removed: np.ndarray, ground: Plane, side: float, sun: np.ndarray,
                height: float, cell: float, pad: float):
    """Where the removed vertices' columns cast their shadows on the ground plane: a grid
    of ``cell`` in plane coordinates (rows along v, columns along u), ``pad`` beyond the
    shadows (coarser where that would take over :data:`CAST_MAX_CELLS` a side). Returns
    (origin (2,), cell, grid (R, C) bool) or None (no vertex, or the sun at or below the
    ground's horizon). ``side``: +1 or -1, the side of the ground's normal the
    cameras are on (above the ground)."""
    n = side * ground.normal
    dn = float(n @ sun)
    if dn <= 1e-3 or not len(removed):
        return None
    h = side * ground.distance(removed)
    sel = (h > 0) & (h <= height)
    V, h = removed[sel], h[sel]
    if not len(V):
        return None
    foot = ground.to_plane_coords(V - h[:, None] * n)
    tip = ground.to_plane_coords(V - (h / dn)[:, None] * sun)
    ends = np.concatenate([foot, tip])
    origin = ends.min(0) - pad
    span = ends.max(0) + pad - origin
    cell = max(cell, float(span.max()) / CAST_MAX_CELLS)
    shape = np.ceil(span / cell).astype(int) + 1
    grid = np.zeros((shape[1], shape[0]), bool)
    steps = int(np.ceil(np.max(np.linalg.norm(tip - foot, axis=1)) / cell)) + 1
    t = np.linspace(0.0, 1.0, steps)
    chunk = max(1, 2_000_000 // steps)  # segment points at a time: bounded memory
    for a in range(0, len(V), chunk):
        f, e = foot[a:a + chunk], tip[a:a + chunk]
        pts = (f[:, None] + t[None, :, None] * (e - f)[:, None]).reshape(-1, 2)
        ij = np.floor((pts - origin) / cell).astype(int)
        grid[ij[:, 1], ij[:, 0]] = True
    return origin, cell, grid


def sun_past_objects(origins: np.ndarray, sun: np.ndarray, cleaned: mvframe.Proxy,
                     removed: np.ndarray, near: float, offset: float,
                     rounds: int = 3) -> np.ndarray:
    """Whether each origin (N, 3) sees the sun past the cleaned proxy, where a hit within
    ``near`` of a removed vertex (N, 3) does not count: the cleaning leaves a few of an
    MVS object's faces, and their shadow is the object's. The ray goes on past such hits,
    at most ``rounds`` times (then it counts as lit)."""
    from scipy.spatial import cKDTree

    lit = np.ones(len(origins), bool)
    if not len(origins):
        return lit
    tree = cKDTree(removed) if len(removed) else None
    o = np.asarray(origins, np.float64).copy()
    todo = np.arange(len(o))
    d = np.broadcast_to(sun, (len(o), 3))
    for _ in range(rounds):
        tt = cleaned.intersect(o[todo], d[todo]).t.astype(np.float64)
        hit = np.isfinite(tt)
        todo, tt = todo[hit], tt[hit]
        if not len(todo):
            break
        X = o[todo] + tt[:, None] * d[todo]
        close = np.zeros(len(todo), bool) if tree is None else \
            np.isfinite(tree.query(X, distance_upper_bound=near)[0])
        lit[todo[~close]] = False
        todo = todo[close]
        o[todo] = X[close] + offset * d[todo]
    return lit


def cast_shadow(t: CastTask) -> np.ndarray | None:
    """The pixels (H, W) bool of the view, outside its target, that the module's cast rule
    gives to the removed objects' shadow; None where there are none (or no reference)."""
    cam, g = t.view.camera, t.ground
    side = 1.0 if float(g.distance(np.asarray(cam.center, float))) >= 0 else -1.0
    reg = cast_region(t.removed, g, side, t.sun, t.height, t.cell, t.margin + t.ring)
    if reg is None:
        return None
    origin, cell, grid = reg
    # distance (scene units) of every cell from the columns' shadows
    dist = cv2.distanceTransform((~grid).astype(np.uint8), cv2.DIST_L2, 5) * cell
    h, w = cam.height, cam.width
    gp = _ground_pixels(cam, g, t.cleaned, t.mask, t.near)
    if gp is None:
        return None
    rows, cols, G, X, ok = gp
    ij = np.floor((g.to_plane_coords(G) - origin) / cell).astype(int)
    inside = (ij[:, 0] >= 0) & (ij[:, 1] >= 0) & (ij[:, 0] < grid.shape[1]) & \
        (ij[:, 1] < grid.shape[0])
    d = np.full(len(rows), np.inf)
    d[inside] = dist[ij[inside, 1], ij[inside, 0]]
    near = d <= t.margin + t.ring
    if not near.any():
        return None
    rows, cols, d = rows[near], cols[near], d[near]
    P = np.where(ok[rows, cols, None], X[rows, cols], G[near])
    lit = sun_past_objects(P + t.offset * side * g.normal, t.sun, t.cleaned, t.removed,
                           t.margin, t.offset)
    lum = cv2.GaussianBlur(mvframe.imageio.luminance(t.view.image()), (0, 0), 1.0)[rows, cols]
    ring = lit & (d > t.margin)
    if ring.sum() < CAST_MIN_RING:
        return None
    ref = float(np.median(lum[ring]))
    dark = lit & (d <= t.margin) & (lum < CAST_RATIO * ref)
    if not dark.any():
        return None
    out = np.zeros((h, w), bool)
    out[rows[dark], cols[dark]] = True
    return out
