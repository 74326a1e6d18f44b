"""The ``cpu`` reconstructor: input (scene or image folder) -> poses (kept or SfM, aligned)
-> per-view PatchMatch MVS with slanted planes (:mod:`.patchmatch`, numba; the views run
side by side on the executor): a photometric pass, then a geometric pass that refines each
view's planes against its sources' first-pass depth maps (COLMAP's geometric consistency)
-> geometric-consistency filtering -> TSDF fusion of all filtered maps -> the scene's proxy
with per-vertex confidence, and the per-view depth maps as the scene file ``mvs``.

The per-view maps (``mvs/VIEW.npz``): ``depth`` (h, w) float32 camera z, 0 where there is
none; ``confidence`` (h, w) float32 in [0, 1] (0 where no depth); ``consistent_views``
(h, w) uint8 (how many neighbours agreed); ``camera`` the camera of the map as JSON (the
view's camera scaled to the MVS resolution, :meth:`Camera.scaled`). Reconstruction reads
only the images and cameras: never a proxy, depth or mesh the input scene may carry.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import Field

from mvframe import (
    Camera,
    EditRecord,
    InputError,
    Params,
    Reconstructor,
    RunContext,
    Scene,
    View,
    safe_file_name,
)

from .consistency import consistent_views
from .fusion import (
    make_proxy,
    pool_depth,
    remove_small_components,
    robust_extent,
    tsdf_mesh,
    vertex_confidence,
)
from .patchmatch import PatchMatchSettings, patchmatch_depth

VERSION = "0.4"
CONSISTENCY_PX = 2.0
"""Geometric consistency: largest forward-backward reprojection error (MVS pixels)."""
CONSISTENCY_DEPTH = 0.03
"""Geometric consistency: largest relative depth difference."""
FAR_BOUND = 0.9
"""Depths beyond this fraction of a view's far bound (1.6x its 98th-percentile sparse-point
depth, or 4x the camera extent without points) are dropped: PatchMatch leaves pixels with
no matching surface (sky, far haze) at the end of the search range, where neighbouring
views agree with them and the consistency filter keeps them, as fragments floating in the
sky."""
MVS_FILE = "mvs"
FUSION_SAMPLE = 4_000_000
"""The fusion's scene extent and median depth come from at most this many of the filtered
depth points (96 MB), spread evenly over the views: all of them in a scene of up to 52
views at the ``medium`` preset (4:3), 11 at ``high``."""
SFM_ATTEMPTS = 3
"""SfM runs (seeds ``seed``, ``seed + 1``, ...) tried when a scene's own poses are there to
check against: pycolmap's multi-threaded mapping does not give the same answer every run,
and now and then bends a straight walk."""
SFM_MAX_ERROR = 0.02
"""An SfM run agrees with the scene's poses when, aligned, at least 80 % of its centres lie
within 5 % of the camera extent and their median error is below this share of it."""


@dataclass(frozen=True)
class Preset:
    """What ``--quality`` sets."""

    max_side: int
    iterations: int
    levels: int
    window: int
    sources: int
    top_k: int
    min_consistent: int
    voxel_div: float
    max_features: int
    reproj_px: float = CONSISTENCY_PX
    rel_depth: float = CONSISTENCY_DEPTH
    geom_iterations: int = 2
    """Iterations of the geometric PatchMatch pass (0: photometric only)."""


PRESETS = {
    "low": Preset(320, 2, 2, 7, 4, 2, 1, 150, 2048, 1.5, 0.02, geom_iterations=1),
    "medium": Preset(480, 2, 3, 9, 5, 3, 2, 300, 4096),
    "high": Preset(1024, 4, 3, 11, 8, 4, 2, 500, 8192),
}


class ReconstructParams(Params):
    quality: Literal["low", "medium", "high"] = Field(
        "medium", description="MVS resolution (longest side 256/480/1024), PatchMatch "
        "iterations, window, neighbours and voxel size (scene extent / 150, 300, 500)")
    poses: Literal["auto", "keep", "sfm"] = Field(
        "auto", description="keep the scene's poses, or estimate them with SfM (aligned to "
        "the scene's frame when it has one); auto: keep for a scene, sfm for an image folder")
    matcher: Literal["auto", "exhaustive", "sequential"] = Field(
        "auto", description="SfM feature matching (auto: exhaustive up to 60 images)")
    mvs_size: int | None = Field(None, ge=32, description="longest side of the depth maps "
                                 "in pixels (default: from --quality)")
    min_consistent: int | None = Field(None, ge=1, description="neighbour depth maps that "
                                       "must agree with a depth to keep it (default: from "
                                       "--quality)")
    geom_iterations: int | None = Field(None, ge=0, description="iterations of the "
                                        "geometric PatchMatch pass, 0 to skip it (default: "
                                        "from --quality: low 1, medium and high 2)")
    voxel_size: float | None = Field(None, gt=0, description="TSDF voxel size in scene units "
                                     "(default: the depth points' extent / 150, 300, 500)")


# -- per-view work (module level: picklable for process and Ray executors) ------------------------
@dataclass(frozen=True)
class _ViewTask:
    """What either PatchMatch pass of one view needs besides its inputs."""

    ref_cam: Camera
    src_cams: tuple[Camera, ...]
    depth_range: tuple[float, float]
    settings: PatchMatchSettings
    out: Path


@dataclass(frozen=True)
class _MvsTask(_ViewTask):
    """The photometric pass: the views whose images are decoded."""

    ref: View
    sources: tuple[View, ...]


def _load_for_mvs(view: View, cam: Camera):
    import torch

    from .mvs import resize  # torch: imported when reconstructing, not at registration

    img = torch.from_numpy(view.image()).permute(2, 0, 1).float()
    img = resize(img, cam.height, cam.width).permute(1, 2, 0).numpy()
    return img


def _run_mvs(task: _MvsTask) -> dict[str, float]:
    """Depth + confidence of one view, written to ``task.out`` (npz with a colour image)."""
    import torch

    from .mvs import grey_for_matching

    torch.set_num_threads(1)  # only image resizing here; the views run side by side
    t0 = time.perf_counter()
    color = _load_for_mvs(task.ref, task.ref_cam)
    src = [grey_for_matching(_load_for_mvs(v, c))
           for v, c in zip(task.sources, task.src_cams, strict=True)]
    grey = grey_for_matching(color)
    res = patchmatch_depth(task.ref_cam, grey, list(task.src_cams), src, task.depth_range,
                           task.settings)
    # the matching image travels with the map: the geometric pass reads it, as a
    # reference and as a source of its neighbours, instead of converting the colour again
    stats = _save_raw(task.out, res, task.depth_range, color=color.astype(np.float16),
                      grey=grey.astype(np.float32))
    return {"seconds": time.perf_counter() - t0, **stats}


def _save_raw(out: Path, res: dict, depth_range: tuple[float, float], **extra) -> dict:
    """Write one PatchMatch result (depths beyond the far bound dropped); its coverage."""
    depth = res["depth"]
    raw = depth > 0
    unresolved = depth > FAR_BOUND * depth_range[1]
    depth = np.where(unresolved, 0.0, depth).astype(depth.dtype)
    conf = np.where(unresolved, 0.0, res["confidence"]).astype(res["confidence"].dtype)
    np.savez(out, depth=depth, confidence=conf, normal=res["normal"].astype(np.float16),
             plane_depth=res["plane_depth"], **extra)
    return {"raw_coverage": float(raw.mean()), "far_bound_share": float(unresolved.mean())}


@dataclass(frozen=True)
class _GeomTask(_ViewTask):
    """The geometric pass: the first pass's raw maps of the view and its sources."""

    ref_raw: Path
    src_raw: tuple[Path, ...]


