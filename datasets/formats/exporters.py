"""Exporters: a Scene to a COLMAP text project or a nerfstudio transforms.json, ready for
nerfstudio or 3D Gaussian Splatting training as they are.

Both write ``images/`` with sRGB 8-bit files: an ``srgb8`` JPEG/PNG is copied byte for
byte (no decode), anything else (linear 16-bit RAW imports, EXR) is encoded to an sRGB PNG.

3D points (COLMAP ``points3D.txt``, nerfstudio ``sparse_pc.ply``): with a proxy, ``points``
surface samples (area-weighted, seeded by ``ctx.seed``) kept where at least two views (or
the only view) see them unoccluded, with those views' 2D observations, coloured from the
proxy's vertex colours or else the mean of the images; without a proxy, the scene's
``sparse_points`` file when it has one; else no points.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
from pydantic import ConfigDict

from mvframe import Exporter, Params, RunContext, Scene, geometry, imageio, safe_file_name

from . import colmap_io
from ._common import load_sparse_points


class ColmapExportParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    points: int = 20000
    """Number of surface points sampled from the proxy for points3D.txt."""


class TransformsExportParams(Params):
    model_config = ConfigDict(use_attribute_docstrings=True)

    points: int = 20000
    """Number of surface points sampled from the proxy for sparse_pc.ply."""
    ignore_layers: str = "remove,ignore"
    """Comma-separated mask layers written as nerfstudio masks (0 = ignore the pixel)."""


def export_image(task: tuple[str, str, str]) -> str:
    """Per-view work: copy an sRGB 8-bit JPEG/PNG, else encode it to an sRGB PNG."""
    src, encoding, dst = task
    if Path(dst).suffix.lower() == Path(src).suffix.lower() and encoding == "srgb8":
        shutil.copyfile(src, dst)
    else:
        imageio.write_image(dst, imageio.read_image(src, encoding), "srgb8")  # type: ignore[arg-type]
    return dst


def export_images(scene: Scene, folder: Path, ctx: RunContext) -> list[str]:
    """Write every view's image into ``folder``; returns the file names, in view order."""
    folder.mkdir(parents=True, exist_ok=True)
    names, used, tasks = [], set(), []
    for v in scene.views:
        ext = v.image_path.suffix.lower()
        if not (v.encoding == "srgb8" and ext in (".jpg", ".jpeg", ".png")):
            ext = ".png"
        base, stem, k = safe_file_name(v.id), safe_file_name(v.id), 1
        while stem.lower() in used:  # unique stems: masks are named after them
            stem, k = f"{base}~{k}", k + 1
        used.add(stem.lower())
        name = stem + ext
        names.append(name)
        tasks.append((str(v.image_path), v.encoding, str(folder / name)))
    ctx.map(export_image, tasks, label="export images")
    return names


# -- points ------------------------------------------------------------------------------------
class Points:
    """Points with observations: ``xyz`` (P, 3), ``rgb`` (P, 3) uint8, ``error`` (P,);
    ``obs_point``, ``obs_view`` (M,) and ``obs_uv`` (M, 2) in pinhole pixel coordinates."""

    def __init__(self, xyz, rgb, error, obs_point, obs_view, obs_uv):
        self.xyz, self.rgb, self.error = xyz, rgb, error
        self.obs_point, self.obs_view, self.obs_uv = obs_point, obs_view, obs_uv

    @classmethod
    def empty(cls) -> Points:
        z = np.zeros(0, np.int64)
        return cls(np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros(0), z, z,
                   np.zeros((0, 2)))


