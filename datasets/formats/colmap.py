"""The COLMAP adapter: sparse models (text or binary, every camera model) to a Scene.

Accepts a model folder (``cameras``/``images``/``points3D``) or a project folder holding
``sparse/0`` (or ``sparse``) and ``images/``. Distorted cameras are undistorted into pinhole
cameras at import (:mod:`.distortion`); pinhole ones reference the original files. The
sparse points, with their 2D observations moved into the undistorted images, travel as the
scene file ``sparse_points`` (see :mod:`._common`). A dense mesh (``meshed-poisson.ply``,
``meshed-delaunay.ply``, or ``--mesh FILE``) becomes the proxy.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from pydantic import ConfigDict

from mvframe import DatasetAdapter, InputError, Params, Proxy, RunContext, Scene, imageio

from . import colmap_io
from ._common import SparsePoints, ViewSpec, build_scene, drop_missing, unique_ids
from .distortion import Distorted, check_supported, undistort_points

MESH_NAMES = ("meshed-poisson.ply", "meshed-delaunay.ply")


class ColmapParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    images: str | None = None
    """Folder of the images (default: the project's images/ beside sparse/)."""
    mesh: str | None = None
    """Mesh file for the proxy (default: meshed-poisson/-delaunay.ply in the project)."""
    skip_missing: bool = False
    """Import without the views whose image file is missing (default: refuse)."""


def looks_like_model(folder: Path) -> bool:
    """Whether ``folder`` holds a COLMAP model, judged by the content of its cameras file."""
    files = colmap_io.model_files(folder)
    if files is None:
        return False
    cams, _, _, binary = files
    try:
        with open(cams, "rb") as f:
            head = f.read(4096)
    except OSError:
        return False
    if binary:
        if len(head) < 8:
            return False
        (n,) = struct.unpack("<Q", head[:8])
        if n == 0:
            return True
        if len(head) < 16:
            return False
        _, model_id = struct.unpack("<ii", head[8:16])
        return model_id in colmap_io.CAMERA_MODELS
    for line in head.decode("utf-8", errors="replace").splitlines():
        s = line.strip()
        if s and not s.startswith("#"):
            parts = s.split()
            return len(parts) >= 5 and parts[1] in colmap_io.NUM_PARAMS
    return True  # an empty (comment-only) cameras.txt is still COLMAP's


def find_images_folder(path: Path, model_folder: Path, first_name: str,
                       given: str | None) -> Path:
    if given is not None:
        p = Path(given)
        if not p.is_dir():
            raise InputError(f"--images {given}: not a folder")
        return p
    cands = [path / "images", model_folder.parent.parent / "images",
             model_folder.parent / "images", model_folder / "images", path]
    for c in cands:
        if (c / first_name).is_file():
            return c
    for c in cands:
        if c.is_dir() and c.name == "images":
            return c
    raise InputError(f"{model_folder}: cannot find the images folder (looked for "
                     f"{first_name} in {', '.join(str(c) for c in cands[:4])}); pass "
                     "--images DIR")


def find_mesh(path: Path, model_folder: Path, given: str | None) -> Path | None:
    if given is not None:
        p = Path(given)
        if not p.is_file():
            raise InputError(f"--mesh {given}: file not found")
        return p
    roots = dict.fromkeys([path, model_folder, model_folder.parent, model_folder.parent.parent])
    for r in roots:
        for sub in ("", "dense", "dense/0"):
            for n in MESH_NAMES:
                p = r / sub / n
                if p.is_file():
                    return p
    return None


def specs_from_model(model: colmap_io.ColmapModel, images_dir: Path, where_file: str,
                     ) -> tuple[list[ViewSpec], list[colmap_io.ColmapImage]]:
    """View specs (sorted by image name) and the COLMAP images in the same order."""
    ims = sorted(model.images.values(), key=lambda im: im.name)
    ids = unique_ids([im.name for im in ims])
    specs = []
    for vid, im in zip(ids, ims, strict=True):
        c = model.cameras[im.camera_id]
        d = Distorted(c.model, c.width, c.height, tuple(float(p) for p in c.params))
        check_supported(d, f"{where_file}: image {im.id} ({im.name}), camera {c.id}")
        p = images_dir / im.name
        specs.append(ViewSpec(
            id=vid, camera=d, R=im.R, t=im.tvec.copy(), image=p,
            encoding=imageio.default_encoding(p),
            where=f"{where_file}: image {im.id} ({im.name})",
            metadata={"colmap": {"image_id": im.id, "camera_id": im.camera_id,
                                 "name": im.name}},
        ))
    return specs, ims


def sparse_from_model(model: colmap_io.ColmapModel, specs: list[ViewSpec],
                      images: list[colmap_io.ColmapImage]) -> SparsePoints:
    """The model's points with their observations in the views' undistorted images."""
    pts = model.points
    order = np.argsort(pts.ids)
    sorted_ids = pts.ids[order]
    obs_p, obs_v, obs_uv = [], [], []
    for k, (s, im) in enumerate(zip(specs, images, strict=True)):
        sel = im.point3d_ids >= 0
        if not sel.any() or not len(sorted_ids):
            continue
        pid = im.point3d_ids[sel]
        j = np.clip(np.searchsorted(sorted_ids, pid), 0, len(sorted_ids) - 1)
        known = sorted_ids[j] == pid
        obs_p.append(order[j[known]])
        obs_v.append(np.full(int(known.sum()), k))
        obs_uv.append(undistort_points(im.xys[sel][known], s.camera))
    def cat(xs: list[np.ndarray], shape: tuple[int, ...], dt) -> np.ndarray:
        return np.concatenate(xs) if xs else np.zeros(shape, dt)

    return SparsePoints(pts.xyz, pts.rgb, pts.error, [s.id for s in specs],
                        cat(obs_p, (0,), np.int32), cat(obs_v, (0,), np.int32),
                        cat(obs_uv, (0, 2), np.float64))


class ColmapAdapter(DatasetAdapter):
    name = "colmap"
    summary = "COLMAP sparse model (text or binary), undistorted to pinhole at import"
    looks_for = ("COLMAP: cameras.txt+images.txt or cameras.bin+images.bin in the folder, "
                 "sparse/0 or sparse")
    Params = ColmapParams

    def detect(self, path: Path) -> float:
        path = Path(path)
        if not path.is_dir():
            return 0.0
        folder = colmap_io.find_model_folder(path)
        return 0.9 if folder is not None and looks_like_model(folder) else 0.0

    def load(self, path: Path, params: ColmapParams, staging: Path, ctx: RunContext) -> Scene:
        path = Path(path)
        folder = colmap_io.find_model_folder(path) if path.is_dir() else None
        if folder is None:
            raise InputError(f"{path}: no COLMAP model here ({self.looks_for})")
        model = colmap_io.read_model(folder)
        files = colmap_io.model_files(folder)
        assert files is not None
        first = min(model.images.values(), key=lambda im: im.name).name
        images_dir = find_images_folder(path, folder, first, params.images)
        specs, ims = specs_from_model(model, images_dir, str(files[1]))
        keep = drop_missing(specs, params.skip_missing, files[1], ctx)
        kept_ids = {s.id for s in keep}
        ims = [im for s, im in zip(specs, ims, strict=True) if s.id in kept_ids]
        sparse = sparse_from_model(model, keep, ims)
        name = (path.name if path.name not in ("0", "sparse") else path.resolve().parent.name)
        scene = build_scene(keep, staging, ctx, name=name, sparse=sparse, metadata={
            "source": {"format": "colmap", "path": str(folder),
                       "binary": model.binary, "points": len(model.points.ids)}})
        mesh = find_mesh(path, folder, params.mesh)
        if mesh is not None:
            scene.set_proxy(Proxy.load(mesh))
        return scene
