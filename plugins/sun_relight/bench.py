"""``mvframe bench relight``: relit views of a held-out synthetic scene against the truth
rendered at the target sun (thesis 4.5.4-4.5.5, Table 4.1): the full model and its four
ablations (trained by the same command with the same budget), the shipped weights, and
the baselines ``identity`` (the input unchanged) and ``proxy_shadows``; and the angular
error of ``--source-sun auto`` with its shadow detector (``source_sun_error_deg``) and with
the log-luminance cue it replaced (``source_sun_error_luminance_deg``)."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field

import mvframe

from .buffers import apply_proxy_shadows, relight_inputs
from .editor import SHIPPED_WEIGHTS
from .estimate import estimate_source_sun
from .sun import angle_between_deg

#: the five Table 4.1 entries, each a weights file in this folder (same training budget)
ABLATION_DIR = SHIPPED_WEIGHTS.parent / "ablations"
ENTRIES = ("full", "no_refinement", "grey_shadows", "no_buffers", "no_augmentation")


class RelightBenchParams(mvframe.Params):
    targets: int = Field(3, ge=1, description="target suns evaluated (sun_01, sun_02, ...)")
    views: int = Field(4, ge=1, description="views evaluated per target sun")
    weights_dir: str | None = Field(None, description="folder with full.safetensors, "
                                    "no_refinement.safetensors, ... (default: the plugin's)")


def _true_mask(folder: Path, sun: str, view_id: str) -> np.ndarray | None:
    """The synthetic truth's shadow mask (H, W) float (1 lit) of one view for one sun, None
    where the scene has none."""
    p = folder / "gt" / "shadow" / sun / f"{view_id}.png"
    if not p.is_file():
        return None
    return mvframe.imageio.read_mask(p, what=f"gt shadow {sun}").astype(np.float32)


def _require_proxy(scene: mvframe.Scene, scene_path: Path) -> None:
    if not scene.has_proxy:
        raise mvframe.RequirementError(f"--scene {scene_path} has no proxy: run `mvframe "
                                       "reconstruct` on it first")


class RelightBenchmark(mvframe.Benchmark):
    """Relighting against synthetic truth; run it on a held-out scene after
    `mvframe reconstruct`, so every input comes from the MVS proxy."""

    name = "relight"
    summary = "relit views vs truth: full model, ablations, shipped, identity, proxy_shadows"
    Params = RelightBenchParams

    def run(self, scene_path: Path, params: RelightBenchParams,
            ctx: mvframe.RunContext) -> dict[str, Any]:
        scene = mvframe.Scene.load(scene_path)
        gt = scene.files.get("gt")
        synth = scene.metadata.get("synth", {})
        suns = synth.get("suns", [])
        if gt is None or len(suns) < 2:
            raise mvframe.InputError(f"--scene {scene_path}: needs a synthetic scene with at "
                                     "least 2 suns (mvframe synth outdoor) and its gt/")
        _require_proxy(scene, scene_path)
        from .data import gt_layer  # torch: on use
        from .network import load_weights, predict

        src = np.asarray(suns[0]["direction"], float)
        targets = suns[1 : 1 + params.targets]
        views = scene.views[:: max(1, len(scene) // params.views)][: params.views]
        folder = Path(params.weights_dir) if params.weights_dir else ABLATION_DIR
        models = {k: folder / f"{k}.safetensors" for k in ENTRIES}
        models["shipped"] = SHIPPED_WEIGHTS
        loaded = {k: load_weights(p)[0] for k, p in models.items() if p.is_file()}
        missing = sorted(set(models) - set(loaded))
        # buffers are timed from an empty cache, as a first relight of the scene pays them;
        # loading the proxy (once per scene, not per view) is not timed
        scene.proxy  # noqa: B018
        bctx = dataclasses.replace(ctx, cache_dir=ctx.scratch("relight-bench-cache"))
        sums: dict[str, dict[str, list[float]]] = {}
        t_net: dict[str, float] = {}
        t_buf = 0.0
        true_src: dict[str, np.ndarray | None] = {}
        t_grey = 0.0
        for t in targets:
            tgt = np.asarray(t["direction"], float)
            for v in views:
                truth = (gt_layer(scene_path, t["name"], v.id)
                         + gt_layer(scene_path, "sky_00", v.id))
                t0 = time.perf_counter()
                inputs = relight_inputs(scene, v, src, tgt, bctx)
                t_buf += time.perf_counter() - t0
                outs = {"identity": inputs["image"],
                        "proxy_shadows": apply_proxy_shadows(inputs["image"],
                                                             inputs["shadow_src"],
                                                             inputs["shadow_tgt"],
                                                             valid=inputs["valid"] > 0)}
                grey_inputs = None
                refined: dict[str, dict[str, np.ndarray]] = {}
                for k, model in loaded.items():
                    inp = inputs
                    if model.config.grey_shadows:
                        if grey_inputs is None:
                            t0 = time.perf_counter()
                            grey_inputs = relight_inputs(scene, v, src, tgt, bctx,
                                                         grey_shadows=True)
                            t_grey += time.perf_counter() - t0
                        inp = grey_inputs
                    t0 = time.perf_counter()
                    refined[k] = predict(model, inp)
                    t_net[k] = t_net.get(k, 0.0) + time.perf_counter() - t0
                    outs[k] = refined[k]["output"]
                for k, img in outs.items():
                    m = mvframe.metrics.image_metrics(img, truth)  # tone-mapped inside
                    for key, val in m.items():
                        sums.setdefault(k, {}).setdefault(key, []).append(val)
                # the shadow masks each entry relights with, against the true ones (why an
                # entry is better: the refiners' job, eq. 4.3-4.4)
                if v.id not in true_src:  # the source sun's mask: once per view
                    true_src[v.id] = _true_mask(scene_path, suns[0]["name"], v.id)
                true_masks = {"src": true_src[v.id],
                              "tgt": _true_mask(scene_path, t["name"], v.id)}
                used = {"proxy_shadows": {"src": inputs["shadow_src"],
                                          "tgt": inputs["shadow_tgt"]}}
                used.update({k: {"src": o["refined_src"], "tgt": o["refined_tgt"]}
                             for k, o in refined.items()})
                for k, masks in used.items():
                    for which, mask in masks.items():
                        if true_masks[which] is not None:
                            sums[k].setdefault(f"mask_l1_{which}", []).append(
                                float(np.abs(mask - true_masks[which]).mean()))
        n = len(targets) * len(views)
        results = {k: {key: float(np.mean(vals)) for key, vals in d.items()}
                   for k, d in sums.items()}
        for k, secs in t_net.items():
            buf = t_grey if loaded[k].config.grey_shadows else t_buf
            results[k]["buffers_seconds_per_view"] = buf / n
            results[k]["network_seconds_per_view"] = secs / n
            results[k]["seconds_per_view"] = (buf + secs) / n
        ours = "full" if "full" in results else ("shipped" if "shipped" in results else None)
        t0 = time.perf_counter()
        est = estimate_source_sun(scene, ctx)
        t_est = time.perf_counter() - t0
        err = angle_between_deg(est.direction, src)
        # the first cue, log luminance, as the baseline of the shadow detector's
        lum = estimate_source_sun(scene, ctx, cue="luminance")
        err_lum = angle_between_deg(lum.direction, src)
        for k in results:
            if k not in ("identity", "proxy_shadows"):
                results[k]["source_sun_error_deg"] = err
                results[k]["source_sun_error_luminance_deg"] = err_lum
        size = f"{views[0].camera.width}x{views[0].camera.height}"
        out = {"scene": str(scene_path), "ours": ours, "results": results,
               "views": [v.id for v in views], "targets": [t["name"] for t in targets],
               "image_size": size,
               "source_sun_auto_seconds": t_est,
               "weights": {k: str(p) for k, p in models.items() if k in loaded}}
        if missing:
            out["missing_weights"] = missing
        return out


class SunBenchParams(mvframe.Params):
    views: int = Field(6, ge=1, description="views the estimate reads (its max_views)")


class SunBenchmark(mvframe.Benchmark):
    """``--source-sun auto`` against a reference sun, with each cue (the shadow detector,
    the log luminance): the synthetic truth (``metadata.synth.suns[0]``, else
    ``lighting.sun``), or on a real capture the sun of its recorded time and place
    (``mvframe.geo.capture_sun``). Where the views record their time and GPS position it
    also gives ``day_path_distance_deg``: the angle to the nearest position the sun took on
    the capture's day, a bound that needs the date but not the hour."""

    name = "sun"
    summary = "--source-sun auto vs the truth or the capture's recorded sun, both cues"
    Params = SunBenchParams

    def run(self, scene_path: Path, params: SunBenchParams,
            ctx: mvframe.RunContext) -> dict[str, Any]:
        from .sun import az_el_from_direction, sun_frame

        scene = mvframe.Scene.load(scene_path)
        _require_proxy(scene, scene_path)
        reference, ref_name, capture = None, None, None
        suns = scene.metadata.get("synth", {}).get("suns", [])
        if suns:
            reference, ref_name = np.asarray(suns[0]["direction"], float), "truth"
        elif scene.lighting.sun is not None:
            reference, ref_name = np.asarray(scene.lighting.sun.direction, float), "lighting"
        geotagged = bool(mvframe.geo.capture_times(scene))
        if geotagged:
            try:
                capture = mvframe.geo.capture_sun(scene, "bench sun")
            except mvframe.InputError:
                geotagged = False
        if reference is None and capture is not None:
            reference, ref_name = capture.direction, "capture"
        if reference is None:
            raise mvframe.InputError(f"--scene {scene_path}: no reference sun (no synthetic "
                                     "truth, lighting.sun, or capture time and GPS)")
        frame = sun_frame(scene)
        results: dict[str, dict[str, Any]] = {}
        for cue in ("detector", "luminance"):
            t0 = time.perf_counter()
            est = estimate_source_sun(scene, ctx, cue=cue, max_views=params.views)
            r: dict[str, Any] = {
                "source_sun_error_deg": angle_between_deg(est.direction, reference),
                "seconds": time.perf_counter() - t0,
                "azimuth_deg": est.azimuth_deg, "elevation_deg": est.elevation_deg}
            if geotagged:
                ang, near = mvframe.geo.nearest_on_day(scene, est.direction, "bench sun")
                r.update(day_path_distance_deg=ang, day_path_nearest_utc=near.time_utc,
                         compass_azimuth_deg=capture.registration.compass(est.direction)[0])
            results[cue] = r
        out: dict[str, Any] = {
            "scene": str(scene_path), "ours": "detector", "results": results,
            "reference": {"kind": ref_name,
                          "az_el": list(az_el_from_direction(frame, reference))},
            "views": params.views}
        if capture is not None:
            out["capture"] = capture.summary()
        return out
