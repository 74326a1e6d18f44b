"""``mvframe bench reconstruct``: accuracy and completeness of our proxy against the true
mesh, side by side with the baseline, a Poisson mesh of the SfM points.

Definitions (docs/benchmarks.md keys):

- ``accuracy``: share of points sampled uniformly (by area) on the reconstructed surface
  that lie within ``tau`` of the true mesh; ``tau`` = 1% of the true mesh's bounding-box
  diagonal.
- ``completeness``: share of points sampled on the true surface *seen by at least one input
  view* (unoccluded, in front, inside the image) that lie within ``tau`` of the
  reconstruction; ``completeness_all`` counts every true-surface sample (unseen ones too).
- ``accuracy_10cm`` / ``completeness_10cm``: the same at tau = 10 cm when the scene's
  ``metric_scale`` is known.
- ``registered_ratio``: views registered by SfM / views (1.0 with given poses);
  ``seconds_per_view``: wall time of the whole method / views; ``peak_memory_mb``: peak RSS
  of this process so far.

Where the true mesh comes from, in order: ``scene.files['gt']/mesh.ply`` (``mvframe synth
outdoor``, docs/synthetic.md); a scene file named ``gt_mesh``; the scene's own proxy when
``metadata`` says it is exact (``--truth proxy`` or the example room, whose proxy is the
mesh its images were ray cast from). Without one the benchmark refuses, saying so. Our
method never sees the true mesh: the scene handed to the reconstructor has its proxy
removed.

The baseline: the SfM points (pycolmap incremental mapping on the scene's images, aligned to
the scene's frame), normals by open3d (oriented towards the cameras that see them), meshed
by ``pycolmap.poisson_meshing`` (which reads a PLY with normals); open3d's screened Poisson
is used instead if pycolmap's fails, and the result says which (``baseline_impl``).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from mvframe import Benchmark, InputError, Params, Proxy, RunContext, Scene

METRIC_TAU_M = 0.10


# -- metrics --------------------------------------------------------------------------------------
def sample_surface(vertices: np.ndarray, faces: np.ndarray, count: int,
                   seed: int = 0) -> np.ndarray:
    """``count`` points (count, 3) uniformly by area on a triangle mesh."""
    tri = vertices[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    if area.sum() <= 0:
        return np.zeros((0, 3))
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(faces), count, p=area / area.sum())
    r1, r2 = rng.random(count), rng.random(count)
    s = np.sqrt(r1)
    a, b, c = (1 - s), s * (1 - r2), s * r2
    t = tri[idx]
    return a[:, None] * t[:, 0] + b[:, None] * t[:, 1] + c[:, None] * t[:, 2]


def distance_to_mesh(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Unsigned distance (N,) of points (N, 3) to a triangle mesh (open3d RaycastingScene)."""
    import open3d as o3d
    import open3d.core as o3c

    if len(faces) == 0:
        return np.full(len(points), np.inf)
    rs = o3d.t.geometry.RaycastingScene()
    rs.add_triangles(o3c.Tensor(vertices.astype(np.float32)),
                     o3c.Tensor(faces.astype(np.uint32)))
    return rs.compute_distance(o3c.Tensor(points.astype(np.float32))).numpy().astype(np.float64)


def seen_by_any(proxy: Proxy, points: np.ndarray, cameras) -> np.ndarray:
    """Whether each point (N, 3) on ``proxy`` is visible in at least one camera (N,) bool."""
    seen = np.zeros(len(points), bool)
    for cam in cameras:
        todo = ~seen
        if todo.any():
            seen[todo] |= proxy.visible(cam, points[todo], rel_tol=0.005)
    return seen


