"""``mvframe bench inpaint``: object removal on a synthetic outdoor scene against its
object-free truth, for our planes method and the baselines ``telea`` (OpenCV, per view),
``patchmatch_per_view`` (the same PatchMatch in image space, no planes) and
``reprojection_only`` (fill from other views through the cleaned proxy, the rest Telea)."""

from __future__ import annotations

import functools
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

import mvframe

from . import patchmatch
from .editor import Inpaint, InpaintParams
from .proxyfill import Cleaning, clean_proxy
from .reproject import Source, cleaned_depth, reproject_fill
from .selection import layer_masks
from .shading import Shadows

#: the methods ``--methods`` may name: ours and the three baselines
METHODS = ("planes", "telea", "patchmatch_per_view", "reprojection_only")


class InpaintBenchParams(mvframe.Params):
    layer: str = Field("removable", description="mask layer of the objects to remove")
    dilate: int = Field(3, ge=0, description="mask dilation in pixels (all methods)")
    proxy: Literal["scene", "true"] = Field(
        "scene", description="geometry the methods use: the scene's (reconstructed) proxy, "
        "or the true mesh (for diagnosis only)")
    views: int = Field(0, ge=0, description="evaluate only the first N views (0: all)")
    methods: str = Field(",".join(METHODS), description="methods to run, comma-separated")
    shadows: Shadows = Field(
        "auto", description="the editor's --shadows for `planes` (the baselines keep "
        "them)")
    cleaning: Cleaning = Field(
        "vote", description="the editor's --cleaning, for `planes` and for the cleaned "
        "proxy `reprojection_only` fills through")
    seeds: int = Field(1, ge=1, description="run `planes` with this many seeds (the run's "
                       "--seed and the next ones) and report the mean of their figures")


def _true_background(gt: Path) -> mvframe.Proxy:
    """The true mesh without the removable objects' faces (gt/ layout of docs/synthetic.md)."""
    mesh = mvframe.Proxy.load(gt / "mesh.ply")
    inst = json.loads((gt / "instances.json").read_text())
    removable = {i["id"] for i in inst if i.get("removable")}
    with np.load(gt / "mesh_instances.npz") as z:
        fi = z["face_instance"]
    keep = ~np.isin(fi, list(removable))
    return mvframe.Proxy(mesh.vertices, mesh.faces[keep])


def _telea(image: np.ndarray, mask: np.ndarray) -> np.ndarray:
    import cv2

    u8 = mvframe.imageio.to_uint8(image)
    out = cv2.inpaint(u8, mask.astype(np.uint8) * 255, 5, cv2.INPAINT_TELEA)
    return mvframe.imageio.srgb_to_linear(out.astype(np.float32) / 255.0)


def _patchmatch(image: np.ndarray, mask: np.ndarray, seed: int) -> np.ndarray:
    s = mvframe.imageio.linear_to_srgb(image)
    out = patchmatch.inpaint(s, mask, seed=seed)
    return mvframe.imageio.srgb_to_linear(np.clip(out, 0, 1))


def _reprojection_only(scene, masks, proxy: mvframe.Proxy, ctx) -> dict[str, np.ndarray]:
    """Target pixels filled from the other views that see their cleaned-proxy point outside
    their own target, as the editor's reprojection step alone (sRGB-encoded, as the editor
    compares them); what no view sees is filled by Telea."""
    out = {}
    # each view's image decoded once, as the target and as a source of the others (the
    # results of every view are held anyway)
    linear = {v.id: functools.cache(v.image) for v in scene.views}
    sources = [Source(v.id, v.camera, cleaned_depth(proxy, v.camera), masks.get(v.id),
                      functools.cache(lambda k=v.id: mvframe.imageio.linear_to_srgb(
                          linear[k]())))
               for v in scene.views]
    for v, me in zip(scene.views, sources, strict=True):
        m = masks.get(v.id)
        img = linear[v.id]()
        if m is None or not m.any():
            out[v.id] = img
            continue
        vals, ok = reproject_fill(v.camera, m, me.depth, [s for s in sources if s is not me])
        rows, cols = np.nonzero(m)
        fill = img.copy()
        fill[rows[ok], cols[ok]] = mvframe.imageio.srgb_to_linear(vals[ok])
        rest = np.zeros_like(m)
        rest[rows[~ok], cols[~ok]] = True
        if rest.any():
            fill = np.where(rest[..., None], _telea(fill, rest), fill)
        out[v.id] = fill
    return out


