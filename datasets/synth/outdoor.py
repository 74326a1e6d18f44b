"""``mvframe synth outdoor``: a procedural street or courtyard rendered with Mitsuba 3 into
an mvframe scene plus its ground truth (thesis 4.4 and A.1; layout in docs/synthetic.md).
"""

from __future__ import annotations

import json
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, ValidationInfo, field_validator

from mvframe import Lighting, Params, Proxy, RunContext, Scene, Sun, Synthesizer, imageio

from . import layout as layout_mod
from . import render as rnd
from . import truth

GENERATOR_VERSION = "1"
#: Composited images are exposed so that this luminance percentile maps to EXPOSURE_TARGET.
EXPOSURE_PERCENTILE = 90.0
EXPOSURE_TARGET = 0.7
_SIZE = re.compile(r"^\s*(\d+)\s*[xX]\s*(\d+)\s*$")


class OutdoorParams(Params):
    seed: int = Field(0, ge=0, description="random seed: geometry, textures, cameras, lights")
    views: int = Field(24, description="number of camera views (at least 2)")
    size: str = Field("640x480", description="image size WIDTHxHEIGHT in pixels")
    suns: int = Field(8, ge=1, le=64, description="sun positions rendered as sun layers")
    skies: int = Field(2, ge=1, le=8, description="sky conditions rendered as sky layers")
    spp: int = Field(4, ge=1, le=4096, description="Monte Carlo samples per pixel")
    eval_suns: int = Field(1, ge=0, description="sun positions (the first ones) also rendered "
                                                 "without the removable objects")
    variant: Literal["auto", "street", "courtyard"] = Field(
        "auto", description="scene kind; auto draws it from the seed.")
    image_encoding: Literal["srgb8", "linear_exr"] = Field(
        "srgb8", description="encoding of the scene's composited images.")

    @field_validator("views")
    @classmethod
    def _views(cls, v: int) -> int:
        if v < 2:
            raise ValueError(f"need at least 2 views for a multi-view scene, got {v}")
        if v > 2000:
            raise ValueError(f"at most 2000 views, got {v}")
        return v

    @field_validator("size")
    @classmethod
    def _size(cls, v: str) -> str:
        m = _SIZE.match(v)
        if not m:
            raise ValueError(f"expected WIDTHxHEIGHT in pixels (e.g. 640x480), got {v!r}")
        w, h = int(m.group(1)), int(m.group(2))
        if w < 16 or h < 16:
            raise ValueError(f"width and height must be at least 16 pixels, got {w}x{h}")
        if w > 8192 or h > 8192:
            raise ValueError(f"width and height must be at most 8192 pixels, got {w}x{h}")
        return f"{w}x{h}"

    @field_validator("eval_suns")
    @classmethod
    def _eval(cls, v: int, info: ValidationInfo) -> int:
        suns = info.data.get("suns")
        if suns is not None and v > suns:
            raise ValueError(f"eval_suns ({v}) cannot exceed suns ({suns})")
        return v

    @property
    def width_height(self) -> tuple[int, int]:
        w, h = self.size.split("x")
        return int(w), int(h)


class OutdoorSynthesizer(Synthesizer):
    """Procedural outdoor scene with sun/sky/cloudy layers and ground truth."""

    name = "outdoor"
    summary = ("procedural street or courtyard rendered with Mitsuba 3: sun, sky and cloudy "
               "layers, depth, normals, instance and shadow masks, object-free renders")
    Params = OutdoorParams

    def generate(self, params: Params, out: Path, ctx: RunContext) -> None:
        assert isinstance(params, OutdoorParams)
        generate_outdoor(params, Path(out), ctx)