def sample_proxy_points(scene: Scene, n: int, ctx: RunContext) -> Points:
    """Area-weighted surface samples of the proxy seen by the views (module docstring)."""
    proxy = scene.proxy
    V, F = proxy.vertices, proxy.faces
    tri = V[F]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if n <= 0 or area.sum() <= 0:
        return Points.empty()
    rng = np.random.default_rng(ctx.seed)
    f = rng.choice(len(F), size=n, p=area / area.sum())
    r1, r2 = np.sqrt(rng.random(n)), rng.random(n)
    bary = np.stack([1 - r1, r1 * (1 - r2), r1 * r2], axis=1)
    xyz = np.einsum("nk,nkd->nd", bary, tri[f])
    obs_p, obs_v, obs_uv = [], [], []
    for k, v in enumerate(scene.views):
        vis = proxy.visible(v.camera, xyz)
        idx = np.flatnonzero(vis)
        obs_p.append(idx)
        obs_v.append(np.full(len(idx), k))
        obs_uv.append(v.camera.project(xyz[idx])[0])
    obs_p, obs_v, obs_uv = np.concatenate(obs_p), np.concatenate(obs_v), np.concatenate(obs_uv)
    counts = np.bincount(obs_p, minlength=n)
    keep = counts >= min(2, len(scene))
    if proxy.vertex_colors is not None:
        lin = np.einsum("nk,nkd->nd", bary, proxy.vertex_colors[F[f]])
    else:
        acc = np.zeros((n, 3))
        for k, v in enumerate(scene.views):
            m = obs_v == k
            if m.any():
                img = v.image()
                np.add.at(acc, obs_p[m], geometry.bilinear_sample(img, obs_uv[m]))
        lin = acc / np.maximum(counts, 1)[:, None]
    rgb = np.round(imageio.linear_to_srgb(lin) * 255).astype(np.uint8)
    new = np.cumsum(keep) - 1
    m = keep[obs_p]
    return Points(xyz[keep], rgb[keep], np.zeros(int(keep.sum())), new[obs_p[m]], obs_v[m],
                  obs_uv[m])


def scene_points(scene: Scene, n: int, ctx: RunContext) -> Points:
    """The points an exporter writes: proxy samples, else the sparse points, else none."""
    if scene.has_proxy:
        return sample_proxy_points(scene, n, ctx)
    sp = load_sparse_points(scene)
    if sp is None:
        return Points.empty()
    index = {vid: k for k, vid in enumerate(scene.view_ids)}
    remap = np.array([index.get(v, -1) for v in sp.view_ids], dtype=np.int64)
    ov = remap[sp.obs_view] if len(sp.obs_view) else np.zeros(0, np.int64)
    ok = ov >= 0
    if ok.any():
        sizes = np.array([(c.width, c.height) for c in scene.cameras], dtype=np.float64)
        uv = sp.obs_uv
        wh = sizes[np.where(ok, ov, 0)]
        ok &= (uv[:, 0] >= 0) & (uv[:, 1] >= 0) & (uv[:, 0] < wh[:, 0]) & (uv[:, 1] < wh[:, 1])
    op = sp.obs_point[ok]
    keep = np.bincount(op, minlength=len(sp.xyz)) > 0
    new = np.cumsum(keep) - 1
    return Points(sp.xyz[keep], sp.rgb[keep], sp.error[keep], new[op], ov[ok], sp.obs_uv[ok])