#: |normal . up| of the object-free truth's surfaces: below VERTICAL a wall (within 17.5
#: degrees of vertical), above HORIZONTAL ground (within 26 degrees of horizontal)
VERTICAL, HORIZONTAL = 0.3, 0.9


def _by_layer(out: mvframe.Scene, ids: list[str], masks: dict[str, np.ndarray],
              images: dict[str, np.ndarray], truth: dict[str, np.ndarray],
              sunlit: dict[str, Path] | None = None,
              upness: Callable[[str], np.ndarray] | None = None) -> dict[str, float]:
    """The editor's removed pixels split by its own layers: ``psnr_synthesised`` and
    ``psnr_reprojected`` (mean over the views of the PSNR within each part; reprojected
    counts every removed pixel not synthesised, from other views directly or through a
    plane) and ``synthesised_share`` (of all the views' removed pixels).

    The level of the synthesised fill: ``synthesised_bias``, its mean tone-mapped colour
    less the truth's over the synthesised pixels of all views (negative: too dark); with
    the truth's sun visibility (``sunlit``, each view's mask file, read when it is used),
    the same over the synthesised pixels the sun reaches in the truth and over those it
    does not (``synthesised_bias_sunlit``, ``synthesised_bias_shadowed``) and the sunlit
    share (``synthesised_sunlit_share``).

    With the object-free truth's |normal . up| of each view (``upness(view id)``, (H, W),
    NaN where it has no surface): the PSNR of the synthesised pixels on its walls and on its
    ground (``psnr_synthesised_vertical``, ``psnr_synthesised_horizontal``, means over the
    views that have such pixels; :data:`VERTICAL`, :data:`HORIZONTAL`) and the walls' share
    of the synthesised pixels (``synthesised_vertical_share``)."""
    syn_psnr, rep_psnr, n_syn, n_all = [], [], 0, 0
    by_surface: dict[str, list[float]] = {"vertical": [], "horizontal": []}
    n_vertical = 0
    diff = {"": [0.0, 0], "_sunlit": [0.0, 0], "_shadowed": [0.0, 0]}  # name: [sum, count]
    for k in ids:
        m = masks[k]
        v = out.view(k)
        syn = m & (v.mask("inpainted_synthesised") if "inpainted_synthesised" in v.mask_paths
                   else np.zeros_like(m))
        n_syn, n_all = n_syn + int(syn.sum()), n_all + int(m.sum())
        if syn.any():
            syn_psnr.append(mvframe.metrics.psnr(images[k], truth[k], syn))
            # tone-mapped differences of the synthesised pixels only, channels averaged
            d = (mvframe.imageio.tonemap(images[k][syn]).astype(np.float64)
                 - mvframe.imageio.tonemap(truth[k][syn])).mean(axis=1)
            parts = {"": slice(None)}
            if sunlit is not None:
                lit = mvframe.imageio.read_mask(sunlit[k], what="true sun visibility")[syn]
                parts.update({"_sunlit": lit, "_shadowed": ~lit})
            for name, part in parts.items():
                diff[name][0] += float(d[part].sum())
                diff[name][1] += int(d[part].size)
            if upness is not None:
                u = upness(k)
                walls = syn & (u < VERTICAL)
                n_vertical += int(walls.sum())
                for name, sel in (("vertical", walls), ("horizontal", syn & (u > HORIZONTAL))):
                    if sel.any():
                        by_surface[name].append(mvframe.metrics.psnr(images[k], truth[k], sel))
        if (m & ~syn).any():
            rep_psnr.append(mvframe.metrics.psnr(images[k], truth[k], m & ~syn))

    def mean(xs: list[float]) -> float:
        return float(np.mean(xs)) if xs else float("nan")

    r = {"psnr_synthesised": mean(syn_psnr), "psnr_reprojected": mean(rep_psnr),
         "synthesised_share": n_syn / max(1, n_all)}
    for name, (total, count) in diff.items():
        if name == "" or sunlit is not None:
            r[f"synthesised_bias{name}"] = total / count if count else float("nan")
    if sunlit is not None:
        r["synthesised_sunlit_share"] = diff["_sunlit"][1] / max(1, n_syn)
    if upness is not None:
        for name, xs in by_surface.items():
            r[f"psnr_synthesised_{name}"] = mean(xs)
        r["synthesised_vertical_share"] = n_vertical / max(1, n_syn)
    return r


