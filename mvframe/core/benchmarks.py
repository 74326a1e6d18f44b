"""The core's benchmarks (ray casting, ULR, streaming) and what every benchmark shares:
machine description, peak memory, result printing."""

from __future__ import annotations

import json
import os
import platform
import resource
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

from .components import Benchmark, Params
from .context import RunContext


def machine_info() -> dict[str, Any]:
    """Where a benchmark ran: CPU, cores available, memory, versions, date."""
    cpu = platform.processor()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        import psutil

        mem = round(psutil.virtual_memory().total / 2**30, 1)
    except ImportError:
        pass
    import torch

    return {"cpu": cpu, "cores": len(os.sched_getaffinity(0)), "memory_gb": mem,
            "python": platform.python_version(), "numpy": np.__version__,
            "torch": torch.__version__, "platform": platform.platform(),
            "date": datetime.now(UTC).isoformat(timespec="seconds")}


def peak_memory_mb() -> float:
    """Peak resident set size of this process so far, in MiB (the ``peak_memory_mb`` key)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def measure(fn, *args, interval: float = 0.02, **kwargs):
    """Run ``fn(*args, **kwargs)``; returns ``(result, seconds, peak_memory_mb)`` where the
    peak is the largest resident set size of this process sampled while ``fn`` ran (MiB),
    so methods measured one after another in one process each get their own figure."""
    import threading

    import psutil

    proc = psutil.Process()
    peak = [proc.memory_info().rss]
    stop = threading.Event()

    def sample() -> None:
        while not stop.wait(interval):
            peak[0] = max(peak[0], proc.memory_info().rss)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    try:
        result = fn(*args, **kwargs)
    finally:
        seconds = time.perf_counter() - t0
        stop.set()
        th.join()
        peak[0] = max(peak[0], proc.memory_info().rss)
    return result, seconds, peak[0] / 2**20


def print_results(result: dict[str, Any]) -> None:
    """A table of ``results`` (method x metric) on stdout."""
    res = result.get("results", {})
    keys: list[str] = []
    for m in res.values():
        for k in m:
            if k not in keys:
                keys.append(k)
    print(f"benchmark {result.get('benchmark')}  scene {result.get('scene')}  ours "
          f"{result.get('ours')}")
    w = max([len(k) for k in res] + [8])
    print(" " * (w + 2) + "  ".join(f"{k:>16}" for k in keys))
    for name, m in res.items():
        cells = []
        for k in keys:
            v = m.get(k)
            cells.append(f"{v:>16.4g}" if isinstance(v, (int, float)) else f"{str(v):>16}")
        print(f"{name:<{w}}  " + "  ".join(cells))


# -- ray casting ---------------------------------------------------------------------------------
def terrain_mesh(triangles: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A bumpy height-field grid with about ``triangles`` triangles."""
    n = max(2, int(np.sqrt(triangles / 2)) + 1)
    rng = np.random.default_rng(seed)
    xs = np.linspace(-1, 1, n)
    xx, yy = np.meshgrid(xs, xs)
    zz = 0.1 * np.sin(7 * xx) * np.cos(5 * yy) + 0.01 * rng.standard_normal(xx.shape)
    v = np.stack([xx, yy, zz], -1).reshape(-1, 3)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    f = np.concatenate([np.stack([a, b, d], -1).reshape(-1, 3),
                        np.stack([a, d, c], -1).reshape(-1, 3)])
    return v, f


class RaycastParams(Params):
    triangles: int = Field(1_000_000, gt=0, description="triangles in the test mesh")
    rays: int = Field(1_000_000, gt=0, description="rays cast")
    threads: int = Field(2, ge=1, description="threads for both ray casters")
    repeats: int = Field(5, ge=1, description="casts timed (the best is reported)")


