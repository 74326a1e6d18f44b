"""The Proxy: approximate scene geometry (a triangle mesh) and its ray caster.

The ray caster is Embree 4 (the library embreex ships, called directly: see ``_embree``),
built lazily on first use, fed in batches from a thread pool (the tracing loops run without
the GIL, so threads scale). Per-view depth and normal maps,
occlusion (shadow-ray) queries and visibility tests are built on :meth:`Proxy.intersect`
and :meth:`Proxy.occluded`.
"""

from __future__ import annotations

import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .camera import Camera
from .errors import SceneFormatError

#: Rays per traced batch; large enough to amortise the call, small enough to spread.
RAY_BATCH = 65536
#: Scattered rays are sorted for coherence from this many on (below, sorting costs more).
ORDER_MIN_RAYS = 16384


@dataclass
class Hits:
    """Result of :meth:`Proxy.intersect` for N rays.

    ``t`` (N,) distance along the ray (inf where missed), ``face`` (N,) triangle index (-1
    where missed), ``uv`` (N, 2) barycentric coordinates of the hit, ``normal`` (N, 3) unit
    geometric normal of the hit face turned towards the ray origin (zeros where missed;
    computed on first access).
    """

    t: np.ndarray
    face: np.ndarray
    uv: np.ndarray
    _face_normals: np.ndarray
    _directions: np.ndarray
    _normal: np.ndarray | None = None

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0

    @property
    def normal(self) -> np.ndarray:
        if self._normal is None:
            n = len(self.face)
            normal = np.zeros((n, 3), dtype=np.float32)
            hit = self.face >= 0
            if hit.any():
                nrm = self._face_normals[self.face[hit]].astype(np.float32)
                flip = np.einsum("ij,ij->i", nrm, self._directions[hit]) > 0
                nrm[flip] *= -1
                normal[hit] = nrm
            self._normal = normal
        return self._normal


