"""The Proxy's ray caster: Embree 4 called directly from compiled loops.

embreex ships the Embree 4 library, but its entry point (``EmbreeScene.run``) traces rays in
the order given and builds a triangle soup. Here the scene is built through Embree's C API
(``ctypes``: an indexed triangle mesh, robust intersection, high build quality) and rays are
traced by numba loops that call ``rtcIntersect1`` / ``rtcOccluded1`` without the GIL, one
batch per thread, scattered rays first sorted by where they enter the scene
(:func:`ray_order`) so that consecutive rays walk the same part of the BVH. On the
benchmark's 1M random rays the order takes about a quarter off the time, the direct loops
about a fifth off embreex's (docs/benchmarks.md, ray casting). Where the library cannot
be found (an embreex build laid out differently), :func:`make_scene` falls back to
embreex's entry point, same results.
"""

from __future__ import annotations

import ctypes
import ctypes.util
from pathlib import Path

import numba
import numpy as np

_INVALID = 0xFFFFFFFF
#: floats per RTCRayHit slot: RTCRay is 12 floats, RTCHit at most 20 (instance levels)
_SLOT = 32
#: rays gathered into RTCRayHit slots at a time
_CHUNK = 256

# Embree 4 enums (rtcore_common.h, rtcore_geometry.h, rtcore_buffer.h)
_GEOMETRY_TRIANGLE = 0
_BUFFER_INDEX, _BUFFER_VERTEX = 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003
_SCENE_FLAG_ROBUST = 1 << 2
_BUILD_QUALITY_HIGH = 2

_FN = ctypes.CFUNCTYPE(None, ctypes.c_size_t, ctypes.c_size_t, ctypes.c_size_t)
_lib: ctypes.CDLL | None = None
_lib_searched = False


def _library() -> ctypes.CDLL | None:
    """The Embree 4 shared library embreex was built with (None where not found)."""
    global _lib, _lib_searched
    if _lib_searched:
        return _lib
    _lib_searched = True
    candidates: list[str] = []
    try:
        import embreex

        pkg = Path(embreex.__file__).parent
        for folder in (pkg.parent / "embreex.libs", pkg / ".dylibs", pkg):
            candidates += sorted(str(p) for p in folder.glob("*embree4*")
                                 if p.suffix in (".so", ".dylib", ".dll") or ".so." in p.name)
    except ImportError:
        pass
    found = ctypes.util.find_library("embree4")
    if found:
        candidates.append(found)
    for path in candidates:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        vp = ctypes.c_void_p
        lib.rtcNewDevice.restype = vp
        lib.rtcNewDevice.argtypes = [ctypes.c_char_p]
        lib.rtcGetDeviceError.restype = ctypes.c_int
        lib.rtcGetDeviceError.argtypes = [vp]
        lib.rtcNewScene.restype = vp
        lib.rtcNewScene.argtypes = [vp]
        lib.rtcSetSceneFlags.argtypes = [vp, ctypes.c_int]
        lib.rtcSetSceneBuildQuality.argtypes = [vp, ctypes.c_int]
        lib.rtcNewGeometry.restype = vp
        lib.rtcNewGeometry.argtypes = [vp, ctypes.c_int]
        lib.rtcSetGeometryBuildQuality.argtypes = [vp, ctypes.c_int]
        lib.rtcSetSharedGeometryBuffer.argtypes = [vp, ctypes.c_int, ctypes.c_uint, ctypes.c_int,
                                                   vp, ctypes.c_size_t, ctypes.c_size_t,
                                                   ctypes.c_size_t]
        lib.rtcCommitGeometry.argtypes = [vp]
        lib.rtcAttachGeometry.restype = ctypes.c_uint
        lib.rtcAttachGeometry.argtypes = [vp, vp]
        lib.rtcReleaseGeometry.argtypes = [vp]
        lib.rtcCommitScene.argtypes = [vp]
        lib.rtcReleaseScene.argtypes = [vp]
        lib.rtcReleaseDevice.argtypes = [vp]
        _lib = lib
        break
    return _lib