def _true_sunlit(gt: Path, ids: list[str]) -> dict[str, Path] | None:
    """The files of the object-free truth's sun visibility of each view
    (gt/shadow_noobj/sun_00/, as `mvframe synth outdoor` writes them for its eval suns), or
    None where any view lacks one."""
    paths = {k: gt / "shadow_noobj" / "sun_00" / f"{k}.png" for k in ids}
    return paths if all(p.is_file() for p in paths.values()) else None


def consistency(images: dict[str, np.ndarray], masks: dict[str, np.ndarray], scene,
                truth: mvframe.Proxy, neighbours: int = 3) -> float:
    """Mean absolute colour difference (tone-mapped, [0, 1]) between inpainted pixels of a
    view and the inpainted pixels they reproject onto in its nearest views, through the
    true object-free geometry (only pixels visible in both)."""
    cams = {v.id: v.camera for v in scene.views if v.id in images}
    depth = {k: truth.render_depth(c) for k, c in cams.items()}
    diffs = []
    for vid, cam in cams.items():
        m = masks.get(vid)
        if m is None or not m.any():
            continue
        rows, cols = np.nonzero(m)
        d = depth[vid][rows, cols]
        ok = np.isfinite(d)
        X = cam.unproject(np.stack([cols + 0.5, rows + 0.5], -1)[ok], d[ok])
        ci = mvframe.imageio.tonemap(images[vid])[rows[ok], cols[ok]]
        near = sorted((k for k in cams if k != vid),
                      key=lambda k: np.linalg.norm(cams[k].center - cam.center))[:neighbours]
        for k in near:
            uv, z = cams[k].project(X)
            inside = (z > 0) & cams[k].in_image(uv)
            c = np.clip(uv[:, 0].astype(int), 0, cams[k].width - 1)
            r = np.clip(uv[:, 1].astype(int), 0, cams[k].height - 1)
            vis = inside & (np.abs(depth[k][r, c] - z) < 0.01 * np.abs(z))
            mk = masks.get(k)
            if mk is not None:
                vis &= mk[r, c]
            if vis.any():
                cj = mvframe.imageio.tonemap(images[k])[r[vis], c[vis]]
                diffs.append(np.abs(ci[vis] - cj).mean(axis=1))
    return float(np.concatenate(diffs).mean()) if diffs else float("nan")


def depth_error(proxy: mvframe.Proxy, truth: mvframe.Proxy, scene, masks,
                metres_per_unit: float) -> tuple[float, float]:
    """Median |proxy depth - true object-free depth| inside the removed regions (metres),
    over the pixels where both have depth, and the share of removed pixels where the
    method's proxy has depth (a proxy with holes is only measured where it has surface)."""
    errs, n_has, n_all = [], 0, 0
    for v in scene.views:
        m = masks.get(v.id)
        if m is None or not m.any():
            continue
        a = proxy.render_depth(v.camera)[m]
        b = truth.render_depth(v.camera)[m]
        ok = np.isfinite(a) & np.isfinite(b)
        errs.append(np.abs(a[ok] - b[ok]))
        n_has += int(np.isfinite(a).sum())
        n_all += int(m.sum())
    if not errs or n_all == 0:
        return float("nan"), float("nan")
    e = np.concatenate(errs)
    return (float(np.median(e)) * metres_per_unit if len(e) else float("nan"),
            n_has / n_all)


