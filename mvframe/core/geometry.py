"""Pure per-pixel geometry over numpy arrays: projection, unprojection, rays, transforms.

Every function documents its shapes and checks them; every plugin reuses these instead of
writing its own. Pixel convention (as COLMAP): pixel ``(i, j)`` (column ``i``, row ``j``)
covers ``[i, i+1) x [j, j+1)`` in image coordinates, its centre is ``(i + 0.5, j + 0.5)``.
Cameras follow OpenCV axes (x right, y down, z forward); ``R, t`` map world to camera:
``X_cam = R @ X_world + t``.
"""

from __future__ import annotations

import numpy as np


def _check(name: str, a: np.ndarray, shape: tuple[int | None, ...]) -> None:
    if a.ndim != len(shape) or any(
        s is not None and s != d for s, d in zip(shape, a.shape, strict=True)
    ):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {tuple(a.shape)}")


def nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation (3, 3) nearest to a 3x3 matrix (SVD), e.g. to remove float noise from a
    parsed or estimated rotation."""
    _check("R", np.asarray(R), (3, 3))
    U, _, Vt = np.linalg.svd(R)
    M = U @ Vt
    if np.linalg.det(M) < 0:
        U[:, -1] *= -1
        M = U @ Vt
    return M


def intrinsics_matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    """Pinhole matrix K, (3, 3) float64."""
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])


def transform_points(R: np.ndarray, t: np.ndarray, points: np.ndarray) -> np.ndarray:
    """``R @ p + t`` for points (..., 3); R (3, 3), t (3,). Returns (..., 3)."""
    _check("R", R, (3, 3))
    _check("t", t, (3,))
    if points.shape[-1] != 3:
        raise ValueError(f"points: expected shape (..., 3), got {tuple(points.shape)}")
    return points @ R.T.astype(points.dtype, copy=False) + t.astype(points.dtype, copy=False)


def project(K: np.ndarray, R: np.ndarray, t: np.ndarray, points: np.ndarray):
    """Project world points (..., 3) to pixel coordinates.

    Returns ``(uv, z)``: uv (..., 2) continuous pixel coordinates (centre convention above),
    z (...) depth along the camera's z axis. Points behind the camera get z <= 0 and their uv
    are not meaningful.
    """
    _check("K", K, (3, 3))
    pc = transform_points(R, t, points)
    z = pc[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / z
    u = K[0, 0] * pc[..., 0] * inv + K[0, 1] * pc[..., 1] * inv + K[0, 2]
    v = K[1, 1] * pc[..., 1] * inv + K[1, 2]
    return np.stack([u, v], axis=-1), z


def unproject(K: np.ndarray, R: np.ndarray, t: np.ndarray, uv: np.ndarray, z: np.ndarray):
    """World points (..., 3) of pixel coordinates uv (..., 2) at camera depth z (...)."""
    _check("K", K, (3, 3))
    if uv.shape[-1] != 2 or uv.shape[:-1] != z.shape:
        raise ValueError(f"uv (..., 2) and z (...) must agree, got {uv.shape} and {z.shape}")
    x = (uv[..., 0] - K[0, 2] - K[0, 1] * (uv[..., 1] - K[1, 2]) / K[1, 1]) / K[0, 0]
    y = (uv[..., 1] - K[1, 2]) / K[1, 1]
    pc = np.stack([x * z, y * z, z], axis=-1)
    # X_world = R^T (X_cam - t)
    return (pc - t.astype(pc.dtype)) @ R.astype(pc.dtype)


def pixel_centers(width: int, height: int, dtype=np.float64) -> np.ndarray:
    """Pixel-centre coordinates, (H, W, 2) with ``[..., 0] = column + 0.5``."""
    u = np.arange(width, dtype=dtype) + 0.5
    v = np.arange(height, dtype=dtype) + 0.5
    uu, vv = np.meshgrid(u, v)
    return np.stack([uu, vv], axis=-1)


def camera_rays(K: np.ndarray, R: np.ndarray, t: np.ndarray, uv: np.ndarray):
    """World-space rays through pixel coordinates uv (..., 2).

    Returns ``(origin (3,), directions (..., 3))``, directions of unit length. The camera
    depth of the point at distance ``s`` along a ray is ``s * cos_theta`` with
    ``cos_theta = directions @ R[2]``.
    """
    ones = np.ones(uv.shape[:-1])
    pts = unproject(K, R, t, uv.astype(np.float64), ones)
    centre = -R.T @ t
    d = pts - centre
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    return centre, d


def depth_to_points(K: np.ndarray, R: np.ndarray, t: np.ndarray, depth: np.ndarray):
    """World points (H, W, 3) of a z-depth map (H, W); invalid depths (<= 0, nan) give nan."""
    _check("depth", depth, (None, None))
    h, w = depth.shape
    uv = pixel_centers(w, h)
    z = np.where(np.isfinite(depth) & (depth > 0), depth, np.nan).astype(np.float64)
    return unproject(K, R, t, uv, z)


def look_at(eye, target, up=(0.0, 0.0, 1.0)):
    """World-to-camera ``(R, t)`` of an OpenCV camera at ``eye`` looking at ``target``.

    ``up`` is the world direction that appears upwards in the image (camera -y).
    """
    eye = np.asarray(eye, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    up = np.asarray(up, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    n = np.linalg.norm(x)
    if n < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= n
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return R, -R @ eye


def opengl_c2w_to_opencv_w2c(c2w: np.ndarray):
    """Convert an OpenGL/NeRF camera-to-world (4x4 or 3x4) to OpenCV world-to-camera (R, t).

    OpenGL camera axes are x right, y up, z backwards; OpenCV's y and z are the negatives.
    """
    c2w = np.asarray(c2w, dtype=np.float64)
    if c2w.shape not in ((4, 4), (3, 4)):
        raise ValueError(f"c2w: expected (4, 4) or (3, 4), got {c2w.shape}")
    Rc2w = c2w[:3, :3] @ np.diag([1.0, -1.0, -1.0])
    C = c2w[:3, 3]
    R = Rc2w.T
    return R, -R @ C


def opencv_w2c_to_opengl_c2w(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Inverse of :func:`opengl_c2w_to_opencv_w2c`: a 4x4 OpenGL camera-to-world matrix."""
    c2w = np.eye(4)
    c2w[:3, :3] = R.T @ np.diag([1.0, -1.0, -1.0])
    c2w[:3, 3] = -R.T @ t
    return c2w