@numba.njit(nogil=True, cache=True)
def _slot(buf):
    """Index of the first 16-byte-aligned float in ``buf`` (Embree's rays are aligned)."""
    addr = buf.ctypes.data
    return ((16 - addr % 16) % 16) // 4


@numba.njit(nogil=True, cache=True)
def _fill_rays(buf, k, bits, o, d, order, r0, r1, t_min, t_max):
    """Write rays ``order[r0:r1]`` (or ``r0:r1``) into consecutive RTCRayHit slots.

    A tight loop of its own, apart from the tracing: its scattered reads of sorted rays
    overlap in memory instead of waiting one by one between Embree calls.
    """
    shared = o.shape[0] == 1
    shared_t = t_max.shape[0] == 1
    ordered = order.shape[0] > 0
    for r in range(r0, r1):
        i = order[r] if ordered else r
        j = 0 if shared else i
        q = k + (r - r0) * _SLOT
        buf[q] = o[j, 0]
        buf[q + 1] = o[j, 1]
        buf[q + 2] = o[j, 2]
        buf[q + 3] = t_min
        buf[q + 4] = d[i, 0]
        buf[q + 5] = d[i, 1]
        buf[q + 6] = d[i, 2]
        buf[q + 7] = 0.0
        buf[q + 8] = t_max[0] if shared_t else t_max[i]
        bits[q + 9] = _INVALID  # mask
        bits[q + 10] = 0  # id
        bits[q + 11] = 0  # flags
        bits[q + 18] = _INVALID  # geomID
        bits[q + 19] = _INVALID  # instID[0]


@numba.njit(nogil=True, cache=True)
def _trace_chunk(fn, scene, buf, k, bits, o, d, order, r0, r1, t_min, t_max):
    """Fill the slots with rays ``r0:r1`` and trace each (``fn``: rtcIntersect1 or
    rtcOccluded1, called with the slot's address)."""
    _fill_rays(buf, k, bits, o, d, order, r0, r1, t_min, t_max)
    ptr = buf.ctypes.data + 4 * k
    for m in range(r1 - r0):
        fn(scene, ptr + 4 * _SLOT * m, 0)


@numba.njit(nogil=True, cache=True)
def _intersect_kernel(fn, scene, o, d, order, start, stop, t_min, t, face, uv):
    buf = np.empty(_CHUNK * _SLOT + 4, np.float32)
    k, bits = _slot(buf), buf.view(np.uint32)
    far = np.full(1, np.inf, np.float32)
    ordered = order.shape[0] > 0
    for r0 in range(start, stop, _CHUNK):
        r1 = min(stop, r0 + _CHUNK)
        _trace_chunk(fn, scene, buf, k, bits, o, d, order, r0, r1, t_min, far)
        for r in range(r0, r1):
            q = k + (r - r0) * _SLOT
            if bits[q + 18] != _INVALID:
                i = order[r] if ordered else r
                t[i] = buf[q + 8]
                face[i] = bits[q + 17]
                uv[i, 0] = buf[q + 15]
                uv[i, 1] = buf[q + 16]


@numba.njit(nogil=True, cache=True)
def _occluded_kernel(fn, scene, o, d, order, start, stop, t_min, t_max, out):
    buf = np.empty(_CHUNK * _SLOT + 4, np.float32)
    k, bits = _slot(buf), buf.view(np.uint32)
    ordered = order.shape[0] > 0
    for r0 in range(start, stop, _CHUNK):
        r1 = min(stop, r0 + _CHUNK)
        _trace_chunk(fn, scene, buf, k, bits, o, d, order, r0, r1, t_min, t_max)
        for r in range(r0, r1):
            i = order[r] if ordered else r
            out[i] = buf[k + (r - r0) * _SLOT + 8] == -np.inf


