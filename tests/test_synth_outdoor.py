"""`mvframe synth outdoor` on a tiny scene: files and metadata, ground truth against the
core ray caster, shadow masks against occluders and the renders, object-free renders."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.ndimage import binary_dilation

from mvframe import Proxy, RunContext, Scene, imageio
from mvframe_datasets.synth import OutdoorParams, OutdoorSynthesizer, truth
from mvframe_datasets.synth.outdoor import read_depth, read_instances, read_normals

LUM = np.array([0.2126, 0.7152, 0.0722], dtype=np.float32)
PARAMS = dict(seed=10, views=3, size="64x48", spp=4, suns=2, skies=1, eval_suns=1,
              variant="street")


@pytest.fixture(scope="module")
def scene_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("synth") / "street"
    out.mkdir()
    OutdoorSynthesizer().generate(OutdoorParams(**PARAMS), out, RunContext.create(quiet=True))
    return out


@pytest.fixture(scope="module")
def scene(scene_dir):
    return Scene.load(scene_dir)


@pytest.fixture(scope="module")
def true_mesh(scene_dir):
    return Proxy.load(scene_dir / "gt" / "mesh.ply")


def _layer(scene_dir, sub, name, vid):
    return imageio.read_image(scene_dir / "gt" / sub / name / f"{vid}.exr") @ LUM


def test_files_and_metadata_load(scene, scene_dir, true_mesh):
    syn = scene.metadata["synth"]
    assert len(scene) == 3 and scene.view_ids == ("v000", "v001", "v002")
    assert np.allclose(scene.up, [0, 0, 1]) and scene.metric_scale == 1.0
    assert not scene.has_proxy and "gt" in scene.files
    assert syn["mitsuba_variant"] in ("llvm_ad_rgb", "scalar_rgb")
    assert [s["name"] for s in syn["suns"]] == ["sun_00", "sun_01"]
    assert [s["eval"] for s in syn["suns"]] == [True, False]
    for s in syn["suns"]:  # the documented az/el convention, stored with the vector
        assert np.allclose(truth.sun_vector(s["azimuth_deg"], s["elevation_deg"]), s["direction"])
    assert np.allclose(scene.lighting.sun.direction, syn["suns"][0]["direction"])
    gt = scene_dir / "gt"
    inst = json.loads((gt / "instances.json").read_text())
    assert {"car", "person", "tree", "pergola", "facade", "ground"} <= {i["kind"] for i in inst}
    assert all(i["removable"] == (i["kind"] in ("car", "person")) for i in inst)
    face_instance = np.load(gt / "mesh_instances.npz")["face_instance"]
    assert face_instance.shape == (len(true_mesh.faces),)
    for v in scene.views:
        img = v.image()
        assert img.shape == (48, 64, 3) and v.camera.size == (64, 48)
        fov = v.camera.fov_degrees()[0]
        assert 50 <= fov <= 70 and 1.45 < v.camera.center[2] < 1.8
        for rel in ("layers/sun_00", "layers/sun_01", "layers/sky_00", "layers/cloudy",
                    "layers_noobj/sun_00", "layers_noobj/sky_00", "composite", "composite_noobj"):
            assert (gt / rel / f"{v.id}.exr").is_file(), rel
        for rel in ("shadow/sun_00", "shadow/sun_01", "shadow_noobj/sun_00"):
            assert (gt / rel / f"{v.id}.png").is_file(), rel
        # composite = sun_00 + sky_00, and the scene image is its sRGB encoding
        sun = imageio.read_image(gt / "layers/sun_00" / f"{v.id}.exr")
        sky = imageio.read_image(gt / "layers/sky_00" / f"{v.id}.exr")
        comp = imageio.read_image(gt / "composite" / f"{v.id}.exr")
        assert np.allclose(comp, sun + sky, rtol=2e-3, atol=1e-4)  # half floats
        png = imageio.linear_to_srgb(img)
        assert np.abs(png - imageio.linear_to_srgb(comp)).max() < 1.5 / 255
        assert v.mask("removable") is not None


def test_depth_and_normals_match_the_core_ray_caster(scene, scene_dir, true_mesh):
    for v in scene.views:
        gt_depth = read_depth(scene_dir / "gt" / "depth" / f"{v.id}.exr")
        depth, normals = true_mesh.render_depth(v.camera, with_normals=True)
        assert (np.isfinite(gt_depth) == np.isfinite(depth)).mean() > 0.995
        both = np.isfinite(gt_depth) & np.isfinite(depth)
        rel = np.abs(gt_depth[both] - depth[both]) / depth[both]
        assert np.quantile(rel, 0.99) < 1e-4, "Mitsuba's camera differs from mvframe's"
        gt_n = read_normals(scene_dir / "gt" / "normals" / f"{v.id}.exr")
        agree = np.einsum("ij,ij->i", gt_n[both], normals[both])
        assert np.quantile(agree, 0.01) > 0.999


def test_instance_masks_are_the_removable_objects(scene, scene_dir):
    inst = json.loads((scene_dir / "gt" / "instances.json").read_text())
    removable = [i["id"] for i in inst if i["removable"]]
    for v in scene.views:
        ids = read_instances(scene_dir / "gt" / "instance" / f"{v.id}.png")
        m = v.mask("removable")
        assert np.array_equal(m, np.isin(ids, removable))
        assert m.any(), "the tiny scene should show a car or a person in every view"


def test_shadow_mask_matches_the_sun_layer(scene, scene_dir):
    # lit and shadowed surface pixels differ strongly in the sun-only render, so the sun
    # direction convention of the masks is the one Mitsuba rendered with
    for v in scene.views:
        lit = imageio.read_mask(scene_dir / "gt/shadow/sun_00" / f"{v.id}.png")
        surf = np.isfinite(read_depth(scene_dir / "gt/depth" / f"{v.id}.exr"))
        sun = _layer(scene_dir, "layers", "sun_00", v.id)
        core_lit = ~binary_dilation(~lit, iterations=1) & surf
        core_dark = ~binary_dilation(lit, iterations=1) & surf
        assert core_lit.sum() > 50 and core_dark.sum() > 50
        assert np.median(sun[core_lit]) > 5 * np.median(sun[core_dark])


@pytest.mark.parametrize("kind", ["pergola", "tree", "car"])
def test_shadow_pixel_flips_when_its_occluder_is_removed(scene, scene_dir, true_mesh, kind):
    inst = {i["id"]: i for i in json.loads((scene_dir / "gt/instances.json").read_text())}
    face_instance = np.load(scene_dir / "gt/mesh_instances.npz")["face_instance"]
    sun = np.array(scene.metadata["synth"]["suns"][0]["direction"])
    v = scene.views[0]
    lit = imageio.read_mask(scene_dir / "gt/shadow/sun_00" / f"{v.id}.png").ravel()
    pts, nrm, face = truth.visible_points(true_mesh, v.camera)
    cast = (face >= 0) & ~lit & (nrm @ sun > 0)  # cast shadow (not attached)
    hits = true_mesh.intersect(pts[cast] + nrm[cast] * truth.SHADOW_EPS,
                               np.broadcast_to(sun, (int(cast.sum()), 3)), t_min=1e-4)
    assert hits.hit.all()
    occ = face_instance[hits.face]
    kinds = np.array([inst[i]["kind"] for i in occ])
    assert (kinds == kind).sum() >= 5, f"no {kind} casts a shadow in view 0"
    target = np.bincount(occ[kinds == kind]).argmax()
    keep = face_instance != target
    without = Proxy(true_mesh.vertices, true_mesh.faces[keep])
    new_lit = truth.sunlit_mask(without, v.camera, sun, seen=true_mesh).ravel()
    px = np.flatnonzero(cast)[occ == target]
    flipped = np.flatnonzero(new_lit & ~lit)
    # pixels the target shadowed flip to sunlit, unless a second occluder is behind it...
    assert len(flipped) >= 5 and new_lit[px].mean() > 0.3
    # ... and only those: removing it lights nothing it did not shadow, darkens nothing
    assert set(flipped) <= set(px)
    assert not (lit & ~new_lit).any()


def test_object_free_render_differs_only_in_the_masks(scene, scene_dir):
    # Object-free renders reuse the sampler seed of the originals (common random numbers):
    # a pixel whose paths never touch a removed object gets the same samples and the same
    # value, so most pixels outside the masks are bit-identical. Outside the instance masks
    # and the objects' cast shadows (the shadow masks say where) what remains is the
    # objects' indirect light: paths that bounced off or were blocked by a car. Its
    # systematic part (the signed mean) is the objects' interreflection and sky occlusion,
    # measured at ~1% of the image mean; its per-pixel part is Monte Carlo noise of the
    # diverged paths at 4 spp, ~2-3% mean absolute. Inside the masks the change is the
    # object itself, ~100% of the mean. Tolerances: 2% bias (5% for the sky layer, where
    # the objects' sky occlusion reaches metres around them), 5% mean absolute, 10x ratio.
    checked = 0
    for v in scene.views:
        m = v.mask("removable")
        lit = imageio.read_mask(scene_dir / "gt/shadow/sun_00" / f"{v.id}.png")
        lit0 = imageio.read_mask(scene_dir / "gt/shadow_noobj/sun_00" / f"{v.id}.png")
        affected = binary_dilation(m | (lit != lit0), iterations=2)
        for layer in ("sun_00", "sky_00"):
            a = _layer(scene_dir, "layers", layer, v.id)
            b = _layer(scene_dir, "layers_noobj", layer, v.id)
            d = b - a
            out = ~affected
            scale = a.mean()
            assert (np.abs(d[out]) <= 1e-6 * scale).mean() > 0.6, layer
            assert abs(d[out].mean()) < (0.02 if layer.startswith("sun") else 0.05) * scale
            assert np.abs(d[out]).mean() < 0.05 * scale, layer
            assert np.abs(d[m]).mean() > 10 * np.abs(d[out]).mean(), layer
        a = _layer(scene_dir, "layers", "sun_00", v.id)
        b = _layer(scene_dir, "layers_noobj", "sun_00", v.id)
        # the objects' cast shadows, away from shadow and mask edges (pixels integrate
        # their whole footprint, the masks sample the centre): dark before, sunlit after
        gone = ~lit & lit0
        core = gone & ~binary_dilation(~gone, iterations=1) & ~binary_dilation(m, iterations=1)
        if core.sum() >= 3:
            assert np.median(b[core]) > 3 * np.median(a[core])
            checked += 1
    assert checked >= 1


def test_generation_is_deterministic(scene, scene_dir, tmp_path):
    # with 2 instead of 3 views the walk keeps its (minimum) length, so the world and the
    # first view are the same: same geometry, camera, lights and, with the fixed sampler
    # seeds, the same radiance (the exposure depends on the views it is measured on)
    out = tmp_path / "again"
    out.mkdir()
    p = OutdoorParams(**{**PARAMS, "views": 2})
    OutdoorSynthesizer().generate(p, out, RunContext.create(quiet=True))
    again = Scene.load(out)
    assert again.views[0].camera == scene.views[0].camera
    assert again.metadata["synth"]["suns"] == scene.metadata["synth"]["suns"]
    assert (out / "gt/mesh.ply").read_bytes() == (scene_dir / "gt/mesh.ply").read_bytes()
    ea, eb = again.metadata["synth"]["exposure"], scene.metadata["synth"]["exposure"]
    for rel in ("layers/sun_00/v000.exr", "layers/sky_00/v000.exr"):
        a = imageio.read_image(out / "gt" / rel) / ea
        b = imageio.read_image(scene_dir / "gt" / rel) / eb
        assert np.allclose(a, b, rtol=2e-3, atol=1e-7), rel  # float16 storage
    assert np.array_equal(read_depth(out / "gt/depth/v000.exr"),
                          read_depth(scene_dir / "gt/depth/v000.exr"))


def test_falls_back_to_scalar_rgb_when_llvm_fails(tmp_path, monkeypatch):
    import mitsuba as mi

    from mvframe_datasets.synth import render

    real = mi.set_variant

    def no_llvm(name, *a):
        if str(name).startswith("llvm"):
            raise ImportError("libLLVM not found (simulated)")
        return real(name, *a)

    monkeypatch.setattr(render, "_VARIANT", None)
    monkeypatch.setattr(mi, "set_variant", no_llvm)
    out = tmp_path / "scalar"
    out.mkdir()
    p = OutdoorParams(seed=10, views=2, size="32x24", spp=2, suns=1, skies=1)
    OutdoorSynthesizer().generate(p, out, RunContext.create(quiet=True))
    s = Scene.load(out)
    assert s.metadata["synth"]["mitsuba_variant"] == "scalar_rgb"
    assert s.views[0].image().mean() > 0.01