def surface_scores(rec: Proxy | None, truth: Proxy, cameras, tau: float,
                   metric_tau: float | None = None, samples: int = 100_000,
                   seed: int = 0) -> dict[str, float]:
    """``accuracy``, ``completeness`` (seen true surface), ``completeness_all`` at ``tau``;
    the ``_10cm`` pair at ``metric_tau`` (scene units) when given."""
    gt_pts = sample_surface(truth.vertices, truth.faces, samples, seed)
    seen = seen_by_any(truth, gt_pts, cameras)
    if rec is None or len(rec.faces) == 0:
        out = {"accuracy": 0.0, "completeness": 0.0, "completeness_all": 0.0}
        if metric_tau is not None:
            out.update({"accuracy_10cm": 0.0, "completeness_10cm": 0.0})
        return out
    rec_pts = sample_surface(rec.vertices, rec.faces, samples, seed + 1)
    d_acc = distance_to_mesh(rec_pts, truth.vertices, truth.faces)
    d_comp = distance_to_mesh(gt_pts, rec.vertices, rec.faces)
    out = {"accuracy": float((d_acc < tau).mean()),
           "completeness": float((d_comp[seen] < tau).mean()) if seen.any() else 0.0,
           "completeness_all": float((d_comp < tau).mean())}
    if metric_tau is not None:
        out["accuracy_10cm"] = float((d_acc < metric_tau).mean())
        out["completeness_10cm"] = (float((d_comp[seen] < metric_tau).mean())
                                    if seen.any() else 0.0)
    return out


def true_mesh(scene: Scene, truth: str = "auto") -> tuple[Proxy, str]:
    """The scene's true mesh and where it came from (see the module docstring)."""
    gt = scene.files.get("gt")
    if truth in ("auto", "gt") and gt is not None and (Path(gt) / "mesh.ply").is_file():
        return Proxy.load(Path(gt) / "mesh.ply"), "gt/mesh.ply"
    gm = scene.files.get("gt_mesh")
    if truth in ("auto", "gt") and gm is not None and Path(gm).is_file():
        return Proxy.load(gm), "files.gt_mesh"
    exact = truth == "proxy" or scene.name == "example-room"
    if exact and scene.has_proxy:
        return scene.proxy, "scene proxy (exact)"
    raise InputError("bench reconstruct: the scene has no true mesh: expected gt/mesh.ply "
                     "(mvframe synth outdoor), a scene file 'gt_mesh', or --truth proxy for "
                     "a scene whose proxy is exact (the example room)")


# -- the baseline ---------------------------------------------------------------------------------
def poisson_baseline(points: np.ndarray, cameras, workdir: Path,
                     depth: int = 9) -> tuple[Proxy | None, str]:
    """Poisson mesh of sparse points (P, 3): normals estimated by open3d and oriented
    towards the nearest camera; meshed by pycolmap.poisson_meshing, else open3d."""
    import open3d as o3d

    if len(points) < 50:
        return None, "none (fewer than 50 points)"
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
    c = np.array([cam.center for cam in cameras])
    nrm = np.asarray(pcd.normals)
    near = c[np.argmin(((points[:, None] - c[None]) ** 2).sum(-1), axis=1)]
    flip = np.einsum("ij,ij->i", nrm, near - points) < 0
    nrm[flip] *= -1
    pcd.normals = o3d.utility.Vector3dVector(nrm)
    ply = workdir / "fused.ply"
    o3d.io.write_point_cloud(str(ply), pcd)
    out = workdir / "meshed-poisson.ply"
    try:
        import pycolmap

        opts = pycolmap.PoissonMeshingOptions()
        opts.depth = depth
        opts.color = False
        pycolmap.poisson_meshing(ply, out, opts)
        m = o3d.io.read_triangle_mesh(str(out))
        if len(m.triangles) == 0:
            raise RuntimeError("empty mesh")
        impl = "pycolmap.poisson_meshing"
    except Exception as exc:  # noqa: BLE001 - fall back and say so
        m, dens = o3d.geometry.TriangleMesh.create_from_point_cloud_poisson(pcd, depth=depth)
        dens = np.asarray(dens)
        m.remove_vertices_by_mask(dens < np.quantile(dens, 0.1))
        impl = f"open3d create_from_point_cloud_poisson (pycolmap failed: {exc})"
    v, f = np.asarray(m.vertices), np.asarray(m.triangles)
    if len(f) == 0:
        return None, impl + " (empty)"
    return Proxy(v, f), impl


# -- the benchmark --------------------------------------------------------------------------------
class ReconstructBenchParams(Params):
    quality: Literal["low", "medium", "high"] = Field("medium", description="--quality of "
                                                      "the reconstruction")
    poses: Literal["keep", "sfm"] = Field("keep", description="give the scene's poses, or "
                                          "estimate them with SfM (aligned to the scene)")
    truth: Literal["auto", "gt", "proxy"] = Field(
        "auto", description="true mesh: gt/mesh.ply, else an exact proxy (example room)")
    baseline: bool = Field(True, description="also run the Poisson-of-SfM-points baseline")
    views: int = Field(10, ge=2, description="views of the example room (without --scene)")
    size: str = Field("200x150", description="image size of the example room")
    samples: int = Field(100_000, ge=1000, description="surface samples per mesh")


