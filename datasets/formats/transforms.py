"""The transforms.json adapter: nerfstudio, instant-ngp and NeRF-synthetic captures.

Frames hold OpenGL camera-to-world matrices (x right, y up, z backwards), converted to
OpenCV world-to-camera ``R, t``. Intrinsics come from the top level or, where a frame has
them, from the frame: ``fl_x, fl_y, cx, cy, w, h`` or NeRF-synthetic's ``camera_angle_x``
(principal point at the image centre, size from the image header). Distortion ``k1..k4,
p1, p2`` (``camera_model`` ``OPENCV`` or ``OPENCV_FISHEYE``) is undistorted at import.
nerfstudio's ``cx, cy`` use the same pixel-centre convention as COLMAP (they are copied
from COLMAP by ``ns-process-data``), so they carry over unchanged.

A frame's ``mask_path`` (nerfstudio: 0 = ignore) becomes the mask layer ``ignore`` (True
where the nerfstudio mask is 0).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ConfigDict

from mvframe import DatasetAdapter, InputError, Params, RunContext, Scene, geometry, imageio

from ._common import ViewSpec, build_scene, drop_missing, is_rotation, orthonormalize, unique_ids
from .distortion import Distorted, undistort_array

IGNORE_LAYER = "ignore"
_INTRINSIC_KEYS = ("fl_x", "fl_y", "cx", "cy", "w", "h", "camera_angle_x", "camera_angle_y",
                   "k1", "k2", "k3", "k4", "p1", "p2", "camera_model")


class TransformsParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    skip_missing: bool = False
    """Import without the frames whose image file is missing (default: refuse)."""


def find_transforms(path: Path) -> Path | None:
    if path.is_file() and path.suffix.lower() == ".json":
        return path
    if path.is_dir():
        for n in ("transforms.json", "transforms_train.json"):
            if (path / n).is_file():
                return path / n
    return None


def _frame_image(root: Path, file_path: str) -> Path:
    p = root / file_path
    if p.suffix == "" or not p.is_file():
        for ext in (".png", ".jpg", ".jpeg", ".exr"):
            q = p.with_name(p.name + ext)
            if q.is_file():
                return q
    return p


def _distortion(src: Path, where: str, meta: dict[str, Any], fx: float, fy: float,
                cx: float, cy: float, w: int, h: int) -> Distorted:
    """The frame's camera as a COLMAP model (PINHOLE when it has no distortion)."""
    k = {n: float(meta.get(n, 0.0) or 0.0) for n in ("k1", "k2", "k3", "k4", "p1", "p2")}
    model = str(meta.get("camera_model", "OPENCV")).upper()
    if model == "OPENCV_FISHEYE":
        return Distorted("OPENCV_FISHEYE", w, h, (fx, fy, cx, cy, k["k1"], k["k2"], k["k3"],
                                                   k["k4"]))
    if model not in ("OPENCV", "PINHOLE", "SIMPLE_PINHOLE"):
        raise InputError(f"{src}: {where}: camera_model {model!r} is not supported (OPENCV, "
                         "OPENCV_FISHEYE, PINHOLE)")
    if k["k4"]:
        raise InputError(f"{src}: {where}: k4 with a perspective (OPENCV) camera is not "
                         "supported; only OPENCV_FISHEYE takes k4")
    if not any(k.values()):
        return Distorted("PINHOLE", w, h, (fx, fy, cx, cy))
    if k["k3"]:
        return Distorted("FULL_OPENCV", w, h, (fx, fy, cx, cy, k["k1"], k["k2"], k["p1"],
                                                k["p2"], k["k3"], 0.0, 0.0, 0.0))
    return Distorted("OPENCV", w, h, (fx, fy, cx, cy, k["k1"], k["k2"], k["p1"], k["p2"]))


def _number(src: Path, where: str, meta: dict[str, Any], key: str) -> float:
    v = meta[key]
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise InputError(f"{src}: {where}: {key} is not a number ({v!r})") from None
    if not math.isfinite(x):
        raise InputError(f"{src}: {where}: {key} is not finite ({v!r})")
    return x


