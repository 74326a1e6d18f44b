"""``mvframe bench import``: how long importing a capture takes (issue 3: import decodes no
image beyond its header for pinhole models): a given capture (``--scene PATH``, any
format an adapter detects) or a generated 300-view COLMAP model."""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

import mvframe


class ImportBenchParams(mvframe.Params):
    views: int = Field(300, ge=2, description="views of the generated model (no --scene)")
    size: str = Field("1024x768", description="image size of the generated model WxH")
    format: str | None = Field(None, description="adapter (default: detected)")
    repeats: int = Field(3, ge=1, description="imports timed (the best is reported)")


def _generated_model(folder: Path, views: int, w: int, h: int, ctx) -> Path:
    """A COLMAP text project of ``views`` pinhole cameras sharing one JPEG (hard links),
    written by the COLMAP exporter."""
    from PIL import Image

    from .exporters import ColmapExporter

    src = folder / "src"
    src.mkdir(parents=True)
    rng = np.random.default_rng(ctx.seed)
    Image.fromarray(rng.integers(0, 256, (h, w, 3), dtype=np.uint8)).save(src / "base.jpg")
    cams, paths = [], []
    for i in range(views):
        p = src / f"{i:04d}.jpg"
        os.link(src / "base.jpg", p)
        a = 2 * np.pi * i / views
        cams.append(mvframe.Camera.look_at(f"v{i:04d}", [10 * np.cos(a), 10 * np.sin(a), 1.6],
                                           [0, 0, 1], [0, 0, 1], w, h, 60.0))
        paths.append(p)
    scene = mvframe.Scene.new(folder / "staging", cams, paths)
    out = folder / "colmap"
    out.mkdir()
    ColmapExporter().export(scene, out, ColmapExporter.Params(), ctx)
    return out


class ImportBenchmark(mvframe.Benchmark):
    """Import time of a capture (detect, parse, undistort where needed, save)."""

    name = "import"
    summary = "import time of a capture or of a generated 300-view COLMAP model"
    needs_scene = False
    Params = ImportBenchParams

    def run(self, scene_path, params: ImportBenchParams, ctx) -> dict[str, Any]:
        from mvframe.core.example import parse_size

        pm = ctx.plugins
        with tempfile.TemporaryDirectory(prefix="mvframe-bench-") as tmp:
            tmp = Path(tmp)
            if scene_path is None:
                w, h = parse_size(params.size)
                path = _generated_model(tmp / "gen", params.views, w, h, ctx)
                label = f"generated COLMAP text model, {params.views} pinhole views {params.size}"
            else:
                path, label = Path(scene_path), str(scene_path)
            fmt = params.format or pm.detect_dataset(path)
            adapter = pm.get("adapter", fmt)
            times, peaks, n = [], [], 0
            for i in range(params.repeats):
                out = tmp / f"out{i}"

                def once(out=out, i=i):
                    staging = tmp / f"staging{i}"
                    scene = adapter.load(path, adapter.Params(), staging, ctx)
                    scene.save(out)
                    shutil.rmtree(staging, ignore_errors=True)
                    return len(scene)

                n, secs, peak = mvframe.measure(once)
                times.append(secs)
                peaks.append(peak)
                shutil.rmtree(out, ignore_errors=True)
        best = min(times)
        return {"scene": label, "ours": fmt, "results": {fmt: {
            "seconds": best, "seconds_per_view": best / max(1, n), "views": n,
            "peak_memory_mb": max(peaks)}}}