class RaycastBenchmark(Benchmark):
    """Proxy ray casting (direct Embree 4, batched, threaded) against open3d's
    RaycastingScene on the same mesh and rays: scattered random rays (the issue's case) and
    one camera's rays in pixel order (the common case in mvframe: depth maps)."""

    name = "raycast"
    summary = "ray casting throughput: mvframe Proxy vs open3d RaycastingScene"
    needs_scene = False
    Params = RaycastParams

    def run(self, scene_path, params: RaycastParams, ctx: RunContext) -> dict[str, Any]:
        import open3d as o3d

        from .camera import Camera
        from .proxy import Proxy

        v, f = terrain_mesh(params.triangles, ctx.seed)
        rng = np.random.default_rng(ctx.seed)
        o = np.column_stack([rng.uniform(-1, 1, (params.rays, 2)),
                             np.full(params.rays, 1.0)]).astype(np.float32)
        d = rng.normal(size=(params.rays, 3)).astype(np.float32) * 0.3
        d[:, 2] = -1
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # a camera looking down at the terrain with about as many pixels as rays
        w = int(np.sqrt(params.rays * 4 / 3))
        cam = Camera.look_at("top", [0.0, -0.4, 1.6], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0],
                             w, max(1, params.rays // w), 70)
        c_origin, c_dirs = cam.rays()
        c_dirs = np.ascontiguousarray(c_dirs.reshape(-1, 3), dtype=np.float32)

        proxy = Proxy(v, f, threads=params.threads)
        t0 = time.perf_counter()
        backend = proxy._embree().backend
        build_ours = time.perf_counter() - t0
        proxy.intersect(o[:20000], d[:20000])  # compiles (or loads) the tracing loops
        t0 = time.perf_counter()
        rs = o3d.t.geometry.RaycastingScene(nthreads=params.threads)
        # open3d's stubs omit the defaults of Tensor(np_array, dtype=None, device=None).
        rs.add_triangles(o3d.core.Tensor(v.astype(np.float32)),  # type: ignore[call-overload]
                         o3d.core.Tensor(f.astype(np.uint32)))  # type: ignore[call-overload]
        rays = o3d.core.Tensor(np.concatenate([o, d], axis=1))  # type: ignore[call-overload]
        rs.cast_rays(rays[:1], nthreads=params.threads)  # builds its BVH
        build_o3d = time.perf_counter() - t0
        c_rays = o3d.core.Tensor(np.concatenate(  # type: ignore[call-overload]
            [np.broadcast_to(c_origin.astype(np.float32), c_dirs.shape), c_dirs], axis=1))

        results: dict[str, dict[str, Any]] = {}
        for case, ours_fn, theirs_rays in (
                ("random", lambda: proxy.intersect(o, d), rays),
                ("camera", lambda: proxy.intersect(c_origin, c_dirs), c_rays)):
            # Alternate the two so that load from other processes hits both alike; best of N.
            mine, other = [], []
            for _ in range(params.repeats):
                t0 = time.perf_counter()
                hits = ours_fn()
                mine.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                ans = rs.cast_rays(theirs_rays, nthreads=params.threads)
                other.append(time.perf_counter() - t0)
            ours, theirs = min(mine), min(other)
            t_o3d = ans["t_hit"].numpy()
            both = hits.hit & np.isfinite(t_o3d)
            n = len(t_o3d)
            suffix = "" if case == "random" else "_camera_rays"
            results["proxy" + suffix] = {
                "rays_per_second": n / ours, "seconds": ours,
                "hit_agreement": float((hits.hit == np.isfinite(t_o3d)).mean()),
                "max_t_difference": (float(np.abs(hits.t[both] - t_o3d[both]).max())
                                     if both.any() else 0.0)}
            results["open3d_raycasting_scene" + suffix] = {"rays_per_second": n / theirs,
                                                           "seconds": theirs}
        results["proxy"].update(build_seconds=build_ours, peak_memory_mb=peak_memory_mb())
        results["open3d_raycasting_scene"]["build_seconds"] = build_o3d
        return {
            "scene": f"terrain {len(f)} triangles, {params.rays} random rays and a "
                     f"{cam.width}x{cam.height} camera",
            "backend": backend,
            "ours": "proxy",
            "results": results,
        }


# -- ULR ---------------------------------------------------------------------------------------
class ULRBenchParams(Params):
    views: int = Field(20, ge=3, description="input views of the generated example scene")
    size: str = Field("640x480", description="image size WxH")
    frames: int = Field(5, ge=1, description="held-out views rendered")


class ULRBenchmark(Benchmark):
    """Leave-one-out ULR renders of the example room (or --scene): time per frame with the
    input depth buffers cached, peak memory, and image error against the held-out view."""

    name = "ulr"
    summary = "ULR leave-one-out: seconds per frame, peak memory, PSNR"
    needs_scene = False
    Params = ULRBenchParams

    def run(self, scene_path, params: ULRBenchParams, ctx: RunContext) -> dict[str, Any]:
        from . import metrics
        from .example import make_room_scene, parse_size
        from .scene import Scene
        from .ulr import ULR, DepthBuffer

        tmp = None
        if scene_path is None:
            tmp = tempfile.TemporaryDirectory(prefix="mvframe-bench-")
            w, h = parse_size(params.size)
            scene = make_room_scene(Path(tmp.name) / "room", params.views, w, h, ctx.seed)
            cache = Path(tmp.name) / "cache"
            ctx = RunContext(cache_dir=cache, threads=ctx.threads, seed=ctx.seed)
            label = f"example room, {params.views} views, {params.size}"
        else:
            scene = Scene.load(scene_path)
            label = str(scene_path)
        try:
            t0 = time.perf_counter()
            bc = ctx.buffers()
            for v in scene.views:
                bc.get(DepthBuffer, scene, v)
            depth_time = time.perf_counter() - t0
            from ._ulr_kernels import warm_up

            warm_up()  # JIT compilation (cached on disk after the first run) is not timed
            r = ULR()
            p = r.Params()
            ids = scene.view_ids[:: max(1, len(scene) // params.frames)][: params.frames]
            times, rows = [], []
            for vid in ids:
                v = scene.view(vid)
                t0 = time.perf_counter()
                img, aux = r.render(scene, v.camera, p, ctx, exclude=(vid,))
                times.append(time.perf_counter() - t0)
                gt = v.image()
                cov = aux["coverage"] > 0
                rows.append((metrics.psnr(img, gt, cov), metrics.ssim(img, gt, cov),
                             metrics.l1(img, gt, cov), float(cov.mean())))
            a = np.array(rows)
            return {"scene": label, "ours": "ulr", "results": {"ulr": {
                "seconds_per_frame": float(np.mean(times)), "seconds_per_frame_max":
                float(np.max(times)), "depth_buffer_seconds_per_view": depth_time / len(scene),
                "psnr": float(a[:, 0].mean()), "ssim": float(a[:, 1].mean()),
                "l1": float(a[:, 2].mean()), "coverage": float(a[:, 3].mean()),
                "peak_memory_mb": peak_memory_mb()}}}
        finally:
            if tmp is not None:
                tmp.cleanup()


# -- streaming -----------------------------------------------------------------------------------
class StreamParams(Params):
    views: int = Field(300, ge=1, description="views of the generated scene")
    size: str = Field("1024x768", description="image size WxH")


# The child reports VmHWM (peak RSS of its own address space, reset at exec), not
# ru_maxrss, which on Linux carries over the parent's RSS at fork time.
_STREAM_CHILD = """
import sys, time, numpy as np
from mvframe.core.scene import Scene
s = Scene.load(sys.argv[1])
t0 = time.perf_counter(); acc = np.zeros(3)
for v in s.views:
    img = v.image(); m = v.mask("remove"); acc += img[m].sum(0) if m is not None else 0
secs = time.perf_counter() - t0
hwm = [int(l.split()[1]) for l in open("/proc/self/status") if l.startswith("VmHWM")][0]
print(hwm / 1024.0, secs)
"""


class StreamBenchmark(Benchmark):
    """Iterate over every view of a generated many-view scene (image and a mask each) in a
    fresh process and report its peak memory: images must stream, not accumulate."""

    name = "stream"
    summary = "peak memory iterating a 300-view 1024x768 scene"
    needs_scene = False
    Params = StreamParams

    def run(self, scene_path, params: StreamParams, ctx: RunContext) -> dict[str, Any]:
        from .camera import Camera
        from .example import parse_size
        from .scene import Scene

        w, h = parse_size(params.size)
        with tempfile.TemporaryDirectory(prefix="mvframe-bench-") as tmpdir:
            tmp = Path(tmpdir)
            if scene_path is None:
                rng = np.random.default_rng(ctx.seed)
                tile = (rng.random((h, w, 3)) ** 2).astype(np.float32)
                from PIL import Image

                from .imageio import to_uint8

                src = tmp / "src"
                src.mkdir()
                Image.fromarray(to_uint8(tile)).save(src / "base.jpg", quality=90)
                mask = np.zeros((h, w), bool)
                mask[h // 3 : h // 2, w // 3 : w // 2] = True
                cams, paths = [], []
                for i in range(params.views):
                    p = src / f"{i:04d}.jpg"
                    os.link(src / "base.jpg", p)
                    paths.append(p)
                    cams.append(Camera(id=f"v{i:04d}", width=w, height=h, fx=w, fy=w,
                                       cx=w / 2, cy=h / 2, t=(0.1 * i, 0, 0)))
                s = Scene.new(tmp / "staging", cams, paths)
                for c in cams:
                    s.set_mask(c.id, "remove", mask)
                s.save(tmp / "scene")
                scene_path = tmp / "scene"
                label = f"generated, {params.views} views, {params.size} JPEG + mask"
            else:
                label = str(scene_path)
            out = subprocess.run([sys.executable, "-c", _STREAM_CHILD, str(scene_path)],
                                 capture_output=True, text=True, check=True)
            peak, secs = (float(x) for x in out.stdout.split())
            n = len(Scene.load(scene_path))
        return {"scene": label, "ours": "stream", "results": {"stream": {
            "peak_memory_mb": peak, "seconds_per_view": secs / n, "views": n}}}


def dump(result: dict[str, Any]) -> str:
    return json.dumps(result, indent=1, default=float)
