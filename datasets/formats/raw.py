"""The RAW adapter: a folder of camera RAW files (CR2, NEF, ARW, DNG, ...) through rawpy.

Each file is demosaiced by libraw to linear 16-bit RGB (camera white balance, no
auto-brightness, gamma 1, sRGB primaries, no flip beyond the file's own orientation) and
written as a ``linear16`` PNG into the staging folder. Exposure metadata (ISO, shutter
time, f-number, focal length, white balance, black and white levels, EV100 when all three
exposure values are known) goes into each view's ``metadata["exposure"]``; libraw's values
are completed from the file's TIFF/EXIF tags where libraw reports none.

Poses come from a COLMAP model given with ``--poses`` (a model or project folder), matched
by image stem (``IMG_0001.CR2`` <-> ``IMG_0001.jpg``); its intrinsics are rescaled to the
RAW resolution and distorted cameras are undistorted together with the decode. Without
``--poses`` the import still succeeds, but the scene and each view carry
``metadata["needs_poses"] = True`` and placeholder cameras (identity pose, focal
1.2 * max(width, height), COLMAP's default prior): run ``mvframe reconstruct`` on the
scene to estimate them before any editing.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ConfigDict

from mvframe import (
    Camera,
    DatasetAdapter,
    InputError,
    Params,
    RunContext,
    Scene,
    geo,
    imageio,
)

from . import colmap_io
from ._common import SPARSE_POINTS, unique_ids
from .colmap import sparse_from_model, specs_from_model
from .distortion import Distorted, check_supported, undistort_array

RAW_EXTENSIONS = (".3fr", ".arw", ".cr2", ".cr3", ".crw", ".dcr", ".dng", ".erf", ".fff",
                  ".iiq", ".kdc", ".mef", ".mos", ".mrw", ".nef", ".nrw", ".orf", ".pef",
                  ".raf", ".raw", ".rw2", ".rwl", ".sr2", ".srf", ".srw", ".x3f")
#: Leading bytes of RAW containers: TIFF (CR2, NEF, ARW, DNG, PEF, ...), CR3 (ISO media),
#: RAF, ORF, RW2, CRW, X3F, MRW.
_MAGIC = (b"II*\0", b"MM\0*", b"IIRO", b"IIRS", b"IIU\0", b"FUJIFILM", b"FOVb", b"\0MRM",
          b"II\x1a\0\0\0HEAPCCDR")


class RawParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    poses: str | None = None
    """COLMAP model (or project folder) with the poses, matched by image stem."""
    half_size: bool = False
    """Decode at half resolution (libraw's half_size: fast, no demosaicing)."""
    skip_missing: bool = False
    """With --poses: leave out RAW files that have no pose (default: refuse)."""


def raw_files(folder: Path) -> list[Path]:
    return sorted(p for p in folder.iterdir()
                  if p.is_file() and p.suffix.lower() in RAW_EXTENSIONS)


def _looks_raw(p: Path) -> bool:
    try:
        with open(p, "rb") as f:
            head = f.read(16)
    except OSError:
        return False
    return head.startswith(_MAGIC) or head[4:8] == b"ftyp"


def _tiff_exif(path: Path) -> dict[str, Any]:
    """Exposure tags of a TIFF-based RAW (best effort: {} when unreadable)."""
    try:
        import tifffile

        with tifffile.TiffFile(path) as tf:
            tags = {t.name: t.value for t in tf.pages[0].tags.values()}
            exif = tags.get("ExifTag") or {}
            if isinstance(exif, dict):
                tags = {**tags, **exif}
    except Exception:  # noqa: BLE001 - metadata is a bonus, never a reason to fail
        return {}

    def num(v):
        if isinstance(v, tuple) and len(v) == 2 and v[1]:
            return v[0] / v[1]
        if isinstance(v, tuple) and v:
            return num(v[0])
        return float(v) if isinstance(v, int | float) else None

    out: dict[str, Any] = {}
    for key, names in (("iso", ("ISOSpeedRatings", "PhotographicSensitivity", "ISOSpeed")),
                       ("exposure_time_s", ("ExposureTime",)), ("f_number", ("FNumber",)),
                       ("focal_length_mm", ("FocalLength",)),
                       ("exposure_bias_ev", ("ExposureBiasValue",))):
        for n in names:
            if n in tags and num(tags[n]) is not None:
                out[key] = num(tags[n])
                break
    for key, n in (("make", "Make"), ("model", "Model"), ("datetime", "DateTimeOriginal")):
        if isinstance(tags.get(n), str) and tags[n].strip():
            out[key] = tags[n].strip()
    return out


def decode_raw(task: tuple[str, str, bool, Distorted | None]) -> dict[str, Any]:
    """Per-view work: decode one RAW file to a linear16 PNG; returns its size, the
    pinhole intrinsics (when a COLMAP camera was given) and its exposure metadata."""
    import rawpy

    src, dst, half, cam = task
    try:
        with rawpy.imread(src) as r:
            rgb = r.postprocess(use_camera_wb=True, no_auto_bright=True, gamma=(1, 1),
                                output_bps=16, half_size=half,
                                output_color=rawpy.ColorSpace.sRGB)
            o, lens = r.other, r.lens
            md: dict[str, Any] = {
                "iso": float(o.iso_speed) or None, "exposure_time_s":
                float(o.shutter_speed) or None, "f_number": float(o.aperture) or None,
                "focal_length_mm": float(o.focal_length) or None,
                "white_balance": [float(x) for x in r.camera_whitebalance],
                "black_level": [int(x) for x in r.black_level_per_channel],
                "white_level": int(r.white_level),
                "lens": " ".join(x for x in (lens.make, lens.model) if x).strip() or None,
            }
    except (rawpy.LibRawError, OSError, ValueError) as exc:
        raise InputError(f"{src}: libraw cannot decode this RAW file "
                         f"({type(exc).__name__}: {exc})") from None
    for k, v in _tiff_exif(Path(src)).items():
        if md.get(k) is None:
            md[k] = v
    md = {k: v for k, v in md.items() if v is not None}
    if all(k in md for k in ("iso", "exposure_time_s", "f_number")):
        md["ev100"] = math.log2(md["f_number"] ** 2 / md["exposure_time_s"]) - math.log2(
            md["iso"] / 100.0)
    img = rgb.astype(np.float32) / 65535.0
    h, w = img.shape[:2]
    out: dict[str, Any] = {"width": w, "height": h, "exposure": md}
    if cam is not None:
        if abs(cam.width / cam.height - w / h) > 0.01 * (w / h):
            raise InputError(f"{src}: the RAW image is {w}x{h} but its pose's camera is "
                             f"{cam.width}x{cam.height} (a different aspect ratio)")
        cam = rescale(cam, w, h)
        if not cam.is_pinhole:
            img = undistort_array(img, cam)
        out["pinhole"] = cam.pinhole()
    imageio.write_image(dst, img, "linear16")
    return out


def rescale(d: Distorted, width: int, height: int) -> Distorted:
    """The same COLMAP camera for an image resized to ``width x height`` (focal lengths and
    principal point scale; distortion acts on normalised coordinates and does not)."""
    if (width, height) == (d.width, d.height):
        return d
    sx, sy = width / d.width, height / d.height
    p = list(d.params)
    import pycolmap

    c = pycolmap.Camera(model=d.model, width=d.width, height=d.height, params=p)
    fi, pi = list(c.focal_length_idxs()), list(c.principal_point_idxs())
    if len(fi) == 1:
        p[fi[0]] *= 0.5 * (sx + sy)
    else:
        p[fi[0]] *= sx
        p[fi[1]] *= sy
    p[pi[0]] *= sx
    p[pi[1]] *= sy
    return replace(d, width=width, height=height, params=tuple(p))


class RawAdapter(DatasetAdapter):
    name = "raw"
    summary = "folder of camera RAW files (rawpy/libraw), decoded to linear 16-bit"
    looks_for = "RAW: a folder of camera RAW files (" + ", ".join(
        e[1:].upper() for e in (".cr2", ".cr3", ".nef", ".arw", ".dng", ".raf", ".orf",
                                ".rw2")) + ", ...)"
    extensions = RAW_EXTENSIONS
    Params = RawParams

    def detect(self, path: Path) -> float:
        path = Path(path)
        if not path.is_dir():
            return 0.0
        files = raw_files(path)
        return 0.8 if files and _looks_raw(files[0]) else 0.0

    def load(self, path: Path, params: RawParams, staging: Path, ctx: RunContext) -> Scene:
        folder = Path(path)
        if not folder.is_dir():
            raise InputError(f"{folder}: not a folder of RAW files")
        files = raw_files(folder)
        if not files:
            raise InputError(f"{folder}: no RAW files ({self.looks_for})")
        ids = unique_ids([p.name for p in files])
        poses: dict[str, Any] = {}
        model = None
        if params.poses is not None:
            mf = colmap_io.find_model_folder(Path(params.poses))
            if mf is None:
                raise InputError(f"--poses {params.poses}: no COLMAP model there")
            model = colmap_io.read_model(mf)
            mspecs, mims = specs_from_model(model, mf, str(colmap_io.model_files(mf)[1]))
            for s, im in zip(mspecs, mims, strict=True):
                poses[Path(im.name).stem] = (s, im)
            missing = [p for p in files if p.stem not in poses]
            if missing and not params.skip_missing:
                raise InputError(f"--poses {params.poses}: no pose for {len(missing)} of "
                                 f"{len(files)} RAW files: "
                                 + ", ".join(p.name for p in missing[:20])
                                 + ". Pass --skip-missing to import without them")
            keep = [k for k, p in enumerate(files) if p.stem in poses]
            if not keep:
                raise InputError(f"--poses {params.poses}: no RAW file of {folder} has a pose")
            files, ids = [files[k] for k in keep], [ids[k] for k in keep]
            for p in files:
                check_supported(poses[p.stem][0].camera, poses[p.stem][0].where)
        out_dir = staging / "raw"
        out_dir.mkdir(parents=True, exist_ok=True)
        tasks = []
        for vid, p in zip(ids, files, strict=True):
            safe = "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in vid)
            cam = poses[p.stem][0].camera if model is not None else None
            tasks.append((str(p), str(out_dir / f"{safe}.png"), params.half_size, cam))
        results = ctx.map(decode_raw, tasks, label="decode RAW")
        cameras = []
        for vid, p, res in zip(ids, files, results, strict=True):
            w, h = res["width"], res["height"]
            if model is not None:
                s = poses[p.stem][0]
                fx, fy, cx, cy = res["pinhole"]
                cameras.append(Camera(id=vid, width=w, height=h, fx=fx, fy=fy, cx=cx, cy=cy,
                                      R=s.R, t=s.t))
            else:
                f = 1.2 * max(w, h)
                cameras.append(Camera(id=vid, width=w, height=h, fx=f, fy=f, cx=w / 2,
                                      cy=h / 2))
        md: dict[str, Any] = {"source": {"format": "raw", "path": str(folder)}}
        if model is None:
            md["needs_poses"] = True
            ctx.logger.warning("%s: no --poses given; the scene needs poses (run `mvframe "
                               "reconstruct` on it)", folder)
        scene = Scene.new(staging, cameras, [Path(t[1]) for t in tasks],
                          ["linear16"] * len(tasks), name=folder.name, metadata=md)
        for vid, p, res in zip(ids, files, results, strict=True):
            vmd: dict[str, Any] = {"raw": {"file": p.name}, "exposure": res["exposure"]}
            if model is None:
                vmd["needs_poses"] = True
            capture = geo.read_capture(p)  # TIFF-based RAWs (DNG, CR2, NEF...) carry EXIF
            if capture is not None:
                vmd["capture"] = capture
            scene.set_view_metadata(vid, **vmd)
        if model is not None:
            self._attach_points(scene, model, poses, files, ids, cameras, staging)
        return scene

    @staticmethod
    def _attach_points(scene: Scene, model, poses, files, ids, cameras, staging: Path):
        specs = [poses[p.stem][0] for p in files]
        ims = [poses[p.stem][1] for p in files]
        for s, vid in zip(specs, ids, strict=True):
            s.id = vid
        sp = sparse_from_model(model, specs, ims)
        if not len(sp.xyz) or not len(sp.obs_uv):
            return
        sx = np.array([c.width / s.camera.width for c, s in zip(cameras, specs, strict=True)])
        sy = np.array([c.height / s.camera.height for c, s in zip(cameras, specs, strict=True)])
        sp.obs_uv = sp.obs_uv * np.stack([sx[sp.obs_view], sy[sp.obs_view]], axis=1)
        scene.add_file(SPARSE_POINTS, sp.save(staging / "sparse_points.npz"))