class Proxy:
    """A triangle mesh with optional per-vertex colour, albedo and confidence.

    ``vertices`` (V, 3) float64, ``faces`` (F, 3) int32; ``vertex_colors``/``albedo`` (V, 3)
    float32 linear RGB; ``confidence`` (V,) float32 in [0, 1].
    """

    def __init__(self, vertices, faces, *, vertex_colors=None, albedo=None, confidence=None,
                 threads: int | None = None):
        v = np.ascontiguousarray(vertices, dtype=np.float64)
        f = np.ascontiguousarray(faces, dtype=np.int32)
        if v.ndim != 2 or v.shape[1] != 3:
            raise ValueError(f"vertices: expected (V, 3), got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3:
            raise ValueError(f"faces: expected (F, 3), got {f.shape}")
        if f.size and (f.min() < 0 or f.max() >= len(v)):
            raise ValueError("faces: vertex index out of range")
        self.vertices = v
        self.faces = f
        self.vertex_colors = _optional(vertex_colors, (len(v), 3), "vertex_colors")
        self.albedo = _optional(albedo, (len(v), 3), "albedo")
        self.confidence = _optional(confidence, (len(v),), "confidence")
        self.threads = threads
        self._scene = None
        self._lock = threading.Lock()
        self._face_normals: np.ndarray | None = None
        self._bounds: np.ndarray | None = None

    def __getstate__(self):
        # the Embree scene and the lock are rebuilt on the other side (process / Ray
        # executors pickle scenes with their proxy)
        state = dict(self.__dict__)
        state["_scene"] = None
        state.pop("_lock", None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._lock = threading.Lock()

    # -- construction and I/O --------------------------------------------------------------
    @classmethod
    def load(cls, mesh_path: str | Path, attributes_path: str | Path | None = None) -> Proxy:
        """Load a mesh file (PLY, OBJ, ... through trimesh) and optional ``.npz`` attributes
        (``confidence``, ``albedo``)."""
        import trimesh

        mesh_path = Path(mesh_path)
        try:
            m = trimesh.load(mesh_path, force="mesh", process=False)
        except Exception as exc:  # noqa: BLE001
            raise SceneFormatError(f"{mesh_path}: cannot read the proxy mesh ({exc})") from None
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            raise SceneFormatError(f"{mesh_path}: the proxy mesh has no triangles")
        colors = None
        vc = getattr(m.visual, "vertex_colors", None)
        if (m.visual is not None and m.visual.kind == "vertex" and vc is not None
                and len(vc) == len(m.vertices)):
            from .imageio import srgb_to_linear

            colors = srgb_to_linear(np.asarray(vc)[:, :3] / 255.0)
        extra = {}
        if attributes_path is not None:
            with np.load(attributes_path) as z:
                extra = {k: z[k] for k in ("albedo", "confidence") if k in z}
        return cls(m.vertices, m.faces, vertex_colors=colors, **extra)

    def save(self, mesh_path: str | Path, attributes_path: str | Path | None = None) -> None:
        """Write the mesh (PLY) and, when there are any, the extra attributes (``.npz``)."""
        import trimesh

        from .imageio import to_uint8

        kw: dict[str, Any] = {}
        if self.vertex_colors is not None:
            kw["vertex_colors"] = to_uint8(self.vertex_colors)
        m = trimesh.Trimesh(self.vertices, self.faces, process=False, **kw)
        Path(mesh_path).parent.mkdir(parents=True, exist_ok=True)
        m.export(mesh_path)
        if attributes_path is not None:
            extra = {k: getattr(self, k) for k in ("albedo", "confidence")
                     if getattr(self, k) is not None}
            np.savez_compressed(attributes_path, **extra)

    def canonical(self) -> Proxy:
        """The same surface in an order that depends on it alone: vertices sorted by x,
        then y, then z; each face rotated to start at its lowest vertex (orientation kept);
        faces sorted. A mesh built in a thread-dependent order (open3d's TSDF extraction
        lists the same vertices and faces differently run to run) then comes out identical,
        and so does whatever samples it by index (the planes' RANSAC). Vertices at the same
        coordinates keep their relative order."""
        order = np.lexsort(self.vertices.T[::-1])
        rank = np.empty(len(order), np.int64)
        rank[order] = np.arange(len(order))
        f = rank[self.faces]
        if len(f):
            first = f.argmin(axis=1)
            f = np.take_along_axis(f, (first[:, None] + np.arange(3)) % 3, axis=1)
            f = f[np.lexsort(f.T[::-1])]

        def pick(a):
            return None if a is None else a[order]

        return Proxy(self.vertices[order], f, vertex_colors=pick(self.vertex_colors),
                     albedo=pick(self.albedo), confidence=pick(self.confidence),
                     threads=self.threads)

    @property
    def has_attributes(self) -> bool:
        return self.albedo is not None or self.confidence is not None

    # -- basic geometry ----------------------------------------------------------------------
    @property
    def face_normals(self) -> np.ndarray:
        """Unit face normals (F, 3) by the right-hand rule of the vertex order."""
        if self._face_normals is None:
            tri = self.vertices[self.faces]
            n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
            ln = np.linalg.norm(n, axis=1, keepdims=True)
            self._face_normals = n / np.where(ln > 0, ln, 1.0)
        return self._face_normals

    def bounds(self) -> np.ndarray:
        """Axis-aligned bounds (2, 3): min and max corners."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])

    def extent(self) -> float:
        """Length of the bounding-box diagonal, the scene-scale unit for relative thresholds."""
        b = self.bounds()
        return float(np.linalg.norm(b[1] - b[0]))

    # -- ray casting -------------------------------------------------------------------------
    def _embree(self):
        """The ray-casting scene (built on first use; see :mod:`mvframe.core._embree`)."""
        if self._scene is None:
            with self._lock:
                if self._scene is None:
                    from ._embree import make_scene

                    self._scene = make_scene(self.vertices, self.faces, self.threads)
        return self._scene

    def _batches(self, n: int):
        return [slice(i, min(n, i + RAY_BATCH)) for i in range(0, n, RAY_BATCH)]

    def _pool_threads(self) -> int:
        import os

        return self.threads or max(1, len(os.sched_getaffinity(0)))

    def _map(self, fn, n: int):
        batches = self._batches(n)
        threads = min(self._pool_threads(), len(batches))
        if threads <= 1:
            for b in batches:
                fn(b)
            return
        with ThreadPoolExecutor(threads) as ex:
            list(ex.map(fn, batches))

    @staticmethod
    def _rays(origins, directions):
        d = np.ascontiguousarray(np.asarray(directions, dtype=np.float32).reshape(-1, 3))
        o = np.asarray(origins, dtype=np.float32)
        if o.shape == (3,):
            o = o.reshape(1, 3)
        else:
            o = np.ascontiguousarray(np.broadcast_to(o, d.shape))
        return o, d

    def _order(self, origins: np.ndarray, directions: np.ndarray) -> np.ndarray:
        """The order to trace the rays in: rays from one shared origin (a camera's, in pixel
        order) are coherent already; scattered rays are sorted by where they enter the
        mesh's bounding box (empty: as given)."""
        if len(origins) == 1 or len(directions) < ORDER_MIN_RAYS:
            return np.zeros(0, dtype=np.int64)
        from ._embree import ray_order

        if self._bounds is None:
            self._bounds = self.bounds()
        return ray_order(origins, directions, self._bounds[0], self._bounds[1])

    def intersect(self, origins: np.ndarray, directions: np.ndarray,
                  t_min: float = 0.0) -> Hits:
        """First hits beyond ``t_min`` of rays (N, 3) origins and (N, 3) directions (any
        length; t is in units of the direction's length). An origin of shape (3,) is shared
        by all rays."""
        origins, directions = self._rays(origins, directions)
        n = len(directions)
        scene = self._embree()
        t = np.full(n, np.inf, dtype=np.float32)
        face = np.full(n, -1, dtype=np.int32)
        uv = np.zeros((n, 2), dtype=np.float32)
        order = self._order(origins, directions)

        def run(s: slice) -> None:
            scene.intersect(origins, directions, order, s.start, s.stop, t_min, t, face, uv)

        if n:
            self._map(run, n)
        return Hits(t=t, face=face, uv=uv, _face_normals=self.face_normals,
                    _directions=directions)

    def occluded(self, origins: np.ndarray, directions: np.ndarray,
                 t_min: float = 0.0, t_max: float | np.ndarray = np.inf) -> np.ndarray:
        """Whether anything lies on each ray between ``t_min`` and ``t_max`` (N,) bool.

        Shadow rays: origins at surface points, directions towards the light. ``t_min``
        (an offset along the ray) avoids self-intersection.
        """
        origins, directions = self._rays(origins, directions)
        n = len(directions)
        tmax = np.asarray(t_max, dtype=np.float32).reshape(-1)
        tmax = tmax if len(tmax) == 1 else np.ascontiguousarray(np.broadcast_to(tmax, (n,)))
        scene = self._embree()
        out = np.zeros(n, dtype=bool)
        order = self._order(origins, directions)

        def run(s: slice) -> None:
            scene.occluded(origins, directions, order, s.start, s.stop, t_min, tmax, out)

        if n:
            self._map(run, n)
        return out

    # -- per-view maps ------------------------------------------------------------------------
    def render_depth(self, camera: Camera, with_normals: bool = False):
        """Z-depth map (H, W) float32 of the proxy seen by ``camera`` (inf where empty).

        With ``with_normals``, also world-space unit normals (H, W, 3) facing the camera.
        """
        origin, d = camera.rays()
        h, w = camera.height, camera.width
        hits = self.intersect(origin, d.reshape(-1, 3))
        cos = d.reshape(-1, 3) @ camera.R[2]
        depth = (hits.t * cos).astype(np.float32).reshape(h, w)
        if with_normals:
            return depth, hits.normal.reshape(h, w, 3)
        return depth

    def render_normals(self, camera: Camera) -> np.ndarray:
        """World-space unit normals (H, W, 3) facing the camera (zeros where empty)."""
        return self.render_depth(camera, with_normals=True)[1]

    def visible(self, camera: Camera, points: np.ndarray, rel_tol: float = 0.01) -> np.ndarray:
        """Whether world points (N, 3) are seen by ``camera``: in its image, in front of it
        and not hidden behind the proxy (within ``rel_tol`` of their distance)."""
        points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        uv, z = camera.project(points)
        ok = (z > 0) & camera.in_image(uv)
        c = camera.center
        d = points - c
        dist = np.linalg.norm(d, axis=1)
        d = d / np.where(dist > 0, dist, 1)[:, None]
        res = np.zeros(len(points), dtype=bool)
        if ok.any():
            blocked = self.occluded(np.broadcast_to(c, d[ok].shape), d[ok],
                                    t_max=dist[ok] * (1 - rel_tol))
            res[ok] = ~blocked
        return res


def _optional(a, shape, name):
    if a is None:
        return None
    a = np.ascontiguousarray(a, dtype=np.float32)
    if a.shape != shape:
        raise ValueError(f"{name}: expected {shape}, got {a.shape}")
    return a