@numba.njit(nogil=True, cache=True)
def _spread3(x):
    """Spread the low 10 bits of ``x`` to every third bit (3-D Morton interleave)."""
    x &= 0x3FF
    x = (x | (x << 16)) & 0x030000FF
    x = (x | (x << 8)) & 0x0300F00F
    x = (x | (x << 4)) & 0x030C30C3
    x = (x | (x << 2)) & 0x09249249
    return x


@numba.njit(nogil=True, cache=True)
def _entry_keys(o, d, lo, hi):
    """Morton code (30 bits) of the point each ray reaches 1/20 of the box [lo, hi]'s size
    after entering it (after its origin when it starts inside, so that rays from one point
    are ordered by direction); rays that miss the box take the key 2**30, after all
    others."""
    n = d.shape[0]
    keys = np.empty(n, np.uint32)
    size = max(hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
    scale = 1023.0 / size if size > 0 else 0.0
    step = 0.05 * size
    for i in range(n):
        norm = np.sqrt(d[i, 0] ** 2 + d[i, 1] ** 2 + d[i, 2] ** 2)
        t_near, t_far = 0.0, np.inf
        for a in range(3):
            da = d[i, a]
            if da != 0.0:
                t0 = (lo[a] - o[i, a]) / da
                t1 = (hi[a] - o[i, a]) / da
                t_near = max(t_near, min(t0, t1))
                t_far = min(t_far, max(t0, t1))
            elif o[i, a] < lo[a] or o[i, a] > hi[a]:
                t_far = -1.0
        if t_near > t_far:
            keys[i] = 1 << 30
            continue
        t_key = t_near + step / norm if norm > 0 else t_near
        code = np.uint32(0)
        for a in range(3):
            q = int((o[i, a] + d[i, a] * t_key - lo[a]) * scale)
            code |= np.uint32(_spread3(min(max(q, 0), 1023))) << np.uint32(a)
        keys[i] = code
    return keys


def ray_order(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """An order of the rays (N,) that traces rays entering the scene close together one
    after the other: neighbours in the order walk the same part of the BVH, which stays in
    the cache (ray sorting, as in Garanzha and Loop 2010, keyed on the entry point)."""
    keys = _entry_keys(o, d, lo.astype(np.float64), hi.astype(np.float64))
    return np.argsort(keys)


class DirectScene:
    """An Embree scene of one indexed triangle mesh, traced from numba loops."""

    backend = "embree4"

    def __init__(self, lib: ctypes.CDLL, vertices: np.ndarray, faces: np.ndarray,
                 threads: int | None):
        self._lib = lib
        # Embree reads vertices with 16-byte loads: one row of padding after the last
        self._v = np.zeros((len(vertices) + 1, 3), dtype=np.float32)
        self._v[:-1] = vertices
        self._f = np.ascontiguousarray(faces, dtype=np.uint32)
        config = f"threads={threads}".encode() if threads else None
        self._device = lib.rtcNewDevice(config)
        if not self._device:
            raise RuntimeError("Embree: cannot create a device")
        self._scene = lib.rtcNewScene(self._device)
        lib.rtcSetSceneFlags(self._scene, _SCENE_FLAG_ROBUST)
        lib.rtcSetSceneBuildQuality(self._scene, _BUILD_QUALITY_HIGH)
        geom = lib.rtcNewGeometry(self._device, _GEOMETRY_TRIANGLE)
        lib.rtcSetGeometryBuildQuality(geom, _BUILD_QUALITY_HIGH)
        lib.rtcSetSharedGeometryBuffer(geom, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3,
                                       self._v.ctypes.data, 0, 12, len(vertices))
        lib.rtcSetSharedGeometryBuffer(geom, _BUFFER_INDEX, 0, _FORMAT_UINT3,
                                       self._f.ctypes.data, 0, 12, len(self._f))
        lib.rtcCommitGeometry(geom)
        lib.rtcAttachGeometry(self._scene, geom)
        lib.rtcReleaseGeometry(geom)
        lib.rtcCommitScene(self._scene)
        err = lib.rtcGetDeviceError(self._device)
        if err:
            self.close()
            raise RuntimeError(f"Embree: building the scene failed (error {err})")
        # typed as (scene, ray pointer, arguments pointer), all address-sized integers
        self._isect = _FN(("rtcIntersect1", lib))
        self._occl = _FN(("rtcOccluded1", lib))

    def intersect(self, o, d, order, start, stop, t_min, t, face, uv) -> None:
        """Rays ``order[start:stop]`` (``start:stop`` where ``order`` is empty): fill ``t``
        (inf), ``face`` (-1) and ``uv`` where they hit. ``o`` is (N, 3) or one shared (1, 3)
        origin."""
        _intersect_kernel(self._isect, self._scene, o, d, order, start, stop,
                          np.float32(t_min), t, face, uv)

    def occluded(self, o, d, order, start, stop, t_min, t_max, out) -> None:
        """``out[i]``: something lies on ray i between ``t_min`` and ``t_max[i]`` (``t_max``
        (N,) or (1,)), for the rays selected as in :meth:`intersect`."""
        _occluded_kernel(self._occl, self._scene, o, d, order, start, stop,
                         np.float32(t_min), t_max, out)

    def close(self) -> None:
        if getattr(self, "_scene", None):
            self._lib.rtcReleaseScene(self._scene)
            self._scene = None
        if getattr(self, "_device", None):
            self._lib.rtcReleaseDevice(self._device)
            self._device = None

    def __del__(self):
        self.close()


class EmbreexScene:
    """The same interface through embreex's own ``EmbreeScene.run`` (the fallback)."""

    backend = "embreex"

    def __init__(self, vertices: np.ndarray, faces: np.ndarray):
        from embreex import rtcore_scene as rtcs
        from embreex.mesh_construction import TriangleMesh

        self._scene = rtcs.EmbreeScene()
        TriangleMesh(self._scene, np.ascontiguousarray(vertices, dtype=np.float32),
                     np.ascontiguousarray(faces, dtype=np.int32))

    @staticmethod
    def _select(o, d, order, start, stop):
        sel = order[start:stop] if len(order) else np.arange(start, stop)
        d = d[sel]
        o = np.broadcast_to(o, d.shape) if len(o) == 1 else o[sel]
        return sel, o, d

    def intersect(self, o, d, order, start, stop, t_min, t, face, uv) -> None:
        sel, o, d = self._select(o, d, order, start, stop)
        o = np.ascontiguousarray(o + d * np.float32(t_min))
        r = self._scene.run(o, np.ascontiguousarray(d), output=1)
        hit = r["primID"] >= 0
        idx = sel[hit]
        t[idx] = r["tfar"][hit] + np.float32(t_min)
        face[idx] = r["primID"][hit]
        uv[idx, 0] = r["u"][hit]
        uv[idx, 1] = r["v"][hit]

    def occluded(self, o, d, order, start, stop, t_min, t_max, out) -> None:
        sel, o, d = self._select(o, d, order, start, stop)
        o = np.ascontiguousarray(o + d * np.float32(t_min))
        tm = t_max if len(t_max) == 1 else t_max[sel]
        tm = np.broadcast_to(tm, (len(d),))
        dist = np.where(np.isfinite(tm), np.maximum(tm - t_min, 0), 1e30)
        r = self._scene.run(o, np.ascontiguousarray(d),
                            dists=np.ascontiguousarray(dist, dtype=np.float32), query="OCCLUDED")
        out[sel] = r >= 0


def make_scene(vertices: np.ndarray, faces: np.ndarray, threads: int | None = None,
               backend: str = "auto"):
    """A ray-casting scene: direct Embree 4 where the library is found, else embreex."""
    lib = _library() if backend in ("auto", "embree4") else None
    if lib is not None:
        return DirectScene(lib, vertices, faces, threads)
    if backend == "embree4":
        raise RuntimeError("the Embree 4 library shipped with embreex was not found")
    return EmbreexScene(vertices, faces)