def _run_geom(task: _GeomTask) -> dict[str, float]:
    """The geometric pass of one view (:func:`patchmatch_depth` with ``init``): its first
    pass's planes refined against the sources' first-pass depth maps."""
    t0 = time.perf_counter()
    with np.load(task.ref_raw) as z:
        grey = z["grey"]
        init = (z["plane_depth"], z["normal"].astype(np.float64))
    greys, deps = [], []
    for p in task.src_raw:
        with np.load(p) as z:
            greys.append(z["grey"])
            deps.append(z["plane_depth"])
    res = patchmatch_depth(task.ref_cam, grey, list(task.src_cams), greys, task.depth_range,
                           task.settings, init=init, src_depths=deps)
    stats = _save_raw(task.out, res, task.depth_range)
    return {"seconds": time.perf_counter() - t0, **stats}


@dataclass(frozen=True)
class _FilterTask:
    ref_raw: Path
    ref_cam: Camera
    src_raw: tuple[Path, ...]
    src_cams: tuple[Camera, ...]
    min_consistent: int
    out: Path
    view_id: str
    reproj_px: float = 1.0
    rel_depth: float = 0.015


def _run_filter(task: _FilterTask) -> dict[str, float]:
    """Keep the depths that ``min_consistent`` neighbours agree with; write the view's map."""
    with np.load(task.ref_raw) as z:
        depth, conf = z["depth"], z["confidence"]
    deps = []
    for p in task.src_raw:
        with np.load(p) as z:
            deps.append(z["depth"])
    count = consistent_views(task.ref_cam, depth, list(task.src_cams), deps,
                             max_reproj_px=task.reproj_px, max_rel_depth=task.rel_depth)
    keep = count >= task.min_consistent
    depth = np.where(keep, depth, 0).astype(np.float32)
    conf = np.where(keep, conf, 0).astype(np.float32)
    np.savez_compressed(task.out, depth=depth, confidence=conf,
                        consistent_views=np.where(keep, count, 0).astype(np.uint8),
                        camera=np.array(task.ref_cam.model_dump_json()),
                        view_id=np.array(task.view_id))
    return {"coverage": float(keep.mean())}


