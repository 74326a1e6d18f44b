"""Ground truth computed on the true mesh with the core ray caster: sun directions and their
az/el convention, per-pixel instance ids, and sun shadow masks.

Sun convention (synthetic world, +z up): azimuth in degrees from +x towards +y, elevation
in degrees above the horizontal plane z = 0; the direction is the unit vector from the
scene towards the sun, ``(cos el cos az, cos el sin az, sin el)``.
"""

from __future__ import annotations

import numpy as np

from mvframe import Camera, Proxy

#: Offset (metres) of shadow-ray origins along the surface normal, against self-hits.
SHADOW_EPS = 2e-3


def sun_vector(azimuth_deg: float, elevation_deg: float) -> np.ndarray:
    """Unit vector towards the sun (3,) for the documented az/el convention."""
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def sun_angles(direction: np.ndarray) -> tuple[float, float]:
    """``(azimuth, elevation)`` in degrees of a unit vector (inverse of :func:`sun_vector`)."""
    d = np.asarray(direction, dtype=np.float64)
    d = d / np.linalg.norm(d)
    return (float(np.degrees(np.arctan2(d[1], d[0])) % 360.0),
            float(np.degrees(np.arcsin(np.clip(d[2], -1, 1)))))


def sun_positions(rng: np.random.Generator, k: int,
                  first_azimuth: tuple[float, float] = (0.0, 360.0),
                  first_elevation: tuple[float, float] = (30.0, 55.0),
                  ) -> list[tuple[float, float]]:
    """``k`` (azimuth, elevation) pairs spread over the sky: azimuths evenly spaced with
    jitter from a start drawn in ``first_azimuth`` (degrees), elevations stratified in
    [12, 70] degrees by a golden-ratio sequence; the first (the composited sun) has its
    elevation drawn in ``first_elevation``."""
    az0 = rng.uniform(*first_azimuth)
    step = 360.0 / k
    out = []
    u = rng.uniform()
    for i in range(k):
        az = (az0 + i * step + (rng.uniform(-0.25, 0.25) * step if i else 0.0)) % 360
        el = 12.0 + 58.0 * ((u + i * 0.6180339887) % 1.0)
        if i == 0:
            el = rng.uniform(*first_elevation)
        out.append((float(az), float(el)))
    return out


def visible_points(proxy: Proxy, cam: Camera):
    """What each pixel centre sees on the mesh: ``(points (H*W, 3), normals (H*W, 3) facing
    the camera, face (H*W,) -1 where nothing)``."""
    origin, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = proxy.intersect(origin, d)
    t = np.where(hits.hit, hits.t, 0.0)
    pts = origin + d * t[:, None]
    return pts, hits.normal.astype(np.float64), hits.face


def sunlit_mask(proxy: Proxy, cam: Camera, sun: np.ndarray, seen: Proxy | None = None,
                ) -> np.ndarray:
    """Ground-truth sun visibility (H, W) bool: True where the point seen through the pixel
    centre faces the sun and no geometry of ``proxy`` lies between it and the sun; False in
    cast and attached shadow. Pixels that see nothing (sky) are True. ``seen`` is the mesh
    the camera sees (default ``proxy``)."""
    pts, nrm, face = visible_points(seen or proxy, cam)
    sun = np.asarray(sun, dtype=np.float64)
    hit = face >= 0
    facing = nrm @ sun > 0
    lit = np.ones(len(face), dtype=bool)
    test = hit & facing
    lit[hit & ~facing] = False
    if test.any():
        o = pts[test] + nrm[test] * SHADOW_EPS
        blocked = proxy.occluded(o, np.broadcast_to(sun, o.shape), t_min=1e-4)
        lit[test] = ~blocked
    return lit.reshape(cam.height, cam.width)


def instance_map(proxy: Proxy, face_instance: np.ndarray, cam: Camera) -> np.ndarray:
    """Instance id (H, W) int32 of what each pixel centre sees (0: nothing)."""
    _, _, face = visible_points(proxy, cam)
    ids = np.where(face >= 0, face_instance[np.maximum(face, 0)], 0)
    return ids.reshape(cam.height, cam.width).astype(np.int32)