def frame_specs(src: Path, data: dict[str, Any]) -> list[ViewSpec]:
    root = src.parent
    frames = data.get("frames")
    if not isinstance(frames, list) or not frames:
        raise InputError(f"{src}: no frames (expected a non-empty 'frames' list)")
    names, specs = [], []
    for i, fr in enumerate(frames):
        if not isinstance(fr, dict) or "file_path" not in fr or "transform_matrix" not in fr:
            raise InputError(f"{src}: frames[{i}]: needs file_path and transform_matrix")
        fp = str(fr["file_path"])
        where = f"frames[{i}] ({fp})"
        try:
            c2w = np.array(fr["transform_matrix"], dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"{src}: {where}: transform_matrix is not a matrix of "
                             "numbers") from None
        if c2w.shape not in ((4, 4), (3, 4)):
            raise InputError(f"{src}: {where}: transform_matrix has shape {c2w.shape}, "
                             "expected 4x4 or 3x4")
        if not np.all(np.isfinite(c2w)):
            raise InputError(f"{src}: {where}: transform_matrix contains NaN or infinity")
        if not is_rotation(c2w[:3, :3]):
            raise InputError(f"{src}: {where}: transform_matrix's 3x3 part is not a rotation "
                             "(scaled or sheared camera-to-world matrices are not supported)")
        c2w[:3, :3] = orthonormalize(c2w[:3, :3])
        R, t = geometry.opengl_c2w_to_opencv_w2c(c2w)
        meta = {k: data[k] for k in _INTRINSIC_KEYS if k in data}
        meta.update({k: fr[k] for k in _INTRINSIC_KEYS if k in fr})
        image = _frame_image(root, fp)
        if "w" in meta and "h" in meta:
            w, h = int(_number(src, where, meta, "w")), int(_number(src, where, meta, "h"))
        elif image.is_file():
            w, h = imageio.image_size(image)
        else:
            w = h = 0  # reported as missing below, never used
        if "fl_x" in meta:
            fx = _number(src, where, meta, "fl_x")
            fy = _number(src, where, meta, "fl_y") if "fl_y" in meta else fx
        elif "camera_angle_x" in meta:
            fx = 0.5 * w / math.tan(0.5 * _number(src, where, meta, "camera_angle_x"))
            fy = (0.5 * h / math.tan(0.5 * _number(src, where, meta, "camera_angle_y"))
                  if "camera_angle_y" in meta else fx)
        else:
            raise InputError(f"{src}: {where}: no focal length (fl_x or camera_angle_x)")
        cx = _number(src, where, meta, "cx") if "cx" in meta else w / 2
        cy = _number(src, where, meta, "cy") if "cy" in meta else h / 2
        d = _distortion(src, where, meta, fx, fy, cx, cy, max(w, 1), max(h, 1))
        md: dict[str, Any] = {"transforms": {"file_path": fp}}
        if "mask_path" in fr:
            md["transforms"]["mask_path"] = str(fr["mask_path"])
        names.append(fp)
        specs.append(ViewSpec(id="", camera=d, R=R, t=t, image=image,
                              encoding=imageio.default_encoding(image), where=where,
                              metadata=md))
    ids = unique_ids([Path(n).as_posix().lstrip("./") for n in names])
    for s, vid in zip(specs, ids, strict=True):
        s.id = vid
    return specs


class TransformsAdapter(DatasetAdapter):
    name = "transforms"
    summary = "nerfstudio / instant-ngp / NeRF-synthetic transforms.json (OpenGL c2w)"
    looks_for = "transforms.json: a JSON file (or folder holding one) with a 'frames' list"
    extensions = (".json",)
    Params = TransformsParams

    def detect(self, path: Path) -> float:
        f = find_transforms(Path(path))
        if f is None:
            return 0.0
        try:
            with open(f, "rb") as fh:
                head = fh.read(1 << 20).decode("utf-8", errors="replace")
        except OSError:
            return 0.0
        return 0.9 if '"frames"' in head and '"transform_matrix"' in head else 0.0

    def load(self, path: Path, params: TransformsParams, staging: Path,
             ctx: RunContext) -> Scene:
        src = find_transforms(Path(path))
        if src is None:
            raise InputError(f"{path}: no transforms.json here")
        try:
            data = json.loads(src.read_text(encoding="utf-8"))
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise InputError(f"{src}: not valid JSON ({exc})") from None
        if not isinstance(data, dict):
            raise InputError(f"{src}: expected a JSON object with 'frames'")
        specs = drop_missing(frame_specs(src, data), params.skip_missing, src, ctx)
        for s in specs:
            s.where = f"{src}: {s.where}"
        extra = {k: data[k] for k in ("aabb_scale", "scale", "offset", "applied_transform",
                                      "applied_scale") if k in data}
        name = src.parent.name if src.name.startswith("transforms") else src.stem
        scene = build_scene(specs, staging, ctx, name=name,
                            metadata={"source": {"format": "transforms", "path": str(src),
                                                 **extra}})
        for s in specs:
            mp = s.metadata["transforms"].get("mask_path")
            if mp is not None:
                mask = imageio.read_mask(src.parent / mp, what=f"{s.where}: mask_path")
                if mask.shape != (s.camera.height, s.camera.width):
                    raise InputError(f"{s.where}: mask {mp} is {mask.shape[1]}x"
                                     f"{mask.shape[0]}, its image {s.camera.width}x"
                                     f"{s.camera.height}")
                if not s.camera.is_pinhole:  # masks follow their image through undistortion
                    m = undistort_array(mask[..., None].astype(np.float32), s.camera)[..., 0]
                    mask = m > 0.5
                scene.set_mask(s.id, IGNORE_LAYER, ~mask)
        return scene
