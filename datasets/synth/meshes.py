"""Triangle-mesh building blocks for the procedural scenes: boxes, prisms, leaf clouds, with
texture coordinates, grouped into named parts that carry a material and an instance id.

Everything is numpy (float64 vertices, int32 faces). The world is z-up, in metres. Texture
coordinates are planar projections of world positions (see :func:`planar_uv`) scaled by the
extent of the texture, so a texture spans a whole surface and never repeats on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The 6 faces of a unit box as (corner indices, outward normal); corners are the bits xyz.
_BOX_FACES = (
    ((0, 2, 6, 4), (0, -1, 0)),  # -y ... corners with y=0
    ((1, 5, 7, 3), (0, 1, 0)),
    ((0, 1, 3, 2), (-1, 0, 0)),
    ((4, 6, 7, 5), (1, 0, 0)),
    ((0, 4, 5, 1), (0, 0, -1)),
    ((2, 3, 7, 6), (0, 0, 1)),
)


@dataclass
class Part:
    """One object of the scene: a triangle mesh with its material and instance.

    ``vertices`` (V, 3) float64, ``faces`` (F, 3) int32, ``uv`` (V, 2) float32. ``kind`` is
    the object class (``ground``, ``facade``, ``tree``, ``pergola``, ``car``, ``person``...);
    ``removable`` parts are those the object-free renders leave out.
    """

    name: str
    kind: str
    material: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    removable: bool = False


class MeshBuilder:
    """Accumulates triangle pieces, each with a material, into one :class:`Part` per
    material (and instance); ``uv_frame`` maps world points to texture coordinates."""

    def __init__(self) -> None:
        self.pieces: list[tuple[np.ndarray, np.ndarray, np.ndarray, str]] = []

    def add(self, vertices: np.ndarray, faces: np.ndarray, material: str,
            uv: np.ndarray | None = None, uv_scale: tuple[float, float] = (1.0, 1.0),
            uv_origin: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> None:
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int32)
        if uv is None:
            uv = planar_uv(v, f, uv_scale, uv_origin)
        self.pieces.append((v, f, np.asarray(uv, dtype=np.float32), material))

    def box(self, lo, hi, material: str, uv_scale=(1.0, 1.0), uv_origin=(0.0, 0.0, 0.0),
            rotation: np.ndarray | None = None, pivot=None) -> None:
        v, f = box_mesh(lo, hi)
        if rotation is not None:
            p = np.asarray(pivot if pivot is not None else np.zeros(3))
            v = (v - p) @ rotation.T + p
        self.add(v, f, material, uv_scale=uv_scale, uv_origin=uv_origin)

    def parts(self, name: str, kind: str, removable: bool = False) -> list[Part]:
        """One part per material, named ``name`` (``name:material`` when several)."""
        by_mat: dict[str, list[tuple[np.ndarray, np.ndarray, np.ndarray]]] = {}
        for v, f, uv, m in self.pieces:
            by_mat.setdefault(m, []).append((v, f, uv))
        out = []
        for m, group in by_mat.items():
            v, f = merge([(a, b) for a, b, _ in group])
            uv = np.concatenate([c for _, _, c in group])
            out.append(Part(name=name, kind=kind, material=m, vertices=v, faces=f, uv=uv,
                            removable=removable))
        return out


def box_mesh(lo, hi) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box from corner ``lo`` to ``hi``: 24 vertices (flat faces), 12
    outward-facing triangles."""
    lo = np.asarray(lo, dtype=np.float64)
    hi = np.asarray(hi, dtype=np.float64)
    # corner i has x = bit 2, z = bit 1, y = bit 0 (the naming of _BOX_FACES)
    bits = np.array([[(i >> 2) & 1, i & 1, (i >> 1) & 1] for i in range(8)], dtype=np.float64)
    corners = lo + bits * (hi - lo)
    verts, faces = [], []
    for k, (quad, _n) in enumerate(_BOX_FACES):
        verts.append(corners[list(quad)])
        b = 4 * k
        faces += [(b, b + 1, b + 2), (b, b + 2, b + 3)]
    v = np.concatenate(verts)
    f = np.array(faces, dtype=np.int32)
    return v, _orient_outward(v, f, (lo + hi) / 2)


