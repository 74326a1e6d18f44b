"""Training data for sun_relight: synthetic scenes in the dual representation (4.4.4), the
per-view precompute cache, and on-line compositing and augmentation (4.4.2, appendix A.1).

**Dual representation.** A training scene is a folder written by ``mvframe reconstruct``
from a ``mvframe synth outdoor`` scene: its proxy is the MVS mesh, and ``gt/`` (layers,
true shadow masks) and ``metadata.synth`` travel with it. Every *network input* comes from
the proxy (proxy shadow masks, RGB shadow images, illumination buffers, all through
:mod:`.buffers`); every *target* from the truth (sun/sky/cloudy layers, ``gt/shadow``).

**Precompute** (:func:`precompute_scene`), per scene and view, one ``VIEW.npz`` (float16,
uncompressed, read member by member) under ``CACHE/sun_relight/<key>/``:

============  ===========  ====================================================================
member        shape        content
============  ===========  ====================================================================
sunK          (H, W, 3)    truth: linear sun layer K (``gt/layers/sun_KK``)
skyJ          (H, W, 3)    truth: linear sky layer J
cloudy        (H, W, 3)    truth: cloudy layer (unscaled; ``meta.json`` has the scale)
gtK           (H, W)       truth: sun visibility of sun K, 1 lit 0 shadow (uint8)
proxyK        (H, W)       proxy shadow mask of sun K (uint8)
geom          (H, W, 9)    proxy geometry buffer (buffers.GEOMETRY_CHANNELS), xyz relative
                           to the camera centre (float16 keeps them precise)
rgbgeoK       (H, W, 2)    RGB shadow image channels 3-4 for sun K (distance ratio, confidence)
rgbK_sP       (H, W, 3)    caster colours for sun K's shadows, reprojected from sun layer P
rgbK_yJ       (H, W, 3)    the same from sky layer J
============  ===========  ====================================================================

The RGB shadow image colours are a weighted mean of reprojected pixels with weights that
do not depend on the colours (eq. 4.1), so the colours of a composited source image
``a * sun_P + b * sky_J`` are exactly ``a * rgbK_sP + b * rgbK_yJ``: the caster colours
get the same random compositing as the image. Like the thesis (4.4.4: colours for 5
source suns, the nearest used), colours are precomputed for ``colour_suns`` of the K suns
(farthest-point spread, starting at sun_00); a sample whose source sun was not
precomputed takes the colours of the nearest one that was.

**A.1, per sample**, the same random variables for source, target and the RGB shadow
colours: sun layer x 2^u per channel, u in [-0.1, 0.1]; sky layer x 2^u, u in [-1, 1];
sum; exposure x 2^e, e in [-2, 2]; white balance x 2^w per channel, w in [-0.1, 0.1];
gamma in [2.0, 2.8]; clip the source (and the RGB shadow colours) to 1, the targets to 2.
Source and target suns are two different suns drawn uniformly, the sky one of the J. With
``augment=False`` (the no_augmentation ablation) exposure and white balance are 1 and the
gamma is network.INFER_GAMMA (the thesis' "augmentation" is exposure, white balance and
gamma, 4.5.5); the compositing (sun colour, sky scale) stays random.

**Cloudy target.** The cloudy layer is stored unscaled (a white upward plane reads 0.5),
about five times darker than the exposed sunny images. Each scene's cloudy layer is
scaled so that its 90th luminance percentile is ``CLOUDY_P90`` = 0.35 (half the 0.7 of
the sunny composite), then developed with the sample's exposure, white balance and gamma.

**Held out.** Scenes whose synth seed is in ``HELD_OUT_SEEDS`` (900-999, the benchmark's)
or that are named in ``holdout`` are refused: they are never trained on.

Memory: a sample reads only the members it needs (about 15 frames) and keeps nothing.
"""

from __future__ import annotations

import hashlib
import json
import os
import uuid
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mvframe import InputError, RequirementError, RunContext, Scene, View, imageio

from . import buffers as B
from .network import INFER_GAMMA
from .sun import sun_frame

CACHE_VERSION = "1"
#: Synth seeds reserved for evaluation: never trained on.
HELD_OUT_SEEDS = range(900, 1000)
CLOUDY_P90 = 0.35


