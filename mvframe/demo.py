"""``mvframe demo``: the main job on a built-in example, end to end.

It synthesises a small outdoor scene (fixed seed, cached beside the output), reconstructs
its proxy on the CPU (cached), runs the chain of every installed editor that declares
``demo_params``, renders a held-out view with the reference renderer before and after the
edits, and writes a contact sheet PNG and an HTML page with the figures. Everything goes
through the plugin manager: without the outdoor synthesizer or a reconstructor it falls
back to the example room, whose proxy is exact.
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
from .core.errors import InputError
from .core.paths import atomic_directory
from .core.plugins import PluginManager
from .core.scene import Scene

#: the demo's synthetic scene: small enough for a few minutes on 2 cores
OUTDOOR = {"seed": 7, "views": 8, "size": "320x240", "suns": 2, "skies": 1, "spp": 4,
           "eval_suns": 1, "variant": "street"}


def _cached(folder: Path, make) -> Path:
    if not (folder / "scene.json").is_file():
        if folder.exists():
            shutil.rmtree(folder)
        with atomic_directory(folder) as tmp:
            make(tmp)
    return folder


def _scene(cache: Path, ctx: RunContext, plugins: PluginManager, log) -> tuple[Path, str]:
    names = plugins.names("synthesizer")
    if "outdoor" in names and "cpu" in plugins.names("reconstructor"):
        syn = plugins.entry("synthesizer", "outdoor").cls
        key = "-".join(f"{v}" for v in OUTDOOR.values())
        t0 = time.perf_counter()
        raw = _cached(cache / f"outdoor-{key}",
                      lambda tmp: syn().generate(syn.Params.model_validate(OUTDOOR), tmp, ctx))
        log("synthesised", raw, time.perf_counter() - t0)
        rec = plugins.entry("reconstructor", "cpu").cls

        def reconstruct(tmp: Path) -> None:
            staging = tmp / ".staging"
            s = rec().reconstruct(raw, rec.Params.model_validate({"quality": "low"}), staging,
                                  ctx)
            s.write_into(tmp, move_from=tmp)
            shutil.rmtree(staging, ignore_errors=True)

        t0 = time.perf_counter()
        # a new version of the method reconstructs anew
        version = getattr(rec, "version", "")
        out = _cached(cache / f"outdoor-{key}-reconstructed{version and '-' + version}",
                      reconstruct)
        log("reconstructed", out, time.perf_counter() - t0)
        return out, "synthetic street (mvframe synth outdoor), proxy from mvframe reconstruct"
    from .core.example import ExampleRoom

    out = _cached(cache / "example-room-16x320x240",
                  lambda tmp: ExampleRoom().generate(
                      ExampleRoom.Params(views=16, size="320x240"), tmp, ctx))
    return out, "example room (exact proxy)"


def _sheet(rows: list[list[np.ndarray]], path: Path) -> None:
    """Contact sheet: one row per entry, images side by side (labels go in the HTML)."""
    from PIL import Image

    tiles = [[imageio.to_uint8(img) for img in r] for r in rows]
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
    timings: list[tuple[str, float]] = []

    def log(what, path, secs):
        timings.append((what, secs))
        ctx.progress.track(f"demo: {what} ({path.name})", 1).advance()

    t_start = time.perf_counter()
    scene_path, description = _scene(cache, ctx, plugins, log)
    scene = Scene.load(scene_path)
    renderer = plugins.get("renderer", "ulr")
    held_out = scene.view_ids[len(scene) // 2]
    shown = scene.view_ids[max(0, len(scene) // 2 - 1)]

    steps, skipped = [], []
    for e in plugins.available("editor"):
        demo = getattr(e.cls, "demo_params", None)
        if demo is None:
            continue
        params = e.cls.Params.model_validate(demo)
        try:
            e.cls().check(scene, params)
        except InputError as exc:
            skipped.append(f"{e.name}: {exc}")
            continue
        steps.append(Step(e.name, params))
    work = out.parent / f".{out.name}.demo-tmp"
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    edited = scene
    if steps:
        t0 = time.perf_counter()
        edited = run_chain(scene_path, steps, work / "edited-scene", plugins, ctx,
                           keep_intermediate=True)
        timings.append(("chain " + " → ".join(s.editor for s in steps),
                        time.perf_counter() - t0))

    figures: dict[str, dict] = {}
    v = scene.view(held_out)
    photo = v.image()
    t0 = time.perf_counter()
    before, aux = renderer.render(scene, v.camera, renderer.Params(), ctx, exclude=(held_out,))
    cov = aux["coverage"] > 0
    figures["ULR, held-out view, input scene"] = {
        **metrics.image_metrics(before, photo, cov), "seconds": time.perf_counter() - t0,
        "coverage": float(cov.mean())}
    rows = [[scene.view(shown).image(), edited.view(shown).image()], [photo, before]]
    labels = [f"view {shown}: input photo | after the edits",
              f"view {held_out}: photo | ULR from the other views (input scene)"]
    if steps:
        after, _ = renderer.render(edited, v.camera, renderer.Params(), ctx,
                                   exclude=(held_out,))
        rows[1].append(after)
        labels[1] += " | ULR of the edited scene"
        gt = scene.files.get("gt")
        # the scene after each step: a step that changes the light (relight) is compared
        # with the truth under the captured light too, so only the steps before it
        # measure the removal
        by_step = {f"psnr_after_{st.editor}": Scene.load(work / "edited-scene" / "steps" /
                                                         f"{i:02d}-{st.editor}")
                   for i, st in enumerate(steps, 1)}
        for k in (shown, held_out):
            truth = gt / "composite_noobj" / f"{k}.exr" if gt else None
            m = scene.view(k).mask("removable")
            if truth is not None and truth.is_file() and m is not None and m.any():
                t = imageio.read_image(truth, "linear_exr")
                row = {"psnr_input": metrics.psnr(scene.view(k).image(), t, m)}
                row.update({key: metrics.psnr(sc.view(k).image(), t, m)
                            for key, sc in by_step.items()})
                figures[f"view {k}, removed region vs object-free truth"] = row
    _sheet(rows, work / "contact_sheet.png")
    total = time.perf_counter() - t_start
    (work / "figures.json").write_text(json.dumps(
        {"scene": description, "figures": figures, "timings_s": dict(timings),
         "total_s": total}, indent=1, default=float))
    steps_text = " → ".join(s.editor for s in steps) if steps else "none"
    lines = [
        "<!doctype html><meta charset=utf-8><title>mvframe demo</title>",
        "<h1>mvframe demo</h1>",
        f"<p>{html.escape(description)}: {len(scene)} views at "
        f"{scene.views[0].camera.width}x{scene.views[0].camera.height}. Chain: "
        f"{html.escape(steps_text)}. Total {total:.1f} s.</p>",
        "<ol>" + "".join(f"<li>{html.escape(t)}</li>" for t in labels) + "</ol>",
        "<img src=contact_sheet.png alt='contact sheet'>",
        "<h2>Figures</h2><table border=1 cellpadding=4><tr><th>what</th><th>metric</th>"
        "<th>value</th></tr>",
    ]
    for what, m in figures.items():
        for key, val in m.items():
            lines.append(f"<tr><td>{html.escape(what)}</td><td>{key}</td>"
                         f"<td>{val:.4g}</td></tr>")
    lines.append("</table><h2>Timings</h2><ul>")
    lines += [f"<li>{html.escape(w)}: {s:.1f} s</li>" for w, s in timings]
    lines.append("</ul>")
    if skipped:
        lines.append("<p>Left out: " + html.escape("; ".join(skipped)) + "</p>")
    (work / "index.html").write_text("\n".join(lines) + "\n")
    if out.exists():
        shutil.rmtree(out)
    work.rename(out)
    return out / "index.html"
