"""Mitsuba 3 rendering of a generated layout: scene files (PLY meshes, texture PNGs), the
sun / sky / cloudy scenes, per-view renders and the geometry AOVs.

The variant is ``llvm_ad_rgb`` (vectorised, all cores) and falls back to ``scalar_rgb``
when LLVM cannot be initialised. Lighting layers (thesis 4.4.2) are separate renders that
add up: Mitsuba's Hosek-Wilkie ``sunsky`` emitter with ``sky_scale`` 0 gives the sun layer,
with ``sun_scale`` 0 the sky layer; the cloudy layer is a ``constant`` emitter.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import numpy as np

from mvframe import Camera

from .layout import Layout, Material
from .meshes import Part
from .textures import write_texture

log = logging.getLogger("mvframe.synth")

#: Path length limit (Mitsuba's ``max_depth``): direct light plus one indirect bounce.
MAX_DEPTH = 3
#: Radiance of the uniform "cloudy" sky (mid grey, thesis 4.4.2).
CLOUDY_RADIANCE = 0.5

_VARIANT: str | None = None


def mitsuba():
    """Import Mitsuba and set the variant once: ``llvm_ad_rgb``, else ``scalar_rgb``."""
    global _VARIANT
    import mitsuba as mi

    if _VARIANT is None:
        try:
            mi.set_variant("llvm_ad_rgb")
            import drjit as dr

            dr.eval(mi.Float([1.0, 2.0]) * 2)  # forces the LLVM backend to start
            _VARIANT = "llvm_ad_rgb"
        except Exception as exc:  # noqa: BLE001 - any LLVM failure means: fall back
            log.warning("Mitsuba llvm_ad_rgb unavailable (%s); using scalar_rgb", exc)
            mi.set_variant("scalar_rgb")
            _VARIANT = "scalar_rgb"
    elif mi.variant() != _VARIANT:
        mi.set_variant(_VARIANT)
    return mi


def variant() -> str:
    mitsuba()
    assert _VARIANT is not None
    return _VARIANT


# -- scene files -------------------------------------------------------------------------------
def write_ply(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray) -> None:
    """Binary little-endian PLY with positions, texture coordinates and triangles."""
    v = np.zeros(len(vertices), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"),
                                        ("u", "<f4"), ("v", "<f4")])
    v["x"], v["y"], v["z"] = vertices[:, 0], vertices[:, 1], vertices[:, 2]
    v["u"], v["v"] = uv[:, 0], uv[:, 1]
    f = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    f["n"] = 3
    f["i"] = faces
    head = ("ply\nformat binary_little_endian 1.0\n"
            f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
            "property float u\nproperty float v\n"
            f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    with open(path, "wb") as fh:
        fh.write(head.encode("ascii"))
        fh.write(v.tobytes())
        fh.write(f.tobytes())


def _bsdf(name: str, m: Material, folder: Path) -> dict[str, Any]:
    if m.texture is not None:
        tex = folder / f"{name}.png"
        write_texture(tex, m.texture)
        refl: dict[str, Any] = {"type": "bitmap", "filename": str(tex), "raw": False}
    else:
        refl = {"type": "rgb", "value": list(m.color)}
    if m.kind == "glass":
        return {"type": "thindielectric", "int_ior": 1.5, "ext_ior": 1.0}
    if m.kind == "plastic":  # car paint, window glass: diffuse base under a clear coat
        return {"type": "plastic", "diffuse_reflectance": refl, "int_ior": 1.5}
    bsdf = {"type": "diffuse", "reflectance": refl}
    return {"type": "twosided", "bsdf": bsdf} if m.twosided else bsdf


def write_assets(layout: Layout, folder: Path) -> dict[str, list[dict[str, Any]]]:
    """Write every part's PLY and every material's texture into ``folder``; return the
    Mitsuba shape dicts, ``{"static": [...], "removable": [...]}``."""
    folder.mkdir(parents=True, exist_ok=True)
    bsdfs = {n: _bsdf(n, m, folder) for n, m in layout.materials.items()}
    shapes: dict[str, list[dict[str, Any]]] = {"static": [], "removable": []}
    for k, p in enumerate(layout.parts):
        path = folder / f"part{k:04d}.ply"
        write_ply(path, p.vertices, p.faces, p.uv)
        shapes["removable" if p.removable else "static"].append(
            {"type": "ply", "filename": str(path), "face_normals": True,
             "bsdf": bsdfs[p.material]})
    return shapes


def true_mesh(parts: list[Part], include_removable: bool = True):
    """All parts merged: ``(vertices (V, 3), faces (F, 3), face_part (F,))`` where
    face_part indexes ``parts``."""
    vs, fs, ids, off = [], [], [], 0
    for k, p in enumerate(parts):
        if p.removable and not include_removable:
            continue
        vs.append(p.vertices)
        fs.append(p.faces + off)
        ids.append(np.full(len(p.faces), k, dtype=np.int32))
        off += len(p.vertices)
    return np.concatenate(vs), np.concatenate(fs).astype(np.int32), np.concatenate(ids)


# -- scenes and renders ----------------------------------------------------------------------
class Renderer:
    """The Mitsuba scenes of one layout: ``sun``, ``sky`` and ``cloudy`` lighting, each with
    and (``_noobj``) without the removable objects, built on first use."""

    def __init__(self, shapes: dict[str, list[dict[str, Any]]], sun_turbidity: float):
        self.mi = mitsuba()
        self.shapes = shapes
        self.sun_turbidity = sun_turbidity
        self._scenes: dict[str, Any] = {}

    def _emitter(self, lighting: str) -> dict[str, Any]:
        if lighting == "cloudy":
            return {"type": "constant", "radiance": {"type": "rgb", "value": CLOUDY_RADIANCE}}
        sun = lighting == "sun"
        return {"type": "sunsky", "sun_direction": [0.0, 0.0, 1.0],
                "turbidity": self.sun_turbidity, "albedo": 0.2,
                "sun_scale": 1.0 if sun else 0.0, "sky_scale": 0.0 if sun else 1.0}

    def scene(self, lighting: str, objects: bool = True, aov: bool = False):
        key = f"{lighting}{'' if objects else '_noobj'}{'_aov' if aov else ''}"
        if key not in self._scenes:
            d: dict[str, Any] = {"type": "scene", "emitter": self._emitter(lighting)}
            if aov:
                d["integrator"] = {"type": "aov", "aovs": "pp:position,nn:geo_normal"}
            else:
                d["integrator"] = {"type": "path", "max_depth": MAX_DEPTH}
            groups = self.shapes["static"] + (self.shapes["removable"] if objects else [])
            for k, s in enumerate(groups):
                d[f"shape{k:04d}"] = s
            self._scenes[key] = self.mi.load_dict(d)
        return self._scenes[key]

    def set_sky(self, scene, sun_direction: np.ndarray, turbidity: float) -> None:
        """Point a sunsky scene's sun (or the sky model's sun) and set its turbidity."""
        params = self.mi.traverse(scene)
        params["emitter.sun_direction"] = [float(c) for c in sun_direction]
        params["emitter.turbidity"] = float(turbidity)
        params.update()

    def sensor(self, cam: Camera, spp: int, pixel_centres: bool = False):
        """A Mitsuba perspective sensor equal to ``cam`` (pinhole, centred principal point,
        box pixel filter). ``pixel_centres``: one ray through each pixel centre."""
        mi = self.mi
        if abs(cam.cx - cam.width / 2) > 1e-6 or abs(cam.cy - cam.height / 2) > 1e-6:
            raise ValueError("the synthetic cameras have a centred principal point")
        c, fwd, up = cam.center, cam.forward, cam.up
        sampler = ({"type": "stratified", "sample_count": 1, "jitter": False} if pixel_centres
                   else {"type": "independent", "sample_count": spp})
        return mi.load_dict({
            "type": "perspective", "fov": cam.fov_degrees()[0], "fov_axis": "x",
            "near_clip": 0.01, "far_clip": 10000.0,
            "to_world": mi.ScalarTransform4f().look_at(origin=c.tolist(),
                                                       target=(c + fwd).tolist(),
                                                       up=up.tolist()),
            "film": {"type": "hdrfilm", "width": cam.width, "height": cam.height,
                     "rfilter": {"type": "box"}, "pixel_format": "rgb"},
            "sampler": sampler,
        })

    def render(self, scene, cam: Camera, spp: int, seed: int) -> np.ndarray:
        """Linear RGB (H, W, 3) float32, clamped at 0 (sunsky RGB can dip below)."""
        img = self.mi.render(scene, sensor=self.sensor(cam, spp), spp=spp, seed=seed)
        return np.maximum(np.asarray(img, dtype=np.float32)[..., :3], 0.0)

    def geometry(self, cam: Camera) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth z-depth (H, W) (inf where nothing is hit) and world-space unit
        normals (H, W, 3) facing the camera (zeros where nothing is hit), from Mitsuba's
        position and geometric-normal AOVs through each pixel centre."""
        scene = self.scene("cloudy", aov=True)
        a = np.asarray(self.mi.render(scene, sensor=self.sensor(cam, 1, True), spp=1),
                       dtype=np.float64)
        pos, nrm = a[..., 0:3], a[..., 3:6]
        hit = np.linalg.norm(nrm, axis=-1) > 0.5
        z = (pos @ cam.R[2] + cam.t[2]).astype(np.float32)
        depth = np.where(hit, z, np.inf).astype(np.float32)
        view = pos - cam.center
        flip = np.einsum("hwc,hwc->hw", nrm, view) > 0
        nrm = np.where(flip[..., None], -nrm, nrm)
        nrm = np.where(hit[..., None], nrm, 0.0).astype(np.float32)
        return depth, nrm
