"""``mvframe demo``: the main job on the built-in example, end to end.

It makes the example scene (cached beside the output), runs the chain of every installed
editor that declares ``demo_params``, renders a held-out view with the reference renderer
before and after the edits, and writes a contact sheet PNG and an HTML page with figures.
"""

from __future__ import annotations

import html
import json
import shutil
import time
from pathlib import Path

import numpy as np

from .core import imageio, metrics
from .core.chain import Step, run_chain
from .core.context import RunContext
from .core.plugins import PluginManager
from .core.scene import Scene


def _example(cache: Path, ctx: RunContext) -> Path:
    from .core.example import make_room_scene

    scene = cache / "example-room-16x320x240-seed0"
    if not (scene / "scene.json").is_file():
        if scene.exists():
            shutil.rmtree(scene)
        make_room_scene(scene, views=16, width=320, height=240, seed=0)
    return scene


def _sheet(rows: list[tuple[str, list[tuple[str, np.ndarray]]]], path: Path) -> None:
    """Contact sheet: one row per entry, images side by side (labels go in the HTML)."""
    from PIL import Image

    tiles = [[imageio.to_uint8(img) for _, img in imgs] for _, imgs in rows]
    h = max(t.shape[0] for r in tiles for t in r)
    w = max(t.shape[1] for r in tiles for t in r)
    cols = max(len(r) for r in tiles)
    sheet = np.full((len(tiles) * (h + 8) + 8, cols * (w + 8) + 8, 3), 255, np.uint8)
    for i, r in enumerate(tiles):
        for j, t in enumerate(r):
            y, x = 8 + i * (h + 8), 8 + j * (w + 8)
            sheet[y : y + t.shape[0], x : x + t.shape[1]] = t
    Image.fromarray(sheet).save(path)


def run_demo(out: Path, ctx: RunContext, plugins: PluginManager) -> Path:
    """Run the demo into ``out`` (replaced if it exists); returns the HTML page's path."""
    out = Path(out)
    cache = out.parent / ".mvframe-demo-cache"
    cache.mkdir(parents=True, exist_ok=True)
    ctx.cache_dir = cache / "buffers"
    t_start = time.perf_counter()
    scene_path = _example(cache, ctx)
    scene = Scene.load(scene_path)
    renderer = plugins.get("renderer", "ulr")
    held_out = scene.view_ids[len(scene) // 3]
    figures: dict[str, dict] = {}

    tmp_out = out.parent / f".{out.name}.demo-tmp"
    shutil.rmtree(tmp_out, ignore_errors=True)
    tmp_out.mkdir(parents=True)
    steps = []
    for e in plugins.available("editor"):
        demo = getattr(e.cls, "demo_params", None)
        if demo is not None:
            steps.append(Step(e.name, e.cls.Params.model_validate(demo)))
    edited = scene
    if steps:
        edited = run_chain(scene_path, steps, tmp_out / "edited-scene", plugins, ctx)

    v = scene.view(held_out)
    gt = v.image()
    t0 = time.perf_counter()
    before, aux = renderer.render(scene, v.camera, renderer.Params(), ctx, exclude=(held_out,))
    t_render = time.perf_counter() - t0
    cov = aux["coverage"] > 0
    figures["ulr (held-out view, input scene)"] = {
        **metrics.image_metrics(before, gt, cov), "seconds": t_render,
        "coverage": float(cov.mean())}
    rows = [("input scene", [("photo", gt), ("ULR from the other views", before)])]
    if steps:
        after, aux2 = renderer.render(edited, v.camera, renderer.Params(), ctx,
                                      exclude=(held_out,))
        rows.append(("edited: " + " -> ".join(s.editor for s in steps),
                     [("edited photo", edited.view(held_out).image()), ("ULR", after)]))
        figures["ulr (held-out view, edited scene)"] = {
            "mean_change": float(np.abs(after - before).mean())}
    _sheet(rows, tmp_out / "contact_sheet.png")
    total = time.perf_counter() - t_start
    (tmp_out / "figures.json").write_text(json.dumps(figures, indent=1, default=float))
    lines = [
        "<!doctype html><meta charset=utf-8><title>mvframe demo</title>",
        "<h1>mvframe demo</h1>",
        f"<p>Scene: {html.escape(str(scene_path))} ({len(scene)} views). Held-out view "
        f"<code>{held_out}</code>. Steps: "
        + (html.escape(" → ".join(s.editor for s in steps)) if steps else
           "none (no installed editor declares demo parameters)") + f". Total {total:.1f} s.</p>",
        "<p>Rows: " + "; ".join(html.escape(r[0] + ": " + ", ".join(n for n, _ in r[1]))
                                 for r in rows) + "</p>",
        "<img src=contact_sheet.png alt='contact sheet'>",
        "<h2>Figures</h2><table border=1 cellpadding=4><tr><th>what</th><th>metric</th>"
        "<th>value</th></tr>",
    ]
    for what, m in figures.items():
        for k, val in m.items():
            lines.append(f"<tr><td>{html.escape(what)}</td><td>{k}</td><td>{val:.4g}</td></tr>")
    lines.append("</table>")
    (tmp_out / "index.html").write_text("\n".join(lines) + "\n")
    if out.exists():
        shutil.rmtree(out)
    tmp_out.rename(out)
    return out / "index.html"