# -- helpers --------------------------------------------------------------------------------------
def camera_spread(cameras) -> float:
    """Largest distance of a camera centre from their mean."""
    c = np.array([cam.center for cam in cameras])
    return float(np.linalg.norm(c - c.mean(0), axis=1).max())


def camera_extent(cameras) -> float:
    """Diagonal of the camera centres' box (at least their mean distance to the centroid)."""
    c = np.array([cam.center for cam in cameras])
    return max(float(np.linalg.norm(c.max(0) - c.min(0))),
               float(np.linalg.norm(c - c.mean(0), axis=1).mean()))


def depth_ranges(cameras: list[Camera], points: np.ndarray | None):
    """Per view ``(near, far)`` and a typical depth, from the sparse points it sees
    (2nd-98th percentile, widened), else from the camera layout (near = 5%, far = 400% of
    the camera extent; typical depth 50%)."""
    ext = camera_extent(cameras)
    ranges, hints = [], []
    for cam in cameras:
        d = None
        if points is not None and len(points):
            uv, z = cam.project(points)
            ok = (z > 0) & cam.in_image(uv)
            if ok.sum() >= 20:
                d = z[ok]
        if d is None:
            ranges.append((0.05 * ext, 4.0 * ext))
            hints.append(0.5 * ext)
        else:
            lo, med, hi = np.percentile(d, [2, 50, 98])
            ranges.append((float(lo) * 0.6, float(hi) * 1.6))
            hints.append(float(med))
    return ranges, np.array(hints)


def _sparse_xyz(scene: Scene) -> np.ndarray | None:
    p = scene.files.get("sparse_points")
    if p is None or not Path(p).is_file():
        return None
    with np.load(p, allow_pickle=False) as z:
        return np.asarray(z["xyz"], dtype=np.float64)


def load_depth_map(path: Path) -> tuple[Camera, np.ndarray, np.ndarray]:
    """Read one ``mvs/VIEW.npz``: ``(camera at the map's size, depth (h, w), confidence)``."""
    with np.load(path) as z:
        cam = Camera.model_validate_json(str(z["camera"]))
        return cam, z["depth"], z["confidence"]