class InpaintBenchmark(mvframe.Benchmark):
    """Object removal against the object-free truth of a synthetic scene (run it on the
    output of `mvframe reconstruct` so the methods see a real MVS proxy)."""

    name = "inpaint"
    summary = "object removal vs truth: planes, telea, patchmatch_per_view, reprojection_only"
    Params = InpaintBenchParams

    def run(self, scene_path: Path, params: InpaintBenchParams,
            ctx: mvframe.RunContext) -> dict[str, Any]:
        scene = mvframe.Scene.load(scene_path)
        gt = scene.files.get("gt")
        if gt is None or not (gt / "composite_noobj").is_dir():
            raise mvframe.InputError(f"--scene {scene_path}: no object-free truth "
                                     "(gt/composite_noobj/): make it with `mvframe synth "
                                     "outdoor` (sun_00 must be an eval sun)")
        truth = _true_background(gt)
        if params.proxy == "true" or not scene.has_proxy:
            if params.proxy == "scene":
                raise mvframe.RequirementError(
                    f"--scene {scene_path} has no proxy: run `mvframe reconstruct` on it first "
                    "(or pass --proxy true to use the true mesh, for diagnosis)")
            work = ctx.derive(scene, "bench-inpaint")
            work.set_proxy(mvframe.Proxy.load(gt / "mesh.ply"))
            scene = work
        masks = layer_masks(scene, params.layer, params.dilate)
        if not masks:
            raise mvframe.InputError(f"--scene {scene_path}: no {params.layer!r} mask layer")
        ids = [v.id for v in scene.views if v.id in masks]
        if params.views:
            ids = ids[: params.views]
        truth_img = {k: mvframe.imageio.read_image(gt / "composite_noobj" / f"{k}.exr",
                                                   "linear_exr") for k in ids}
        metres = scene.metric_scale or 1.0
        sunlit = _true_sunlit(gt, ids)
        up = np.asarray(scene.up, float)

        @functools.cache  # the truth's surfaces are the same for every seed
        def upness(k: str) -> np.ndarray:
            nrm = truth.render_normals(scene.view(k).camera)
            return np.where((nrm != 0).any(-1), np.abs(nrm @ up), np.nan).astype(np.float16)
        n = len(scene)
        methods = [m.strip() for m in params.methods.split(",") if m.strip()]
        for method in methods:
            if method not in METHODS:
                raise mvframe.InputError(f"--methods: unknown method {method!r}")

        def score(images: dict[str, np.ndarray]) -> dict[str, float]:
            rows = [mvframe.metrics.image_metrics(images[k], truth_img[k], masks[k])
                    for k in ids]
            r = {key: float(np.nanmean([row[key] for row in rows]))
                 for key in ("psnr", "ssim", "l1")}
            r["consistency"] = consistency(images, masks, scene, truth)
            return r

        results: dict[str, dict[str, float]] = {}
        per_seed: list[dict[str, float]] = []
        for method in methods:
            if method == "planes":
                runs = []
                for seed in range(ctx.seed, ctx.seed + params.seeds):
                    ip = InpaintParams(layer=params.layer, dilate=params.dilate,
                                       shadows=params.shadows, cleaning=params.cleaning,
                                       seed=seed)
                    out, secs, peak = mvframe.measure(
                        lambda ip=ip: Inpaint().apply(scene, ip, ctx))
                    images = {k: out.view(k).image() for k in ids}
                    r = score(images)
                    r.update(_by_layer(out, ids, masks, images, truth_img, sunlit, upness))
                    r["depth_error_m"], r["depth_coverage"] = depth_error(
                        out.proxy, truth, scene, masks, metres)
                    r["seconds_per_view"] = secs / max(1, n)
                    r["peak_memory_mb"] = peak
                    runs.append(r)
                    per_seed.append({"seed": seed, **r})
                    del out, images
                r = {k: float(np.mean([x[k] for x in runs])) for k in runs[0]}
                r["peak_memory_mb"] = max(x["peak_memory_mb"] for x in runs)
                if len(runs) > 1:
                    r["psnr_min"] = min(x["psnr"] for x in runs)
                    r["psnr_max"] = max(x["psnr"] for x in runs)
                results[method] = r
                continue
            depth_err = None
            if method == "telea":
                images, secs, peak = mvframe.measure(
                    lambda: {k: _telea(scene.view(k).image(), masks[k]) for k in ids})
            elif method == "patchmatch_per_view":
                images, secs, peak = mvframe.measure(
                    lambda: {k: _patchmatch(scene.view(k).image(), masks[k], ctx.seed)
                             for k in ids})
            else:  # reprojection_only
                def run_reproj():
                    cleaned = clean_proxy(scene, masks, ctx, rule=params.cleaning)
                    return _reprojection_only(scene, masks, cleaned, ctx), cleaned

                (images, cleaned), secs, peak = mvframe.measure(run_reproj)
                depth_err = depth_error(cleaned, truth, scene, masks, metres)
            r = score(images)
            if depth_err is not None:
                r["depth_error_m"], r["depth_coverage"] = depth_err
            per = n if method == "reprojection_only" else len(ids)
            r["seconds_per_view"] = secs / max(1, per)
            r["peak_memory_mb"] = peak
            results[method] = r
        extra = {"planes_per_seed": per_seed} if params.seeds > 1 else {}
        return {"scene": str(scene_path), "ours": "planes", "results": results, **extra}