# -- A.1 compositing and augmentation ---------------------------------------------------------
@dataclass(frozen=True)
class Augmentation:
    """One draw of A.1's random variables (shared by source, target, RGB shadow colours)."""

    sun_scale: np.ndarray  # (3,) 2^u, u in [-0.1, 0.1] per channel
    sky_scale: float  # 2^u, u in [-1, 1]
    exposure: float  # 2^e, e in [-2, 2]
    white_balance: np.ndarray  # (3,) 2^w, w in [-0.1, 0.1] per channel
    gamma: float  # in [2.0, 2.8]


def draw_augmentation(rng: np.random.Generator, augment: bool = True) -> Augmentation:
    """Draw A.1's variables; ``augment=False``: exposure and white balance 1, gamma
    INFER_GAMMA (compositing still random)."""
    sun = 2.0 ** rng.uniform(-0.1, 0.1, 3)
    sky = float(2.0 ** rng.uniform(-1.0, 1.0))
    if augment:
        e = float(2.0 ** rng.uniform(-2.0, 2.0))
        wb = 2.0 ** rng.uniform(-0.1, 0.1, 3)
        g = float(rng.uniform(2.0, 2.8))
    else:
        e, wb, g = 1.0, np.ones(3), INFER_GAMMA
    return Augmentation(sun.astype(np.float32), sky, e, wb.astype(np.float32), g)


def composite(sun: np.ndarray, sky: np.ndarray, aug: Augmentation) -> np.ndarray:
    """Linear ``sun * sun_scale + sky * sky_scale`` (..., 3)."""
    return (np.asarray(sun, np.float32) * aug.sun_scale
            + np.asarray(sky, np.float32) * np.float32(aug.sky_scale))


def develop(linear: np.ndarray, aug: Augmentation, clip: float) -> np.ndarray:
    """Exposure, white balance, gamma, clip: ``min((x e wb) ** (1/gamma), clip)`` (..., 3)."""
    x = np.maximum(np.asarray(linear, np.float32) * np.float32(aug.exposure)
                   * aug.white_balance, 0.0)
    return np.minimum(x ** np.float32(1.0 / aug.gamma), np.float32(clip)).astype(np.float32)


# -- scenes -----------------------------------------------------------------------------------
def _synth_meta(scene: Scene, folder: Path) -> dict[str, Any]:
    m = scene.metadata.get("synth")
    if not isinstance(m, dict) or not m.get("suns"):
        raise InputError(f"{folder}: not a synthetic scene (no metadata.synth.suns; make one "
                         "with `mvframe synth outdoor`, then `mvframe reconstruct`)")
    return m


def scene_seed(scene: Scene) -> int | None:
    m = scene.metadata.get("synth") or {}
    seed = (m.get("params") or {}).get("seed")
    return int(seed) if seed is not None else None


def find_scenes(dirs: list[str | Path]) -> list[Path]:
    """Training scene folders: each DIR is a scene (has scene.json) or holds scenes one
    level down. Missing folders raise InputError."""
    out: list[Path] = []
    for d in dirs:
        p = Path(d)
        if (p / "scene.json").is_file():
            out.append(p)
        elif p.is_dir():
            subs = sorted(q for q in p.iterdir() if (q / "scene.json").is_file())
            if not subs:
                raise InputError(f"--data {p}: no mvframe scene in it (no scene.json)")
            out += subs
        else:
            raise InputError(f"--data {p}: folder not found")
    return out


def check_trainable(scene: Scene, folder: Path, holdout: tuple[str, ...] = (),
                    held_out: bool = True) -> None:
    """Refuse held-out scenes (seed in HELD_OUT_SEEDS, or name/seed/folder in
    ``holdout``; ``held_out=False`` skips this check), scenes without a proxy and scenes
    without gt/."""
    seed = scene_seed(scene)
    names = {scene.name, folder.name, str(folder)} | ({str(seed)} if seed is not None else set())
    if held_out and seed is not None and seed in HELD_OUT_SEEDS:
        raise InputError(f"{folder}: synth seed {seed} is held out for evaluation "
                         f"({HELD_OUT_SEEDS.start}-{HELD_OUT_SEEDS.stop - 1}); never trained on")
    hit = names & set(holdout)
    if hit:
        raise InputError(f"{folder}: held out ({', '.join(sorted(hit))}); never trained on")
    if not scene.has_proxy:
        raise RequirementError(f"{folder}: no proxy (run `mvframe reconstruct` on the "
                               "synthetic scene; its MVS mesh is the training proxy)")
    if not (folder / "gt" / "layers").is_dir() or not (folder / "gt" / "shadow").is_dir():
        raise InputError(f"{folder}: no gt/layers or gt/shadow (the synthetic truth)")