# -- the reconstructor ----------------------------------------------------------------------------
class CpuReconstructor(Reconstructor):
    """SfM with pycolmap (when there are no poses or --poses sfm), our PatchMatch multi-view
    stereo (numba) with ZNCC confidence and geometric-consistency filtering, TSDF fusion
    with open3d's VoxelBlockGrid: the scene's proxy (with per-vertex confidence) and its
    per-view depth maps (scene file ``mvs``), all on the CPU."""

    name = "cpu"
    version = VERSION  # of the method: caches of its output (mvframe demo) key on it
    summary = "SfM (pycolmap) + PatchMatch MVS (numba) + TSDF fusion (open3d), CPU only"
    Params = ReconstructParams

    def reconstruct(self, path: Path, params: ReconstructParams, staging: Path,
                    ctx: RunContext) -> Scene:
        t_start = time.perf_counter()
        path = Path(path)
        preset = PRESETS[params.quality]
        scene, is_scene = self._open(path, ctx)
        poses = params.poses
        # a scene imported without poses (RAW without --poses) carries placeholders
        placeholder = bool(scene is not None and scene.metadata.get("needs_poses"))
        if poses == "auto":
            poses = "keep" if is_scene and not placeholder else "sfm"
        if placeholder and poses == "keep":
            raise InputError(f"{path}: the scene was imported without camera poses: use "
                             "--poses sfm (or auto) to estimate them")
        if not is_scene and poses == "keep":
            raise InputError(f"{path}: an image folder has no poses to keep; use --poses sfm "
                             "(or auto)")
        n_in = len(scene) if scene is not None else None
        if scene is not None and len(scene) < 2:
            raise InputError(f"{path}: reconstruction needs at least 2 views, the scene has "
                             f"{len(scene)}")
        sfm_info: dict = {}
        points = None
        if poses == "sfm":
            out, points, sfm_info = self._sfm(path, scene, params, preset, staging, ctx)
        else:
            assert scene is not None
            out = scene.derive(staging)
            points = _sparse_xyz(scene)
        out.set_proxy(None)
        cams = [v.camera for v in out.views]
        self._check_baseline(path, cams, points)

        # -- multi-view stereo
        ctx.logger.info("reconstruct: %d views, MVS", len(out))
        side = params.mvs_size or preset.max_side
        mvs_cams = []
        for c in cams:
            f = min(1.0, side / max(c.width, c.height))
            mvs_cams.append(c.scaled(f) if f < 1 else c)
        levels = max(1, min(preset.levels,
                            1 + int(math.floor(math.log2(max(1.0, side / 120.0))))))
        settings = PatchMatchSettings(window=preset.window, top_k=preset.top_k,
                                      iterations=preset.iterations, levels=levels,
                                      geom_iterations=(preset.geom_iterations
                                                       if params.geom_iterations is None
                                                       else params.geom_iterations),
                                      seed=ctx.seed)
        ranges, hints = depth_ranges(cams, points)
        from .mvs import select_neighbours

        ranked = select_neighbours(cams, hints, 2 * preset.sources, points=points)
        nbrs = [r[: preset.sources] for r in ranked]  # MVS sources; the filter uses all
        raw_dir = ctx.scratch("mvs-raw")
        views = list(out.views)
        raws = [raw_dir / f"{i:05d}.npz" for i in range(len(views))]
        # what both passes of view i share: its camera, its sources' cameras, its range
        common = [{"ref_cam": mvs_cams[i], "src_cams": tuple(mvs_cams[j] for j in nbrs[i]),
                   "depth_range": ranges[i], "settings": settings}
                  for i in range(len(views))]
        tasks = [_MvsTask(ref=views[i], sources=tuple(views[j] for j in nbrs[i]),
                          out=raws[i], **common[i])
                 for i in range(len(views))]
        t0 = time.perf_counter()
        mvs_stats = ctx.map(_run_mvs, tasks, label="mvs depth maps")
        t_mvs = time.perf_counter() - t0
        geoms = raws
        t_geom = 0.0
        if settings.geom_iterations > 0 and len(views) > 1:
            geoms = [raw_dir / f"{i:05d}-geom.npz" for i in range(len(views))]
            gtasks = [_GeomTask(ref_raw=raws[i], src_raw=tuple(raws[j] for j in nbrs[i]),
                                out=geoms[i], **common[i])
                      for i in range(len(views))]
            t0 = time.perf_counter()
            gstats = ctx.map(_run_geom, gtasks, label="mvs geometric pass")
            mvs_stats = [{**g, "seconds": m["seconds"] + g["seconds"],
                          "photometric_coverage": m["raw_coverage"]}
                         for m, g in zip(mvs_stats, gstats, strict=True)]
            t_geom = time.perf_counter() - t0

        # -- geometric consistency
        min_cons = params.min_consistent or preset.min_consistent
        min_cons = min(min_cons, max(1, min(len(n) for n in ranked)))
        mvs_dir = out.staging / MVS_FILE  # type: ignore[operator]
        mvs_dir.mkdir(parents=True, exist_ok=True)
        finals = [mvs_dir / f"{safe_file_name(v.id)}.npz" for v in views]
        ftasks = [_FilterTask(ref_raw=geoms[i], ref_cam=mvs_cams[i],
                              src_raw=tuple(geoms[j] for j in ranked[i]),
                              src_cams=tuple(mvs_cams[j] for j in ranked[i]),
                              min_consistent=min_cons, out=finals[i], view_id=views[i].id,
                              reproj_px=preset.reproj_px, rel_depth=preset.rel_depth)
                  for i in range(len(views))]
        t0 = time.perf_counter()
        fstats = ctx.map(_run_filter, ftasks, label="consistency filter")
        t_filter = time.perf_counter() - t0

        # -- fusion
        t0 = time.perf_counter()

        def filtered_points():
            """Each view's filtered depth as world points (4 pixels of 9), read from disk."""
            from .consistency import pixel_grid

            for cam, p in zip(mvs_cams, finals, strict=True):
                _, d, _ = load_depth_map(p)
                m = d > 0
                m[1::3, :] = False
                m[:, 1::3] = False
                if m.any():
                    yield cam.unproject(pixel_grid(cam)[m], d[m].astype(np.float64))

        # the extent and the median depth from at most FUSION_SAMPLE points (evenly strided
        # in each view), the TSDF's block count from all of them, one view at a time
        cap = max(1000, FUSION_SAMPLE // len(views))
        sample, n_points = [], 0
        for P in filtered_points():
            n_points += len(P)
            sample.append(P if len(P) <= cap else P[np.linspace(0, len(P) - 1, cap).astype(int)])
        allpts = np.concatenate(sample) if sample else np.zeros((0, 3))
        del sample
        if n_points < 100:
            raise InputError(f"{path}: multi-view stereo found almost no consistent depth "
                             f"({n_points} points): the views may not overlap, the poses "
                             "may be wrong, or the surfaces are textureless; try --poses sfm "
                             "or --quality high")
        extent = robust_extent(allpts)
        voxel = params.voxel_size or extent / preset.voxel_div
        blocks = np.zeros((0, 3), np.int64)
        for P in filtered_points():
            blocks = np.unique(np.concatenate(
                [blocks, np.unique(np.floor(P / (voxel * 8)).astype(np.int64), axis=0)]), axis=0)
        block_count = int(len(blocks) * 8 + 2000)

        med_depth = float(np.median(np.linalg.norm(
            allpts - np.array([c.center for c in cams]).mean(0), axis=1)))
        pool = int(np.clip(round(voxel * mvs_cams[0].fx / max(med_depth, 1e-9)), 1, 8))

        def frames():
            for cam, p, raw in zip(mvs_cams, finals, raws, strict=True):
                _, d, _ = load_depth_map(p)
                with np.load(raw) as z:
                    color = z["color"].astype(np.float32)
                yield pool_depth(cam, d, color, pool)

        tr = ctx.progress.track("tsdf fusion", len(views))
        v, f, col = tsdf_mesh(frames(), voxel, block_count, progress=tr.advance)
        v, f, col = remove_small_components(v, f, col)
        if len(f) == 0:
            raise InputError(f"{path}: depth fusion produced an empty mesh; try "
                             "--quality high or --poses sfm")
        conf, support = vertex_confidence(v, zip(mvs_cams, finals, strict=True), 2 * voxel)
        proxy = make_proxy(v, f, col, conf)
        out.set_proxy(proxy)
        out.add_file(MVS_FILE, mvs_dir)
        t_fuse = time.perf_counter() - t0

        seconds = time.perf_counter() - t_start
        per_view = {vw.id: {"mvs_coverage": round(s["raw_coverage"], 4),
                            **({"photometric_coverage": round(s["photometric_coverage"], 4)}
                               if "photometric_coverage" in s else {}),
                            "far_bound_share": round(s["far_bound_share"], 4),
                            "filtered_coverage": round(fs["coverage"], 4),
                            "seconds": round(s["seconds"], 3)}
                    for vw, s, fs in zip(views, mvs_stats, fstats, strict=True)}
        info = {"method": self.name, "version": VERSION, "quality": params.quality,
                "poses": poses, "views_in": n_in if n_in is not None else sfm_info.get("total"),
                "views": len(views), "mvs_size": [mvs_cams[0].width, mvs_cams[0].height],
                "neighbours": {views[i].id: [views[j].id for j in nbrs[i]]
                               for i in range(len(views))},
                "min_consistent": min_cons, "voxel_size": voxel, "fusion_pool": pool,
                "depth_extent": extent,
                "vertices": len(v), "triangles": len(f),
                "mean_vertex_confidence": float(conf.mean()),
                "seconds": {"total": seconds, "mvs": t_mvs, "geometric": t_geom,
                            "filter": t_filter,
                            "fusion": t_fuse},
                "per_view": per_view, **sfm_info}
        out.metadata["reconstruct"] = json.loads(json.dumps(info, default=float))
        out.add_history(EditRecord(
            editor="reconstruct", plugin="mvframe_datasets.reconstruct",
            plugin_version=VERSION, params=params.model_dump(mode="json"),
            input_digest="", time=time.strftime("%Y-%m-%dT%H:%M:%S+00:00", time.gmtime()),
            seconds=seconds))
        return out

    # -- steps ------------------------------------------------------------------------------------
    def _open(self, path: Path, ctx: RunContext) -> tuple[Scene | None, bool]:
        """The input as a scene (True) or an image folder (None, False)."""
        from .sfm import image_names

        if (path / "scene.json").is_file():
            return Scene.load(path), True
        if path.is_dir() and image_names(path):
            subdirs = [p for p in path.iterdir() if p.is_dir()]
            if not subdirs:
                return None, False
        if ctx.plugins is not None:  # another capture format: import it first
            fmt = ctx.plugins.detect_dataset(path)
            adapter = ctx.plugins.get("adapter", fmt)
            return adapter.load(path, adapter.Params(), ctx.scratch("import"), ctx), True
        if path.is_dir() and image_names(path):
            return None, False
        raise InputError(f"{path}: neither an mvframe scene nor a folder of images")

    def _check_baseline(self, path: Path, cams: list[Camera], points) -> None:
        spread = camera_spread(cams)
        c = np.array([cam.center for cam in cams])
        scale = max(1.0, float(np.abs(c).max()))
        depth = None
        if points is not None and len(points):
            depth = float(np.median(np.linalg.norm(points - c.mean(0), axis=1)))
        if spread <= 1e-6 * scale or (depth is not None and spread < 1e-3 * depth):
            raise InputError(f"{path}: all {len(cams)} cameras are at one point (largest "
                             f"distance from their centre {spread:.3g}): multi-view stereo "
                             "needs the camera to move between photos, not only turn")

    def _sfm(self, path: Path, scene: Scene | None, params: ReconstructParams, preset: Preset,
             staging: Path, ctx: RunContext):
        from .sfm import (
            image_names,
            robust_similarity,
            run_sfm,
            stage_images,
            transform_camera,
            write_colmap_project,
        )

        work = ctx.scratch("sfm")
        if scene is None:  # an image folder
            names = image_names(path)
            if len(names) < 2:
                raise InputError(f"{path}: reconstruction needs at least 2 images, found "
                                 f"{len(names)}")
            res = run_sfm(path, names, work, threads=ctx.threads,
                          max_features=preset.max_features, max_image_size=1600,
                          matcher=params.matcher, seed=ctx.seed)
            project = write_colmap_project(res, path, ctx.scratch("sfm-model"))
            from mvframe_datasets.formats import ColmapAdapter

            adapter = ColmapAdapter()
            out = adapter.load(project, adapter.Params(images=str(path)), staging, ctx)
            out.name = path.name
            info = {"registered": res.registered, "total": res.total,
                    "registered_ratio": res.registered / res.total, "aligned": False}
            return out, _sparse_xyz(out), info
        # a scene: SfM on its images, aligned to its frame
        img_dir = work / "images"
        names = stage_images(scene.views, img_dir)
        cams0 = scene.cameras
        placeholder = bool(scene.metadata.get("needs_poses"))
        same = not placeholder and all(
            c.model_dump(include={"width", "height", "fx", "fy", "cx", "cy"})
            == cams0[0].model_dump(include={"width", "height", "fx", "fy", "cx", "cy"})
            for c in cams0)
        best = None
        for attempt in range(1 if placeholder else SFM_ATTEMPTS):
            res = run_sfm(img_dir, sorted(names), work / f"colmap-{attempt}",
                          threads=ctx.threads, max_features=preset.max_features,
                          max_image_size=1600, matcher=params.matcher,
                          intrinsics=cams0[0] if same else None, seed=ctx.seed + attempt)
            reg = [(names[n], c) for n, c in res.cameras.items()]
            ids = [vid for vid, _ in reg]
            src = np.array([c.center for _, c in reg])
            if placeholder:  # nothing to align to: SfM's frame becomes the scene's
                s, R, T, inl = 1.0, np.eye(3), np.zeros(3), np.ones(len(ids), bool)
                best = (res, reg, ids, src, src, s, R, T, inl, 0.0)
                break
            dst = np.array([scene.view(vid).camera.center for vid in ids])
            ext = max(camera_extent([scene.view(i).camera for i in ids]), 1e-9)
            # the cameras' forward and down axes (rows of R) pin the rotation about the
            # line of a walk's centres
            axes = np.array([np.asarray(c.R)[[2, 1]] for _, c in reg])
            true_axes = np.array([np.asarray(scene.view(vid).camera.R)[[2, 1]] for vid in ids])
            s, R, T, inl = robust_similarity(src, dst, 0.05 * ext, seed=ctx.seed,
                                             src_axes=axes, dst_axes=true_axes)
            err = float(np.median(np.linalg.norm(s * src @ R.T + T - dst, axis=1))) / ext
            if best is None or (inl.sum(), -err) > (best[8].sum(), -best[9]):
                best = (res, reg, ids, src, dst, s, R, T, inl, err)
            if inl.mean() >= 0.8 and err <= SFM_MAX_ERROR:
                break
            ctx.logger.warning("reconstruct: SfM attempt %d disagrees with the scene's poses "
                               "(%d of %d views within 5 %% of the camera extent, median "
                               "centre error %.1f %% of it)%s", attempt + 1, int(inl.sum()),
                               len(ids), 100 * err,
                               "; trying another seed" if attempt + 1 < SFM_ATTEMPTS else "")
        assert best is not None
        res, reg, ids, src, dst, s, R, T, inl, _ = best
        out = scene.derive(staging)
        if placeholder:
            out.metadata.pop("needs_poses", None)
            for vid in scene.view_ids:
                out.set_view_metadata(vid, needs_poses=False)
        for vid, c in reg:
            old = scene.view(vid).camera
            new = transform_camera(c, s, R, T)
            if not same:  # intrinsics estimated per image: take SfM's, at the view's size
                new = new.model_copy(update={"width": old.width, "height": old.height})
            else:
                new = old.with_pose(new.R, new.t)
            out.set_camera(vid, new)
        if len(ids) < len(scene):
            keep = [v for v in out.views if v.id in set(ids)]
            out = Scene(keep, name=out.name, up=out._up, metric_scale=out.metric_scale,
                        lighting=out.lighting, files=out.files, metadata=out.metadata,
                        history=out.history, staging=staging)
        pts = s * res.points @ R.T + T
        if placeholder:
            return out, pts, {"registered": res.registered, "total": res.total,
                              "registered_ratio": res.registered / res.total,
                              "aligned": False}
        resid = np.linalg.norm(s * src @ R.T + T - dst, axis=1)
        info = {"registered": res.registered, "total": res.total,
                "registered_ratio": res.registered / res.total, "aligned": True,
                "sfm_attempts": attempt + 1,
                "alignment": {"scale": s, "inliers": int(inl.sum()),
                              "median_centre_error": float(np.median(resid)),
                              "unregistered": sorted(set(scene.view_ids) - set(ids))}}
        return out, pts, info
