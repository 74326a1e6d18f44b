"""Depth fusion: filtered per-view depth maps into a TSDF (open3d's tensor VoxelBlockGrid),
mesh extraction, removal of small components, per-vertex confidence.

``ScalableTSDFVolume`` is not used: in open3d 0.20 it silently returns empty meshes.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from pathlib import Path

import numpy as np

from mvframe import Camera, Proxy

#: Views supporting a vertex at which its confidence saturates (see :func:`vertex_confidence`).
FULL_SUPPORT = 3


def robust_extent(points: np.ndarray) -> float:
    """Diagonal of the 1st-99th percentile box of points (N, 3): the scene extent the voxel
    size is relative to (outliers and far background do not inflate it)."""
    if len(points) < 2:
        return 0.0
    lo, hi = np.percentile(points, [1, 99], axis=0)
    return float(np.linalg.norm(hi - lo))


def pool_depth(camera: Camera, depth: np.ndarray, color: np.ndarray, k: int):
    """Depth (H, W) and colour (H, W, 3) reduced by ``k`` (median of the valid depths of each
    k x k block, mean colour) with the matching camera: a sparse filtered map becomes a
    denser one whose pixels are about a voxel wide, which the TSDF needs (it reads one
    pixel per voxel)."""
    if k <= 1:
        return camera, depth, color
    h, w = (depth.shape[0] // k) * k, (depth.shape[1] // k) * k
    d = depth[:h, :w].reshape(h // k, k, w // k, k).transpose(0, 2, 1, 3).reshape(
        h // k, w // k, k * k)
    d = np.where(d > 0, d, np.nan)
    with np.errstate(all="ignore"):
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(d, axis=-1)
    med = np.nan_to_num(med, nan=0.0).astype(np.float32)
    c = color[:h, :w].reshape(h // k, k, w // k, k, 3).mean((1, 3)).astype(np.float32)
    cam = camera.model_copy(update={"width": w // k, "height": h // k, "fx": camera.fx / k,
                                    "fy": camera.fy / k, "cx": camera.cx / k,
                                    "cy": camera.cy / k})
    return cam, med, c


def _o3d_intrinsic(cam: Camera):
    import open3d.core as o3c

    # open3d puts pixel centres at integers; ours are at integer + 0.5
    K = cam.K.copy()
    K[0, 2] -= 0.5
    K[1, 2] -= 0.5
    return o3c.Tensor(K, o3c.float64)


def tsdf_mesh(frames: Iterable[tuple[Camera, np.ndarray, np.ndarray]], voxel: float,
              block_count: int, trunc_voxels: float = 4.0, weight_threshold: float = 0.5,
              progress: Callable[[], None] | None = None):
    """Integrate ``(camera, depth (H, W) float32 (0: none), colour (H, W, 3) float32)`` frames
    and extract a triangle mesh. Returns ``(vertices (V, 3), faces (F, 3), colours (V, 3))``."""
    import open3d as o3d
    import open3d.core as o3c

    dev = o3c.Device("CPU:0")
    vbg = o3d.t.geometry.VoxelBlockGrid(
        attr_names=("tsdf", "weight", "color"),
        attr_dtypes=(o3c.float32, o3c.float32, o3c.float32),
        attr_channels=((1), (1), (3)), voxel_size=voxel, block_resolution=8,
        block_count=int(block_count), device=dev)
    for cam, depth, color in frames:
        if not (depth > 0).any():
            if progress:
                progress()
            continue
        dmax = float(depth.max()) * 1.01
        dimg = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(depth, np.float32)))
        cimg = o3d.t.geometry.Image(o3c.Tensor(np.ascontiguousarray(color, np.float32)))
        K = _o3d_intrinsic(cam)
        E = o3c.Tensor(cam.world_to_camera(), o3c.float64)
        try:
            coords = vbg.compute_unique_block_coordinates(dimg, K, E, 1.0, dmax, trunc_voxels)
            vbg.integrate(coords, dimg, cimg, K, K, E, 1.0, dmax, trunc_voxels)
        except RuntimeError:  # open3d aborts when a sparse map touches no block: skip it
            pass
        if progress:
            progress()
    mesh = vbg.extract_triangle_mesh(weight_threshold=weight_threshold)
    legacy = mesh.to_legacy()  # (TensorMap key tests are unreliable across versions)
    v = np.asarray(legacy.vertices, dtype=np.float64)
    f = np.asarray(legacy.triangles, dtype=np.int32).reshape(-1, 3)
    c = np.asarray(legacy.vertex_colors, dtype=np.float32)
    if len(c) != len(v):
        c = np.full((len(v), 3), 0.5, np.float32)
    return v, f, np.clip(c, 0, None)


def remove_small_components(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
                            min_fraction: float = 0.002, min_triangles: int = 30):
    """Drop connected components with fewer than ``max(min_triangles, min_fraction * F)``
    triangles and the vertices no face uses. Returns the three arrays, filtered."""
    if len(faces) == 0:
        return vertices, faces, colors
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(vertices),
                                  o3d.utility.Vector3iVector(faces))
    labels, counts, _ = m.cluster_connected_triangles()
    labels, counts = np.asarray(labels), np.asarray(counts)
    keep_face = counts[labels] >= max(min_triangles, min_fraction * len(faces))
    faces = faces[keep_face]
    used = np.zeros(len(vertices), bool)
    used[faces.ravel()] = True
    remap = -np.ones(len(vertices), np.int64)
    remap[used] = np.arange(int(used.sum()))
    return vertices[used], remap[faces].astype(np.int32), colors[used]


def vertex_confidence(vertices: np.ndarray, maps: Iterable[tuple[Camera, Path]],
                      tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-vertex confidence (V,) in [0, 1] and support count (V,) from per-view depth maps.

    A view supports a vertex when the vertex projects inside it in front of the camera and
    its filtered depth there is within ``max(tol, 1% of the depth)`` of the vertex's depth.
    Confidence = mean MVS confidence over supporting views x ``min(1, support / 3)``: fused
    from one view only, a surface is less certain than one seen consistently by three.
    ``maps`` yields ``(camera at the map's size, npz path with depth and confidence)``.
    """
    n = len(vertices)
    support = np.zeros(n, np.int32)
    conf_sum = np.zeros(n, np.float64)
    for cam, path in maps:
        with np.load(path) as z:
            depth, conf = z["depth"], z["confidence"]
        uv, zc = cam.project(vertices)
        inside = (zc > 0) & cam.in_image(uv)
        if not inside.any():
            continue
        ij = np.floor(uv[inside]).astype(np.int64)
        d = depth[ij[:, 1], ij[:, 0]]
        ok = (d > 0) & (np.abs(d - zc[inside]) < np.maximum(tol, 0.01 * zc[inside]))
        idx = np.flatnonzero(inside)[ok]
        support[idx] += 1
        conf_sum[idx] += conf[ij[ok, 1], ij[ok, 0]]
    mean = np.where(support > 0, conf_sum / np.maximum(support, 1), 0.0)
    confidence = mean * np.minimum(1.0, support / FULL_SUPPORT)
    return confidence.astype(np.float32), support


def make_proxy(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray,
               confidence: np.ndarray) -> Proxy:
    """The scene's :class:`~mvframe.Proxy` with per-vertex colour and confidence, in
    :meth:`~mvframe.Proxy.canonical` order (the TSDF extraction's order changes run to run:
    with it, the same reconstruction gave the inpainting's planes different samples)."""
    return Proxy(vertices, faces, vertex_colors=np.clip(colors, 0, 1),
                 confidence=confidence).canonical()