def _stat_key(p: Path) -> str:
    try:
        st = p.stat()
        return f"{p.resolve()}:{st.st_size}:{st.st_mtime_ns}"
    except FileNotFoundError:
        return f"{p}:missing"


def cache_key(folder: Path, scene: Scene, colour_suns: int, offset: float) -> str:
    parts = [CACHE_VERSION, _stat_key(folder / "scene.json"), str(colour_suns), repr(offset)]
    if scene.proxy_mesh is not None:
        parts.append(_stat_key(scene.proxy_mesh))
    return hashlib.sha256("|".join(parts).encode()).hexdigest()[:16]


def spread_suns(dirs: np.ndarray, k: int) -> list[int]:
    """``k`` indices of sun directions (K, 3) spread by farthest-point sampling from 0."""
    k = max(1, min(k, len(dirs)))
    chosen = [0]
    while len(chosen) < k:
        cos = dirs @ dirs[chosen].T  # (K, n)
        chosen.append(int(np.argmin(cos.max(1))))
    return sorted(chosen)


def gt_layer(folder: Path, layer: str, view_id: str) -> np.ndarray:
    """The synthetic truth's linear layer ``layer`` (sun_KK, sky_JJ, cloudy) of one view of
    the scene in ``folder``."""
    return imageio.read_image(folder / "gt" / "layers" / layer / f"{view_id}.exr",
                              "linear_exr", what=f"gt layer {layer}")


class _LayerLoader:
    """``images(view)`` for :func:`buffers.rgb_shadow_image`: one layer of every view,
    through a small LRU shared by the layers (bounded memory)."""

    def __init__(self, folder: Path, max_items: int = 48):
        self.folder, self.max_items = folder, max_items
        self.cache: OrderedDict[tuple[str, str], np.ndarray] = OrderedDict()
        self.layer = ""

    def __call__(self, view: View) -> np.ndarray:
        key = (self.layer, view.id)
        a = self.cache.get(key)
        if a is None:
            a = gt_layer(self.folder, self.layer, view.id)
            self.cache[key] = a
            while len(self.cache) > self.max_items:
                self.cache.popitem(last=False)
        else:
            self.cache.move_to_end(key)
        return a


@dataclass
class SceneCache:
    """A precomputed training scene: ``folder`` (the scene), ``cache`` (its npz folder),
    ``meta`` (meta.json: suns, colour suns, skies, cloudy scale, view ids, size)."""

    folder: Path
    cache: Path
    meta: dict[str, Any]
    scene: Scene

    @property
    def view_ids(self) -> list[str]:
        return list(self.meta["views"])