def prism_mesh(profile: np.ndarray, y0: float, y1: float) -> tuple[np.ndarray, np.ndarray]:
    """A closed prism: a convex polygon ``profile`` (N, 2) in the x-z plane extruded from
    y0 to y1 (flat side faces, capped ends), triangles facing outward."""
    p = np.asarray(profile, dtype=np.float64)
    n = len(p)
    a = np.column_stack([p[:, 0], np.full(n, y0), p[:, 1]])
    b = np.column_stack([p[:, 0], np.full(n, y1), p[:, 1]])
    verts, faces = [], []
    for i in range(n):
        j = (i + 1) % n
        base = len(verts)
        verts += [a[i], a[j], b[j], b[i]]
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    for cap in (a, b):
        base = len(verts)
        verts += list(cap)
        faces += [(base, base + i, base + i + 1) for i in range(1, n - 1)]
    v = np.array(verts)
    f = np.array(faces, dtype=np.int32)
    return v, _orient_outward(v, f, np.concatenate([a, b]).mean(0))


def cylinder_mesh(center, radius: float, z0: float, z1: float,
                  segments: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A vertical closed cylinder (a ``segments``-gon prism) around ``center`` (x, y)."""
    ang = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.column_stack([np.cos(ang), np.sin(ang)]) * radius + np.asarray(center)[:2]
    verts, faces = [], []
    for i in range(segments):
        j = (i + 1) % segments
        base = len(verts)
        verts += [[*ring[i], z0], [*ring[j], z0], [*ring[j], z1], [*ring[i], z1]]
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    for z in (z0, z1):
        base = len(verts)
        verts += [[*r, z] for r in ring]
        faces += [(base, base + i, base + i + 1) for i in range(1, segments - 1)]
    v = np.array(verts, dtype=np.float64)
    f = np.array(faces, dtype=np.int32)
    c = np.array([*np.asarray(center)[:2], (z0 + z1) / 2])
    return v, _orient_outward(v, f, c)


def leaf_cloud(rng: np.random.Generator, center, radii, count: int,
               size: float) -> tuple[np.ndarray, np.ndarray]:
    """``count`` randomly oriented triangles of about ``size`` metres scattered in an
    ellipsoid (thin occluders: a tree crown)."""
    c = np.asarray(center, dtype=np.float64)
    d = rng.normal(size=(count, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = rng.uniform(0.25, 1.0, size=(count, 1)) ** (1 / 3)
    centres = c + d * r * np.asarray(radii)
    e1 = rng.normal(size=(count, 3))
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(e1, rng.normal(size=(count, 3)))
    e2 /= np.linalg.norm(e2, axis=1, keepdims=True)
    s = size * rng.uniform(0.6, 1.4, size=(count, 1))
    v = np.stack([centres + e1 * s, centres - 0.5 * e1 * s + 0.866 * e2 * s,
                  centres - 0.5 * e1 * s - 0.866 * e2 * s], axis=1).reshape(-1, 3)
    f = np.arange(3 * count, dtype=np.int32).reshape(-1, 3)
    return v, f


def planar_uv(v: np.ndarray, f: np.ndarray, scale=(1.0, 1.0),
              origin=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Texture coordinates (V, 2) by planar projection along each vertex's face's dominant
    normal axis: vertical faces use (horizontal coordinate, z), horizontal ones (x, y);
    divided by ``scale`` (the texture's extent in metres). Vertices shared between faces of
    different orientation take the last face's projection."""
    p = np.asarray(v) - np.asarray(origin)
    tri = p[f]
    n = np.abs(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]))
    axis = np.argmax(n, axis=1)
    uv = np.zeros((len(p), 2), dtype=np.float64)
    vert_axis = np.zeros(len(p), dtype=np.int64)
    vert_axis[f.reshape(-1)] = np.repeat(axis, 3)
    ax = vert_axis
    uv[:, 0] = np.where(ax == 0, p[:, 1], p[:, 0])
    uv[:, 1] = np.where(ax == 2, p[:, 1], p[:, 2])
    return (uv / np.asarray(scale, dtype=np.float64)).astype(np.float32)


def merge(meshes: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Concatenate meshes ``[(V_i, F_i)]`` into one (V, 3), (F, 3)."""
    vs, fs, off = [], [], 0
    for v, f in meshes:
        vs.append(v)
        fs.append(f + off)
        off += len(v)
    if not vs:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int32)
    return np.concatenate(vs), np.concatenate(fs).astype(np.int32)


def rotation_z(angle: float) -> np.ndarray:
    """Rotation matrix (3, 3) by ``angle`` radians about +z."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _orient_outward(v: np.ndarray, f: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """Flip triangles of a convex closed mesh so their normals point away from ``centre``."""
    tri = v[f]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    inward = np.einsum("ij,ij->i", n, tri.mean(axis=1) - centre) < 0
    f = f.copy()
    f[inward] = f[inward][:, ::-1]
    return f