# -- the generator -------------------------------------------------------------------------------
def _lighting(rng: np.random.Generator, p: OutdoorParams, first_azimuth: tuple[float, float],
              first_elevation: tuple[float, float]) -> tuple[list[dict], list[dict]]:
    """The sun positions and sky conditions (docs/synthetic.md, "Lighting")."""
    suns = []
    positions = truth.sun_positions(rng, p.suns, first_azimuth, first_elevation)
    for i, (az, el) in enumerate(positions):
        d = truth.sun_vector(az, el)
        suns.append({"index": i, "name": f"sun_{i:02d}", "azimuth_deg": az,
                     "elevation_deg": el, "direction": d.tolist(), "eval": i < p.eval_suns})
    skies = []
    for j in range(p.skies):
        turb = float(rng.uniform(2.0, 3.5) if j == 0 else rng.uniform(3.5, 8.0))
        s = suns[j % len(suns)]
        skies.append({"index": j, "name": f"sky_{j:02d}", "model": "hosek-wilkie (mitsuba sunsky)",
                      "turbidity": turb, "sun_azimuth_deg": s["azimuth_deg"],
                      "sun_elevation_deg": s["elevation_deg"], "sun_direction": s["direction"]})
    return suns, skies


def _exposure(r: rnd.Renderer, cams, sun: dict, sky: dict, turb: float) -> float:
    """Scale putting the composite's luminance percentile at the target (small pre-pass)."""
    lum = []
    for cam in cams[:: max(1, len(cams) // 4)]:
        small = cam.scaled(min(1.0, 96 / cam.width))
        small = small.model_copy(update={"cx": small.width / 2, "cy": small.height / 2})
        r.set_sky(r.scene("sun"), np.array(sun["direction"]), turb)
        r.set_sky(r.scene("sky"), np.array(sky["sun_direction"]), sky["turbidity"])
        img = r.render(r.scene("sun"), small, 4, 7) + r.render(r.scene("sky"), small, 4, 7)
        lum.append(imageio.luminance(img))
    p = float(np.percentile(np.concatenate([x.ravel() for x in lum]), EXPOSURE_PERCENTILE))
    return EXPOSURE_TARGET / p if p > 0 else 1.0


def write_exr_channels(path: Path, channels: dict[str, np.ndarray],
                       half: bool = False) -> None:
    """Write (H, W) or (H, W, 3) arrays as named channels of a ZIP-compressed OpenEXR
    file, float32 or (``half``) float16."""
    import OpenEXR

    path.parent.mkdir(parents=True, exist_ok=True)
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    dt = np.float16 if half else np.float32
    data = {k: np.ascontiguousarray(v, dtype=dt) for k, v in channels.items()}
    with OpenEXR.File(header, data) as f:
        f.write(str(path))


def read_exr_channels(path: Path) -> dict[str, np.ndarray]:
    """Read every channel of an OpenEXR file (what :func:`write_exr_channels` wrote)."""
    import OpenEXR

    with OpenEXR.File(str(path)) as f:
        return {k: np.array(c.pixels, dtype=np.float32) for k, c in f.channels().items()}


def write_layer(path: Path, image: np.ndarray) -> None:
    """A linear RGB layer (H, W, 3) as a half-float OpenEXR (``mvframe.imageio`` reads it);
    float16 keeps 3 significant digits, far below the Monte Carlo noise, at half the disk."""
    write_exr_channels(path, {"RGB": np.minimum(image, 65000.0)}, half=True)


def read_depth(path: Path) -> np.ndarray:
    """A ground-truth depth map (H, W) float32, inf where the pixel sees no geometry."""
    z = read_exr_channels(path)["Z"]
    return np.where(z > 0, z, np.inf).astype(np.float32)


def read_normals(path: Path) -> np.ndarray:
    """A ground-truth normal map (H, W, 3) float32 (world frame, zeros on the sky)."""
    c = read_exr_channels(path)
    return np.stack([c["X"], c["Y"], c["Z"]], axis=-1)


@dataclass
class _ViewJob:
    """Everything one view's renders and ground truth need (see :meth:`render_view`)."""

    r: rnd.Renderer
    p: OutdoorParams
    gt: Path
    staging: Path
    full: Proxy
    static: Proxy
    face_instance: np.ndarray
    suns: list[dict]
    skies: list[dict]
    sun_turbidity: float
    exposure: float

    def render_view(self, vi: int, cam) -> Path:
        """Render and write one view's layers and ground truth; return the path of its
        composited image."""
        r, p, gt, vid = self.r, self.p, self.gt, cam.id
        # a fixed sampler seed per view and layer; the object-free renders reuse it
        seed = (p.seed * 100003 + vi * 101) % (2**31)
        depth, normals = r.geometry(cam)
        write_exr_channels(gt / "depth" / f"{vid}.exr",
                           {"Z": np.where(np.isfinite(depth), depth, 0.0)})
        write_exr_channels(gt / "normals" / f"{vid}.exr",
                           {"X": normals[..., 0], "Y": normals[..., 1], "Z": normals[..., 2]})
        ids = truth.instance_map(self.full, self.face_instance, cam)
        _write_u16(gt / "instance" / f"{vid}.png", ids)
        eval_suns = [s for s in self.suns if s["eval"]]
        layers: dict[str, np.ndarray] = {}
        for objects in (True, False):
            sub = "layers" if objects else "layers_noobj"
            mesh = self.full if objects else self.static
            for s in self.suns if objects else eval_suns:
                sc = r.scene("sun", objects)
                r.set_sky(sc, np.array(s["direction"]), self.sun_turbidity)
                img = r.render(sc, cam, p.spp, seed + s["index"]) * self.exposure
                write_layer(gt / sub / s["name"] / f"{vid}.exr", img)
                layers[f"{sub}/{s['name']}"] = img
                lit = truth.sunlit_mask(mesh, cam, np.array(s["direction"]))
                shadow = "shadow" if objects else "shadow_noobj"
                imageio.write_mask(gt / shadow / s["name"] / f"{vid}.png", lit)
            if not objects and not eval_suns:
                continue
            for s in self.skies:
                sc = r.scene("sky", objects)
                r.set_sky(sc, np.array(s["sun_direction"]), s["turbidity"])
                img = r.render(sc, cam, p.spp, seed + 50 + s["index"]) * self.exposure
                write_layer(gt / sub / s["name"] / f"{vid}.exr", img)
                layers[f"{sub}/{s['name']}"] = img
        cloudy = r.render(r.scene("cloudy"), cam, p.spp, seed + 99)
        write_layer(gt / "layers" / "cloudy" / f"{vid}.exr", cloudy)
        comp = layers["layers/sun_00"] + layers["layers/sky_00"]
        write_layer(gt / "composite" / f"{vid}.exr", comp)
        if "layers_noobj/sun_00" in layers:
            comp0 = layers["layers_noobj/sun_00"] + layers["layers_noobj/sky_00"]
            write_layer(gt / "composite_noobj" / f"{vid}.exr", comp0)
        ip = self.staging / "images" / f"{vid}{imageio.extension_for(p.image_encoding)}"
        imageio.write_image(ip, comp, p.image_encoding)
        return ip


def generate_outdoor(p: OutdoorParams, out: Path, ctx: RunContext) -> None:
    """Render the scene of ``p`` into the empty folder ``out`` (see docs/synthetic.md)."""
    t0 = time.monotonic()
    log = ctx.logger
    w, h = p.width_height
    lay = layout_mod.build(p.seed, p.views, (w, h), p.variant)
    rng = np.random.default_rng([p.seed, 1])
    suns, skies = _lighting(rng, p, lay.info["first_sun_azimuth"],
                            lay.info["first_sun_elevation"])
    sun_turbidity = skies[0]["turbidity"]

    # instances: one id per named object (several materials may share one)
    names = list(dict.fromkeys(part.name for part in lay.parts))
    inst_id = {n: i + 1 for i, n in enumerate(names)}
    kinds = {part.name: (part.kind, part.removable) for part in lay.parts}
    v, f, face_part = rnd.true_mesh(lay.parts)
    face_instance = np.array([inst_id[lay.parts[k].name] for k in range(len(lay.parts))],
                             dtype=np.int32)[face_part]
    full = Proxy(v, f, threads=ctx.threads)
    keep = ~np.array([lay.parts[k].removable for k in range(len(lay.parts))])[face_part]
    static = Proxy(v, f[keep], threads=ctx.threads)

    staging = out / ".staging"
    gt = staging / "gt"
    gt.mkdir(parents=True)
    full.save(gt / "mesh.ply")
    np.savez_compressed(gt / "mesh_instances.npz", face_instance=face_instance)
    (gt / "instances.json").write_text(json.dumps(
        [{"id": inst_id[n], "name": n, "kind": kinds[n][0], "removable": kinds[n][1]}
         for n in names], indent=1))

    timings: dict[str, float] = {"layout": time.monotonic() - t0}
    with tempfile.TemporaryDirectory(prefix="mvframe-synth-") as assets:
        shapes = rnd.write_assets(lay, Path(assets))
        r = rnd.Renderer(shapes, sun_turbidity)
        exposure = _exposure(r, lay.cameras, suns[0], skies[0], sun_turbidity)
        timings["assets_and_exposure"] = time.monotonic() - t0 - timings["layout"]
        track = ctx.progress.track("synth outdoor: views", len(lay.cameras))
        image_paths = []
        removable_ids = np.array([inst_id[n] for n in names if kinds[n][1]], dtype=np.int32)
        job = _ViewJob(r=r, p=p, gt=gt, staging=staging, full=full, static=static,
                       face_instance=face_instance, suns=suns,
                       skies=skies, sun_turbidity=sun_turbidity, exposure=exposure)
        for vi, cam in enumerate(lay.cameras):
            image_paths.append(job.render_view(vi, cam))
            track.advance()
        timings["render"] = time.monotonic() - t0 - sum(timings.values())

    sun0 = suns[0]
    metadata: dict[str, Any] = {"synth": {
        "generator": "outdoor", "version": GENERATOR_VERSION, "params": p.model_dump(),
        "variant": lay.variant, "mitsuba_variant": rnd.variant(), "spp": p.spp,
        "max_depth": rnd.MAX_DEPTH, "exposure": exposure,
        "exposure_rule": f"luminance p{EXPOSURE_PERCENTILE:g} of sun_00+sky_00 -> "
                         f"{EXPOSURE_TARGET}",
        "sun_convention": "+z up; azimuth deg from +x towards +y; elevation deg above z=0; "
                          "direction = unit vector towards the sun",
        "suns": suns, "skies": skies, "sun_turbidity": sun_turbidity,
        "composite": {"sun": "sun_00", "sky": "sky_00"},
        "cloudy": {"radiance": rnd.CLOUDY_RADIANCE, "exposure": 1.0},
        "layout": lay.info, "timings_s": timings,
        "instances": "gt/instances.json", "mask_layer": "removable",
    }}
    scene = Scene.new(staging / "_", lay.cameras, image_paths,
                      [p.image_encoding] * len(image_paths),
                      name=f"synth-outdoor-{lay.variant}-{p.seed}", up=[0.0, 0.0, 1.0],
                      metric_scale=1.0,
                      lighting=Lighting(sun=Sun(direction=np.array(sun0["direction"])),
                                        sky={"layer": "sky_00", **skies[0]}),
                      metadata=metadata)
    for cam in lay.cameras:  # each view's mask from its instance map, one view at a time
        scene.set_mask(cam.id, "removable",
                       np.isin(_read_u16(gt / "instance" / f"{cam.id}.png"), removable_ids))
        scene.set_view_metadata(cam.id, layers="gt/layers", index=int(cam.id[1:]))
    scene.add_file("gt", gt)
    scene.write_into(out, move_from=staging)
    shutil.rmtree(staging, ignore_errors=True)
    log.info("synth outdoor: %d views in %.1f s", len(lay.cameras), time.monotonic() - t0)


def _read_u16(path: Path) -> np.ndarray:
    """An integer map written by :func:`_write_u16`."""
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise OSError(f"{path}: could not read")
    return a


def _write_u16(path: Path, a: np.ndarray) -> None:
    """An integer map (H, W) as a 16-bit single-channel PNG."""
    import cv2

    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), np.ascontiguousarray(a.astype(np.uint16))):
        raise OSError(f"{path}: could not write")


def read_instances(path: Path) -> np.ndarray:
    """A ground-truth instance-id map (H, W) int32 (0: no object)."""
    import cv2

    a = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if a is None:
        raise OSError(f"{path}: cannot read")
    return a.astype(np.int32)