def bilinear_sample(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """Sample image (H, W, C) at continuous pixel coordinates uv (..., 2), edge-clamped.

    Uses the pixel-centre convention: uv = (i + 0.5, j + 0.5) returns pixel (i, j) exactly.
    Returns (..., C) in the image's dtype (float).
    """
    import cv2

    _check("image", image, (None, None, None))
    shp = uv.shape[:-1]
    flat = uv.reshape(-1, 2).astype(np.float32) - 0.5
    n = flat.shape[0]
    # cv2.remap needs 2-D maps with each side below 32767.
    cols = 16384
    rows = -(-n // cols) if n else 0
    pad = rows * cols - n
    mx = np.pad(flat[:, 0], (0, pad)).reshape(rows, cols)
    my = np.pad(flat[:, 1], (0, pad)).reshape(rows, cols)
    img = np.ascontiguousarray(image, dtype=np.float32)
    channels = img.shape[2]
    outs = []
    for c0 in range(0, channels, 4):  # remap handles at most 4 channels at a time
        part = np.ascontiguousarray(img[..., c0 : c0 + 4])
        o = cv2.remap(part, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        if o.ndim == 2:
            o = o[..., None]
        outs.append(o)
    out = np.concatenate(outs, axis=-1).reshape(-1, channels)[:n]
    return out.reshape(*shp, channels)
