"""Undistortion of images and image points from any COLMAP camera model to a pinhole camera.

The distortion maths is COLMAP's own, through ``pycolmap.Camera`` (``img_from_cam`` and
``cam_from_img``, vectorised in C++), so every model COLMAP writes is handled exactly as
COLMAP handles it. Foreign conventions (nerfstudio OpenCV, bundler radial) are first
expressed as a COLMAP model (:class:`Distorted`).

The undistorted camera keeps the image size, the focal lengths and the principal point of
the distorted one (COLMAP's ``image_undistorter`` before its optional rescaling); output
pixels whose source falls outside the distorted image are black.

Pixel centres are at integer + 0.5 (COLMAP's and mvframe's convention); OpenCV's ``remap``
puts them at integers, so the maps are shifted by -0.5 before sampling.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mvframe import InputError, imageio

from .colmap_io import NUM_PARAMS

#: Models whose images need no resampling.
PINHOLE_MODELS = ("SIMPLE_PINHOLE", "PINHOLE")


@dataclass(frozen=True)
class Distorted:
    """A camera in COLMAP terms: model name, image size, parameter tuple."""

    model: str
    width: int
    height: int
    params: tuple[float, ...]

    @property
    def is_pinhole(self) -> bool:
        if self.model in PINHOLE_MODELS:
            return True
        # Distorted models whose distortion parameters are all zero need no resampling.
        return self.model in ZERO_IS_PINHOLE and not any(self.params[ZERO_IS_PINHOLE[self.model]:])

    def pinhole(self) -> tuple[float, float, float, float]:
        """``(fx, fy, cx, cy)`` of the undistorted pinhole camera."""
        c = _colmap_camera(self)
        return (float(c.focal_length_x), float(c.focal_length_y),
                float(c.principal_point_x), float(c.principal_point_y))


# Index of the first distortion parameter of the models that reduce to a pinhole at zero.
ZERO_IS_PINHOLE = {"SIMPLE_RADIAL": 3, "RADIAL": 3, "OPENCV": 4, "FULL_OPENCV": 4}


def check_supported(d: Distorted, where: str) -> None:
    """Refuse models that cannot be undistorted into a pinhole camera."""
    if d.model not in NUM_PARAMS:
        raise InputError(f"{where}: unknown camera model {d.model!r}")
    if d.model == "EQUIRECTANGULAR":
        raise InputError(f"{where}: camera model EQUIRECTANGULAR (spherical) cannot be "
                         "undistorted into a pinhole camera")
    if len(d.params) != NUM_PARAMS[d.model]:
        raise InputError(f"{where}: camera model {d.model} takes {NUM_PARAMS[d.model]} "
                         f"parameters, got {len(d.params)}")


@functools.lru_cache(maxsize=16)
def _colmap_camera(d: Distorted):
    import pycolmap

    if d.model == "EQUIRECTANGULAR" or len(d.params) != NUM_PARAMS.get(d.model, -1):
        # pycolmap crashes on pinhole queries of spherical cameras: never hand it one
        raise ValueError(f"not a perspective COLMAP camera: {d.model} {d.params}")

    return pycolmap.Camera(model=d.model, width=d.width, height=d.height,
                           params=list(d.params))


@functools.lru_cache(maxsize=4)
def undistortion_maps(d: Distorted) -> tuple[np.ndarray, np.ndarray]:
    """``(map_x, map_y)`` (H, W) float32 for ``cv2.remap``: for each pixel of the pinhole
    image, where to sample the distorted image (OpenCV's integer-centre coordinates)."""
    fx, fy, cx, cy = d.pinhole()
    u = (np.arange(d.width, dtype=np.float64) + 0.5 - cx) / fx
    v = (np.arange(d.height, dtype=np.float64) + 0.5 - cy) / fy
    uu, vv = np.meshgrid(u, v)
    rays = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
    src = _colmap_camera(d).img_from_cam(rays, check_cheirality=False)
    src = np.nan_to_num(src, nan=-1e6).reshape(d.height, d.width, 2) - 0.5
    mx = np.ascontiguousarray(src[..., 0], dtype=np.float32)
    my = np.ascontiguousarray(src[..., 1], dtype=np.float32)
    mx.setflags(write=False)
    my.setflags(write=False)
    return mx, my


def undistort_array(image: np.ndarray, d: Distorted) -> np.ndarray:
    """Undistort an (H, W, C) float32 image of camera ``d``; bilinear, black outside."""
    import cv2

    mx, my = undistortion_maps(d)
    out = cv2.remap(np.ascontiguousarray(image, dtype=np.float32), mx, my, cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return out.reshape(image.shape)


def undistort_points(xy: np.ndarray, d: Distorted) -> np.ndarray:
    """Distorted pixel coordinates (N, 2) to pixel coordinates of the pinhole camera."""
    if len(xy) == 0:
        return np.zeros((0, 2))
    if d.is_pinhole:
        return np.asarray(xy, dtype=np.float64).copy()
    fx, fy, cx, cy = d.pinhole()
    n = _colmap_camera(d).cam_from_img(np.ascontiguousarray(xy, dtype=np.float64))
    return np.stack([n[:, 0] * fx + cx, n[:, 1] * fy + cy], axis=1)


def undistort_file(task: tuple[str, str, Distorted, str, str]) -> str:
    """Per-view work: read ``src`` (its encoding), undistort it, write ``dst`` with
    ``dst_encoding``; returns ``dst``. One image in memory at a time."""
    src, encoding, d, dst, dst_encoding = task
    img = imageio.read_image(src, encoding)  # type: ignore[arg-type]
    if img.shape[:2] != (d.height, d.width):
        raise InputError(f"{src}: image is {img.shape[1]}x{img.shape[0]} but its camera says "
                         f"{d.width}x{d.height}")
    imageio.write_image(dst, undistort_array(img, d), dst_encoding)  # type: ignore[arg-type]
    return dst


def output_path(staging: Path, index: int, view_id: str, encoding: str) -> Path:
    """Where the undistorted image of a view goes in the staging folder (PNG, or EXR for
    linear float sources: the encoding is kept, JPEG sources become lossless PNG)."""
    safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in view_id)
    ext = imageio.extension_for(encoding)  # type: ignore[arg-type]
    return staging / "undistorted" / f"{index:05d}_{safe}{ext}"
