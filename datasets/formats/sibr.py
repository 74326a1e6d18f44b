"""The SIBR adapter: ``cameras/bundle.out`` + ``cameras/list_images.txt`` + ``images/`` +
``meshes/recon.ply`` (+ ``scene_metadata.txt``), the layout of the thesis' own code base.

Bundler convention: the camera looks down its -z axis with y up, ``P = R X + t``, image
point ``p = -P.xy / P.z`` scaled by ``f * (1 + k1 |p|^2 + k2 |p|^4)``, origin at the image
centre with y upwards. Converted to OpenCV by flipping the camera's y and z axes:
``R_cv = diag(1, -1, -1) R``, ``t_cv = diag(1, -1, -1) t``; ``fx = fy = f`` and the
principal point at the geometric image centre ``(w/2, h/2)`` (pixel centres at
integer + 0.5); ``k1, k2`` are COLMAP's RADIAL model and are undistorted at import.
Cameras with ``f = 0`` (not registered by bundler) are left out.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ConfigDict

from mvframe import DatasetAdapter, InputError, Params, Proxy, RunContext, Scene, imageio

from ._common import SparsePoints, ViewSpec, build_scene, drop_missing, is_rotation, unique_ids
from .distortion import Distorted, undistort_points

FLIP = np.diag([1.0, -1.0, -1.0])


class SibrParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    mesh: str | None = None
    """Mesh to use as the proxy (default: meshes/recon.ply)."""
    skip_missing: bool = False
    """Import without the views whose image file is missing (default: refuse)."""


def _image_list(root: Path) -> tuple[list[tuple[str, int | None, int | None]], Path,
                                     dict[str, dict[str, Any]]]:
    """``[(name, width, height)]`` from list_images.txt (or scene_metadata.txt), and the
    per-image extras from scene_metadata.txt (near/far planes, exclusion)."""
    extras: dict[str, dict[str, Any]] = {}
    meta_list: list[tuple[str, int | None, int | None]] = []
    smd = root / "scene_metadata.txt"
    if smd.is_file():
        section = ""
        excluded: list[int] = []
        for line in smd.read_text(errors="replace").splitlines():
            s = line.strip()
            if s.startswith("[") and s.endswith("]"):
                section = s[1:-1]
                continue
            if not s or s.startswith("//") or s.startswith("<"):
                continue
            parts = s.split()
            if section == "list_images" and len(parts) >= 3:
                meta_list.append((parts[0], int(parts[1]), int(parts[2])))
                if len(parts) >= 5:
                    extras.setdefault(parts[0], {}).update(near=float(parts[3]),
                                                          far=float(parts[4]))
            elif section == "exclude_images":
                excluded += [int(x) for x in parts if x.lstrip("-").isdigit()]
        for i in excluded:
            if 0 <= i < len(meta_list):
                extras.setdefault(meta_list[i][0], {})["excluded"] = True
    lst = root / "cameras" / "list_images.txt"
    if lst.is_file():
        out = []
        for line in lst.read_text(errors="replace").splitlines():
            parts = line.split()
            if not parts:
                continue
            w = int(parts[1]) if len(parts) >= 3 else None
            h = int(parts[2]) if len(parts) >= 3 else None
            out.append((parts[0], w, h))
        return out, lst, extras
    if meta_list:
        return meta_list, smd, extras
    raise InputError(f"{root}: no cameras/list_images.txt nor a [list_images] section in "
                     "scene_metadata.txt")


def read_bundle(path: Path) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray,
                                                            np.ndarray]]]:
    """``cameras (N, 15)`` as ``f k1 k2 R(9) t(3)`` and points ``[(xyz, rgb, views (n, 4))]``."""
    text = path.read_text(errors="replace")
    lines = text.splitlines()
    if not lines or not lines[0].startswith("# Bundle file"):
        raise InputError(f"{path}: not a bundler file (no '# Bundle file' header)")
    try:
        tok = np.array(" ".join(lines[1:]).split(), dtype=np.float64)
    except ValueError:
        raise InputError(f"{path}: contains something that is not a number") from None
    if len(tok) < 2:
        raise InputError(f"{path}: truncated (no camera and point counts)")
    nc, npt = int(tok[0]), int(tok[1])
    if len(tok) < 2 + 15 * nc:
        raise InputError(f"{path}: truncated: it declares {nc} cameras, holds "
                         f"{(len(tok) - 2) // 15}")
    cams = tok[2:2 + 15 * nc].reshape(nc, 15)
    pos = 2 + 15 * nc
    points = []
    for k in range(npt):
        if pos + 7 > len(tok):
            raise InputError(f"{path}: truncated in point {k} of {npt}")
        n = int(tok[pos + 6])
        end = pos + 7 + 4 * n
        if end > len(tok):
            raise InputError(f"{path}: truncated in the view list of point {k} of {npt}")
        points.append((tok[pos:pos + 3], tok[pos + 3:pos + 6], tok[pos + 7:end].reshape(n, 4)))
        pos = end
    return cams, points


class SibrAdapter(DatasetAdapter):
    name = "sibr"
    summary = "SIBR / bundler dataset (cameras/bundle.out, images/, meshes/recon.ply)"
    looks_for = "SIBR: cameras/bundle.out (bundler v0.3) with cameras/list_images.txt"
    Params = SibrParams

    def detect(self, path: Path) -> float:
        b = Path(path) / "cameras" / "bundle.out"
        if not b.is_file():
            return 0.0
        try:
            with open(b, "rb") as f:
                head = f.read(64)
        except OSError:
            return 0.0
        return 0.85 if head.startswith(b"# Bundle file") else 0.0

    def load(self, path: Path, params: SibrParams, staging: Path, ctx: RunContext) -> Scene:
        root = Path(path)
        bundle = root / "cameras" / "bundle.out"
        if not bundle.is_file():
            raise InputError(f"{root}: no cameras/bundle.out")
        cams, points = read_bundle(bundle)
        listing, list_file, extras = _image_list(root)
        if len(listing) != len(cams):
            raise InputError(f"{bundle}: {len(cams)} cameras but {list_file} lists "
                             f"{len(listing)} images")
        img_dir = root / "images" if (root / "images").is_dir() else root
        ids = unique_ids([n for n, _, _ in listing])
        specs, index = [], {}
        for i, ((name, w, h), vid) in enumerate(zip(listing, ids, strict=True)):
            f, k1, k2 = cams[i, :3]
            where = f"{bundle}: camera {i} ({name})"
            if f == 0:
                ctx.logger.warning("%s: not registered (f = 0), left out", where)
                continue
            Rb, tb = cams[i, 3:12].reshape(3, 3), cams[i, 12:15]
            if not is_rotation(Rb, 1e-4):
                raise InputError(f"{where}: R is not a rotation matrix")
            image = img_dir / name
            if w is None or h is None:
                w, h = imageio.image_size(image) if image.is_file() else (1, 1)
            d = Distorted("RADIAL", w, h, (float(f), w / 2, h / 2, float(k1), float(k2)))
            md = {"sibr": {"index": i, "name": name, **extras.get(name, {})}}
            index[i] = len(specs)
            specs.append(ViewSpec(vid, d, FLIP @ Rb, FLIP @ tb, image,
                                  imageio.default_encoding(image), where, md))
        if not specs:
            raise InputError(f"{bundle}: no registered camera (every f is 0)")
        keep = drop_missing(specs, params.skip_missing, bundle, ctx)
        kept = {s.id for s in keep}
        sparse = self._sparse(points, specs, index, kept, keep)
        scene = build_scene(keep, staging, ctx, name=root.name, sparse=sparse,
                            metadata={"source": {"format": "sibr", "path": str(root)}})
        mesh = Path(params.mesh) if params.mesh else root / "meshes" / "recon.ply"
        if params.mesh and not mesh.is_file():
            raise InputError(f"--mesh {params.mesh}: file not found")
        if mesh.is_file():
            scene.set_proxy(Proxy.load(mesh))
        return scene

    @staticmethod
    def _sparse(points, specs: list[ViewSpec], index: dict[int, int], kept: set[str],
                keep: list[ViewSpec]) -> SparsePoints | None:
        if not points:
            return None
        new_index = {s.id: k for k, s in enumerate(keep)}
        xyz = np.array([p[0] for p in points])
        rgb = np.clip(np.array([p[1] for p in points]), 0, 255).astype(np.uint8)
        obs = [(np.full(len(p[2]), j), p[2]) for j, p in enumerate(points) if len(p[2])]
        if not obs:
            return None
        pj = np.concatenate([o[0] for o in obs])
        vl = np.concatenate([o[1] for o in obs])
        cam = vl[:, 0].astype(int)
        op, ov, ouv = [], [], []
        for ci, si in index.items():
            s = specs[si]
            if s.id not in kept:
                continue
            m = cam == ci
            if not m.any():
                continue
            xy = np.stack([vl[m, 2] + s.camera.width / 2, s.camera.height / 2 - vl[m, 3]], 1)
            op.append(pj[m])
            ov.append(np.full(int(m.sum()), new_index[s.id]))
            ouv.append(undistort_points(xy, s.camera))
        if not op:
            return None
        return SparsePoints(xyz, rgb, np.zeros(len(xyz)), [s.id for s in keep],
                            np.concatenate(op), np.concatenate(ov), np.concatenate(ouv))