def write_ply_points(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """An ASCII PLY point cloud with uchar colours (what nerfstudio's splatfacto reads)."""
    with open(path, "w") as f:
        f.write(f"ply\nformat ascii 1.0\nelement vertex {len(xyz)}\nproperty double x\n"
                "property double y\nproperty double z\nproperty uchar red\n"
                "property uchar green\nproperty uchar blue\nend_header\n")
        for (x, y, z), (r, g, b) in zip(xyz.tolist(), rgb.tolist(), strict=True):
            f.write(f"{x!r} {y!r} {z!r} {r} {g} {b}\n")


# -- COLMAP ---------------------------------------------------------------------------------
class ColmapExporter(Exporter):
    name = "colmap"
    summary = "COLMAP text project: images/ and sparse/0 (PINHOLE cameras, points3D)"
    Params = ColmapExportParams

    def export(self, scene: Scene, out: Path, params: ColmapExportParams,
               ctx: RunContext) -> None:
        out = Path(out)
        names = export_images(scene, out / "images", ctx)
        cams: dict[tuple, colmap_io.ColmapCamera] = {}
        cam_of_view = []
        for c in scene.cameras:
            key = (c.width, c.height, c.fx, c.fy, c.cx, c.cy)
            if key not in cams:
                cams[key] = colmap_io.ColmapCamera(len(cams) + 1, "PINHOLE", c.width, c.height,
                                                   np.array(key[2:], dtype=np.float64))
            cam_of_view.append(cams[key].id)
        pts = scene_points(scene, params.points, ctx)
        images, tracks_p, tracks_v, tracks_i = [], [], [], []
        for k, (c, name) in enumerate(zip(scene.cameras, names, strict=True)):
            m = np.flatnonzero(pts.obs_view == k)
            images.append(colmap_io.ColmapImage(
                k + 1, colmap_io.rotation_to_qvec(c.R), np.asarray(c.t, dtype=np.float64),
                cam_of_view[k], name, pts.obs_uv[m], pts.obs_point[m].astype(np.int64) + 1))
            tracks_p.append(pts.obs_point[m])
            tracks_v.append(np.full(len(m), k + 1))
            tracks_i.append(np.arange(len(m)))
        tracks = None
        if len(pts.xyz):
            tp, tv, ti = (np.concatenate(a) for a in (tracks_p, tracks_v, tracks_i))
            order = np.argsort(tp, kind="stable")
            split = np.searchsorted(tp[order], np.arange(1, len(pts.xyz)))
            tracks = np.split(np.stack([tv[order], ti[order]], axis=1), split)
        points = colmap_io.ColmapPoints(np.arange(1, len(pts.xyz) + 1), pts.xyz, pts.rgb,
                                        pts.error)
        colmap_io.write_model_text(out / "sparse" / "0", list(cams.values()), images, points,
                                   tracks)


# -- nerfstudio -----------------------------------------------------------------------------
class TransformsExporter(Exporter):
    name = "transforms"
    summary = "nerfstudio transforms.json (OpenGL c2w) with images/, masks/, sparse_pc.ply"
    Params = TransformsExportParams

    def export(self, scene: Scene, out: Path, params: TransformsExportParams,
               ctx: RunContext) -> None:
        out = Path(out)
        names = export_images(scene, out / "images", ctx)
        layers = [s.strip() for s in params.ignore_layers.split(",") if s.strip()]
        with_masks = any(lay in v.mask_paths for v in scene.views for lay in layers)
        cams = scene.cameras
        keys = ("w", "h", "fl_x", "fl_y", "cx", "cy")
        intr = [dict(zip(keys, (c.width, c.height, c.fx, c.fy, c.cx, c.cy), strict=True))
                for c in cams]
        shared = all(i == intr[0] for i in intr)
        data: dict = {"camera_model": "OPENCV"}
        if shared:
            data.update(intr[0])
            data["camera_angle_x"] = 2 * float(np.arctan(cams[0].width / (2 * cams[0].fx)))
        frames = []
        for k, (v, name) in enumerate(zip(scene.views, names, strict=True)):
            c2w = geometry.opencv_w2c_to_opengl_c2w(v.camera.R, v.camera.t)
            fr: dict = {"file_path": f"images/{name}", "transform_matrix": c2w.tolist()}
            if not shared:
                fr.update(intr[k])
            if with_masks:
                ignore = np.zeros((v.camera.height, v.camera.width), dtype=bool)
                for lay in layers:
                    m = v.mask(lay)
                    if m is not None:
                        ignore |= m
                mp = f"masks/{Path(name).stem}.png"
                imageio.write_mask(out / mp, ~ignore)
                fr["mask_path"] = mp
            frames.append(fr)
        data["frames"] = frames
        pts = scene_points(scene, params.points, ctx)
        if len(pts.xyz):
            write_ply_points(out / "sparse_pc.ply", pts.xyz, pts.rgb)
            data["ply_file_path"] = "sparse_pc.ply"
        (out / "transforms.json").write_text(json.dumps(data, indent=2))