def _save_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    tmp = path.parent / f".{path.stem}.tmp-{os.getpid()}-{uuid.uuid4().hex[:6]}.npz"
    try:
        np.savez(tmp, **arrays)
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def precompute_scene(folder: str | Path, cache_root: str | Path, ctx: RunContext, *,
                     colour_suns: int = 3, offset: float = B.DEFAULT_OFFSET,
                     holdout: tuple[str, ...] = (), training: bool = True) -> SceneCache:
    """Cache every view's truth layers and proxy buffers for every sun (see the module
    docstring) under ``cache_root/<key>/``; views already cached are skipped, so an
    interrupted precompute resumes. Returns the :class:`SceneCache`. ``training=False``
    (evaluation) accepts held-out scenes."""
    folder = Path(folder)
    scene = Scene.load(folder)
    check_trainable(scene, folder, holdout if training else (), held_out=training)
    synth = _synth_meta(scene, folder)
    suns = np.array([s["direction"] for s in synth["suns"]], dtype=np.float64)
    suns /= np.linalg.norm(suns, axis=1, keepdims=True)
    n_sky = len(synth.get("skies") or []) or len(list((folder / "gt" / "layers").glob("sky_*")))
    if n_sky < 1:
        raise InputError(f"{folder}: no sky layers in gt/layers")
    csuns = spread_suns(suns, colour_suns)
    key = cache_key(folder, scene, colour_suns, offset)
    cdir = Path(cache_root) / key
    cdir.mkdir(parents=True, exist_ok=True)
    meta_path = cdir / "meta.json"
    if meta_path.is_file():
        meta = json.loads(meta_path.read_text())
    else:
        lum = []
        for v in scene.views:
            c = imageio.luminance(gt_layer(folder, "cloudy", v.id))
            lum.append(c.reshape(-1)[:: max(1, c.size // 4096)])
        p90 = float(np.percentile(np.concatenate(lum), 90))
        w, h = scene.views[0].camera.size
        meta = {"version": CACHE_VERSION, "folder": str(folder.resolve()), "name": scene.name,
                "seed": scene_seed(scene), "views": list(scene.view_ids), "size": [w, h],
                "suns": suns.tolist(), "colour_suns": csuns, "skies": n_sky,
                "cloudy_scale": CLOUDY_P90 / max(p90, 1e-6), "offset": offset,
                "up": [float(x) for x in sun_frame(scene).up]}
        tmp = cdir / f".meta.tmp-{os.getpid()}"
        tmp.write_text(json.dumps(meta, indent=1))
        os.replace(tmp, meta_path)
    proxy = scene.proxy
    off = offset * max(scene.extent(), 1e-12)
    loader = _LayerLoader(folder)
    todo = [v for v in scene.views if not (cdir / f"{v.id}.npz").is_file()]
    track = ctx.progress.track(f"sun_relight precompute {folder.name}", len(todo))
    for v in todo:
        arrays: dict[str, np.ndarray] = {}
        for k in range(len(suns)):
            arrays[f"sun{k}"] = gt_layer(folder, f"sun_{k:02d}", v.id).astype(np.float16)
            gt = imageio.read_mask(folder / "gt" / "shadow" / f"sun_{k:02d}" / f"{v.id}.png",
                                   what=f"gt shadow sun_{k:02d}")
            arrays[f"gt{k}"] = gt.astype(np.uint8)
        for j in range(n_sky):
            arrays[f"sky{j}"] = gt_layer(folder, f"sky_{j:02d}", v.id).astype(np.float16)
        arrays["cloudy"] = gt_layer(folder, "cloudy", v.id).astype(np.float16)
        g = B.view_geometry(proxy, v.camera)
        hw = g.shape[:2]
        for k, s in enumerate(suns):
            lit = B.cast_shadows(proxy, g[..., 0:3], g[..., 3:6], g[..., 8] > 0, s, off)
            lit = lit.reshape(hw)
            arrays[f"proxy{k}"] = lit.astype(np.uint8)
            layers = [(f"s{p}", f"sun_{p:02d}") for p in csuns]
            layers += [(f"y{j}", f"sky_{j:02d}") for j in range(n_sky)]
            for tag, layer in layers:
                loader.layer = layer
                rgb = B.rgb_shadow_image(scene, v, s, ctx, offset=offset, images=loader,
                                         geometry_buffer=g, lit=lit)
                arrays[f"rgb{k}_{tag}"] = rgb[..., 0:3].astype(np.float16)
            arrays[f"rgbgeo{k}"] = rgb[..., 3:5].astype(np.float16)
        g16 = g.copy()
        g16[..., 0:3] -= v.camera.center.astype(np.float32)
        arrays["geom"] = g16.astype(np.float16)
        _save_npz(cdir / f"{v.id}.npz", arrays)
        track.advance()
    return SceneCache(folder=folder, cache=cdir, meta=meta, scene=scene)


# -- samples ----------------------------------------------------------------------------------
class _CropCamera:
    """What :func:`buffers.illumination_buffers` reads of a camera, for a crop."""

    def __init__(self, R: np.ndarray, center: np.ndarray, height: int, width: int):
        self.R, self.center, self.height, self.width = R, center, height, width


#: Keys of a sample (HWC numpy) / batch (NCHW torch).
SAMPLE_KEYS = ("image", "illumination", "shadow_src", "shadow_tgt", "rgb_shadow_src",
               "rgb_shadow_tgt", "target", "cloudy", "gt_src", "gt_tgt")


class TrainingData:
    """Draws training samples from precomputed scenes (see the module docstring).

    ``sample(rng)`` -> dict of float32 HWC arrays, ``crop x crop``: ``image`` (3, source,
    clip 1), ``illumination`` (13), ``shadow_src``/``shadow_tgt`` (1, proxy),
    ``rgb_shadow_src``/``rgb_shadow_tgt`` (5, colours developed like the image),
    ``target`` (3, clip 2), ``cloudy`` (3, clip 2), ``gt_src``/``gt_tgt`` (1, truth).
    ``batch(rng, n)`` stacks n samples into NCHW float32 tensors. ``keys``: the entries
    made (the shadow detector's trainer needs ``image`` and ``gt_src`` alone); the random
    draws are the same whatever they are."""

    def __init__(self, scenes: list[SceneCache], crop: int = 128, augment: bool = True,
                 rgb_shadows: bool = True, keys: tuple[str, ...] = SAMPLE_KEYS):
        if not scenes:
            raise InputError("no training scenes")
        self.scenes = scenes
        self.augment = augment
        self.rgb_shadows = rgb_shadows
        unknown = set(keys) - set(SAMPLE_KEYS)
        if unknown:
            raise ValueError(f"unknown sample keys {sorted(unknown)}")
        self.keys = tuple(keys)
        self.crop = int(min([crop] + [min(s.meta["size"]) for s in scenes]))
        self.items = [(i, vid) for i, s in enumerate(scenes) for vid in s.view_ids]
        self.cams = [{v.id: v.camera for v in s.scene.views} for s in scenes]

    def sample(self, rng: np.random.Generator) -> dict[str, np.ndarray]:
        si, vid = self.items[int(rng.integers(len(self.items)))]
        sc = self.scenes[si]
        meta = sc.meta
        K = len(meta["suns"])
        s = int(rng.integers(K))
        t = int(rng.integers(K - 1)) if K > 1 else 0
        if K > 1 and t >= s:
            t += 1
        j = int(rng.integers(meta["skies"]))
        aug = draw_augmentation(rng, self.augment)
        w, h = meta["size"]
        c = self.crop
        y0, x0 = int(rng.integers(h - c + 1)), int(rng.integers(w - c + 1))
        win = (slice(y0, y0 + c), slice(x0, x0 + c))
        suns = np.asarray(meta["suns"])
        csuns = meta["colour_suns"]
        p = csuns[nearest_sun(suns[csuns], suns[s])]  # nearest precomputed source sun

        with np.load(sc.cache / f"{vid}.npz") as z:
            members: dict[str, np.ndarray] = {}

            def get(name: str) -> np.ndarray:
                if name not in members:  # an npz member is decompressed whole, once
                    members[name] = z[name]
                return members[name][win].astype(np.float32)

            def rgb_shadow(k: int) -> np.ndarray:
                if not self.rgb_shadows:  # buffers' grey_shadows convention: the mask x 5
                    return np.repeat(get(f"proxy{k}")[..., None], 5, axis=-1)
                col = develop(composite(get(f"rgb{k}_s{p}"), get(f"rgb{k}_y{j}"), aug),
                              aug, 1.0)
                return np.concatenate([col, get(f"rgbgeo{k}")], -1)

            make = {
                "image": lambda: develop(composite(get(f"sun{s}"), get(f"sky{j}"), aug),
                                         aug, 1.0),
                "target": lambda: develop(composite(get(f"sun{t}"), get(f"sky{j}"), aug),
                                          aug, 2.0),
                "cloudy": lambda: develop(get("cloudy") * np.float32(meta["cloudy_scale"]),
                                          aug, 2.0),
                "gt_src": lambda: get(f"gt{s}")[..., None],
                "gt_tgt": lambda: get(f"gt{t}")[..., None],
                "shadow_src": lambda: get(f"proxy{s}")[..., None],
                "shadow_tgt": lambda: get(f"proxy{t}")[..., None],
                "rgb_shadow_src": lambda: rgb_shadow(s),
                "rgb_shadow_tgt": lambda: rgb_shadow(t)}
            # only what is asked for is read
            out = {k: make[k]() for k in self.keys if k in make}
            if "illumination" not in self.keys:
                return out
            g = get("geom")
        cam = self.cams[si][vid]
        g[..., 0:3] += cam.center.astype(np.float32)
        ccam = _CropCamera(np.asarray(cam.R), cam.center, c, c)
        out["illumination"] = B.illumination_buffers(ccam, g, suns[s], suns[t],
                                                     np.asarray(meta["up"]))
        return {k: out[k] for k in self.keys}

    def batch(self, rng: np.random.Generator, n: int) -> dict[str, torch.Tensor]:
        samples = [self.sample(rng) for _ in range(n)]
        return {k: torch.from_numpy(np.ascontiguousarray(
            np.stack([s[k] for s in samples]).transpose(0, 3, 1, 2))) for k in self.keys}


def illumination_channels() -> tuple[str, ...]:
    return tuple(B.ILLUMINATION_CHANNELS)


def nearest_sun(dirs: np.ndarray, d: np.ndarray) -> int:
    """Index of the direction in (K, 3) closest to (3,) ``d``."""
    return int(np.argmax(np.asarray(dirs) @ np.asarray(d)))
