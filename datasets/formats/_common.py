"""What every adapter shares: view specifications, missing-image reports, the one place where
views become a Scene (header checks or undistortion), and the sparse-points file.

Sparse points travel with a scene as the extra file ``sparse_points`` (``scene.files``), a
``.npz`` with:

- ``xyz`` (P, 3) float64 world points, ``rgb`` (P, 3) uint8 sRGB, ``error`` (P,) float64
  (mean reprojection error in pixels as the source reported it, 0 when unknown);
- ``view_ids`` (V,) str: the views the observations refer to;
- ``obs_point`` (M,) int32 index into the points, ``obs_view`` (M,) int32 index into
  ``view_ids``, ``obs_uv`` (M, 2) float64 pixel coordinates in the *undistorted* (pinhole)
  image of that view, pixel centres at integer + 0.5.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mvframe import Camera, InputError, RunContext, Scene, geo, geometry, imageio

from .distortion import Distorted, check_supported, output_path, undistort_file

SPARSE_POINTS = "sparse_points"


@dataclass
class ViewSpec:
    """One view as an adapter reads it, before undistortion."""

    id: str
    camera: Distorted
    R: np.ndarray
    t: np.ndarray
    image: Path
    encoding: str
    where: str  # how to name the entry in messages, e.g. "images.txt: image 3 (a.jpg)"
    metadata: dict[str, Any] = field(default_factory=dict)


@dataclass
class SparsePoints:
    xyz: np.ndarray
    rgb: np.ndarray
    error: np.ndarray
    view_ids: list[str]
    obs_point: np.ndarray
    obs_view: np.ndarray
    obs_uv: np.ndarray

    def save(self, path: Path) -> Path:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, xyz=self.xyz, rgb=self.rgb, error=self.error,
                            view_ids=np.array(self.view_ids, dtype=str),
                            obs_point=self.obs_point.astype(np.int32),
                            obs_view=self.obs_view.astype(np.int32),
                            obs_uv=self.obs_uv.astype(np.float64))
        return path


def load_sparse_points(scene: Scene) -> SparsePoints | None:
    """The scene's sparse points (see the module docstring), or None without them."""
    p = scene.files.get(SPARSE_POINTS)
    if p is None or not Path(p).is_file():
        return None
    with np.load(p, allow_pickle=False) as z:
        return SparsePoints(z["xyz"], z["rgb"], z["error"], [str(s) for s in z["view_ids"]],
                            z["obs_point"], z["obs_view"], z["obs_uv"])


def unique_ids(names: list[str]) -> list[str]:
    """View ids from image names: the name without its extension, the full name where two
    stems collide."""
    stems = [n.rsplit(".", 1)[0] if "." in Path(n).name else n for n in names]
    counts: dict[str, int] = {}
    for s in stems:
        counts[s] = counts.get(s, 0) + 1
    return [s if counts[s] == 1 else n for s, n in zip(stems, names, strict=True)]


def drop_missing(specs: list[ViewSpec], skip_missing: bool, source: Path,
                 ctx: RunContext) -> list[ViewSpec]:
    """The views whose image exists; missing ones are all reported in one message, and
    refused unless ``skip_missing``."""
    missing = [s for s in specs if not s.image.is_file()]
    if not missing:
        return specs
    listing = "; ".join(f"{s.where}: {s.image}" for s in missing[:20])
    more = f" (and {len(missing) - 20} more)" if len(missing) > 20 else ""
    if not skip_missing:
        raise InputError(f"{source}: {len(missing)} of {len(specs)} images are missing: "
                         f"{listing}{more}. Pass --skip-missing to import without them")
    kept = [s for s in specs if s.image.is_file()]
    if not kept:
        raise InputError(f"{source}: none of the {len(specs)} images exists: {listing}{more}")
    ctx.logger.warning("%s: skipping %d views whose image is missing: %s", source,
                       len(missing), listing + more)
    return kept


def build_scene(specs: list[ViewSpec], staging: Path, ctx: RunContext, *, name: str,
                up=None, metadata: dict[str, Any] | None = None,
                sparse: SparsePoints | None = None) -> Scene:
    """Turn view specs into an editable scene staged in ``staging``.

    Pinhole views reference their original files (only the header is read, to check the
    size); distorted ones are undistorted through ``ctx.map``, one image at a time.
    """
    cameras: list[Camera] = []
    tasks: list[tuple[int, tuple]] = []
    paths: list[Path] = []
    encodings: list[str] = []
    for i, s in enumerate(specs):
        check_supported(s.camera, s.where)
        fx, fy, cx, cy = s.camera.pinhole()
        try:
            cam = Camera(id=s.id, width=s.camera.width, height=s.camera.height, fx=fx, fy=fy,
                         cx=cx, cy=cy, R=s.R, t=s.t)
        except ValueError as exc:
            msg = str(exc).splitlines()
            detail = "; ".join(m.strip() for m in msg[1:] if m.strip())[:200]
            raise InputError(f"{s.where}: invalid camera ({detail})") from None
        cameras.append(cam)
        if s.camera.is_pinhole:
            try:
                w, h = imageio.image_size(s.image)
            except InputError as exc:
                raise InputError(f"{s.where}: {exc}") from None
            if (w, h) != (s.camera.width, s.camera.height):
                raise InputError(f"{s.where}: image {s.image} is {w}x{h} but its camera says "
                                 f"{s.camera.width}x{s.camera.height}")
            paths.append(s.image)
            encodings.append(s.encoding)
        else:
            dst = output_path(staging, i, s.id, s.encoding)
            dst.parent.mkdir(parents=True, exist_ok=True)
            tasks.append((i, (str(s.image), s.encoding, s.camera, str(dst), s.encoding)))
            paths.append(dst)
            encodings.append(s.encoding)
    if tasks:
        ctx.map(undistort_file, [t for _, t in tasks], label="undistort")
    scene = Scene.new(staging, cameras, paths, encodings, name=name, up=up,
                      metadata=dict(metadata or {}))
    for s in specs:
        md = dict(s.metadata)
        capture = geo.read_capture(s.image)  # the header only: time and GPS position
        if capture is not None:
            md.setdefault("capture", capture)
        if not s.camera.is_pinhole:
            md["undistorted_from"] = {"model": s.camera.model, "params": list(s.camera.params)}
        if md:
            scene.set_view_metadata(s.id, **md)
    if sparse is not None and len(sparse.xyz):
        scene.add_file(SPARSE_POINTS, sparse.save(staging / "sparse_points.npz"))
    return scene


def is_rotation(R: np.ndarray, tol: float = 1e-5) -> bool:
    return bool(np.all(np.isfinite(R)) and np.abs(R @ R.T - np.eye(3)).max() < tol
                and np.linalg.det(R) > 0)


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """The nearest rotation (SVD), to remove float noise from parsed matrices."""
    return geometry.nearest_rotation(R)