class ReconstructBenchmark(Benchmark):
    """Our CPU reconstruction against the true mesh (accuracy, completeness at tau = 1% of
    the scene diagonal, and at 10 cm when metric), beside a Poisson mesh of the SfM points.
    Without --scene it runs on a generated example room."""

    name = "reconstruct"
    summary = "CPU reconstruction: accuracy/completeness vs true mesh, Poisson-SfM baseline"
    needs_scene = False
    Params = ReconstructBenchParams

    def run(self, scene_path, params: ReconstructBenchParams,
            ctx: RunContext) -> dict[str, Any]:
        from mvframe.core.benchmarks import peak_memory_mb

        from .pipeline import CpuReconstructor, ReconstructParams
        from .sfm import robust_similarity, run_sfm, stage_images

        with tempfile.TemporaryDirectory(prefix="mvframe-bench-rec-") as tmp:
            tmp = Path(tmp)
            if scene_path is None:
                from mvframe.core.example import make_room_scene, parse_size

                w, h = parse_size(params.size)
                scene = make_room_scene(tmp / "room", params.views, w, h, ctx.seed)
                label = f"example room, {params.views} views, {params.size}"
            else:
                scene = Scene.load(scene_path)
                label = str(scene_path)
            truth, truth_src = true_mesh(scene, params.truth)
            # the reconstructor gets the scene without any proxy
            inp = scene.derive(tmp / "input-staging")
            inp.set_proxy(None)
            inp.save(tmp / "input")
            tau = 0.01 * truth.extent()
            metric_tau = (METRIC_TAU_M / scene.metric_scale) if scene.metric_scale else None
            t0 = time.perf_counter()
            rec = CpuReconstructor().reconstruct(
                tmp / "input", ReconstructParams(quality=params.quality, poses=params.poses),
                tmp / "rec-staging", ctx)
            secs = time.perf_counter() - t0
            info = rec.metadata["reconstruct"]
            ours = surface_scores(rec.proxy, truth, scene.cameras, tau, metric_tau,
                                  params.samples, ctx.seed)
            ours.update({"registered_ratio": float(info.get("registered_ratio", 1.0)),
                         "seconds_per_view": secs / len(scene),
                         "peak_memory_mb": peak_memory_mb(),
                         "mean_vertex_confidence": info["mean_vertex_confidence"]})
            results: dict[str, dict[str, Any]] = {"ours": ours}
            notes = {"truth": truth_src, "tau": tau, "metric_tau": metric_tau}
            if params.baseline:
                t0 = time.perf_counter()
                work = tmp / "baseline"
                names = stage_images(scene.views, work / "images")
                from .pipeline import PRESETS

                cams0 = scene.cameras
                try:
                    res = run_sfm(work / "images", sorted(names), work / "colmap",
                                  threads=ctx.threads,
                                  max_features=PRESETS[params.quality].max_features,
                                  max_image_size=1600, intrinsics=cams0[0], seed=ctx.seed)
                    ids = [names[n] for n in res.cameras]
                    src = np.array([c.center for c in res.cameras.values()])
                    dst = np.array([scene.view(i).camera.center for i in ids])
                    ext = float(np.linalg.norm(dst.max(0) - dst.min(0)))
                    s, R, T, _ = robust_similarity(src, dst, 0.05 * max(ext, 1e-9))
                    pts = s * res.points @ R.T + T
                    base, impl = poisson_baseline(pts, scene.cameras, work)
                    reg = res.registered / res.total
                except InputError as exc:
                    base, impl, reg = None, f"none (SfM failed: {exc})", 0.0
                bsecs = time.perf_counter() - t0
                b = surface_scores(base, truth, scene.cameras, tau, metric_tau,
                                   params.samples, ctx.seed)
                b.update({"registered_ratio": reg, "seconds_per_view": bsecs / len(scene),
                          "peak_memory_mb": peak_memory_mb()})
                results["poisson_sfm"] = b
                notes["baseline_impl"] = impl
            return {"scene": label, "ours": "ours", "results": results, "notes": notes}
