"""inpaint --shadows remove: the removed objects' sky occlusion and cast shadow undone
(plugins/inpaint_planes/shading.py) on analytic scenes."""

import dataclasses

import cv2
import numpy as np
import pytest
from inpaint_fixture import make_box_room

from conftest import run_cli, tree_hash
from mvframe import Camera, Proxy, RunContext, Scene, Sun
from mvframe.core.example import box_mesh
from mvframe_inpaint_planes import shading
from mvframe_inpaint_planes.planes import Plane
from mvframe_inpaint_planes.proxyfill import kept_faces, submesh
from mvframe_inpaint_planes.selection import layer_masks

W, H = 192, 144


def quad(x0, y0, x1, y1, z=0.0):
    V = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return Proxy(V, np.array([[0, 1, 2], [0, 2, 3]]))


def wall(x, y0, y1, z0, z1):
    V = np.array([[x, y0, z0], [x, y1, z0], [x, y1, z1], [x, y0, z1]], float)
    return Proxy(V, np.array([[0, 1, 2], [0, 2, 3]]))


def test_sky_light_half_blocked_by_a_wall():
    ground = quad(-50, -50, 50, 50)
    obj = wall(0.01, -500, 500, -1, 500)  # a half-space at the point's side
    P = np.zeros((200, 3))
    P[:, 1] = np.linspace(-5, 5, 200)
    N = np.tile([0.0, 0.0, 1.0], (200, 1))
    e_clean, e_obj = shading.sky_light(P, N, ground, obj, offset=1e-3, bounce=0.3)
    # nothing but sky above open ground; a vertical half-space beside a point hides half
    # of the cosine-weighted hemisphere (by symmetry)
    np.testing.assert_allclose(e_clean, 1.0)
    assert abs(e_obj.mean() - 0.5) < 0.03
    # with bounce light from a facade in place of the sky on that side
    e_clean2, _ = shading.sky_light(P, N, Proxy(
        np.concatenate([ground.vertices, obj.vertices]),
        np.concatenate([ground.faces, obj.faces + 4])), None, offset=1e-3, bounce=0.3)
    assert abs(e_clean2.mean() - (0.5 + 0.5 * 0.3)) < 0.03


def _lit_scene(tmp_path, k_true=(6.0, 4.0, 2.0), seed=0, contact=0.0):
    """A ground with a box (the object to remove) and a long wall, rendered with the
    module's own model I = a (k s c + E) at a known k; the box is the mask layer. With
    ``contact`` > 0, the ground within that distance of the box's footprint gets a tenth
    of the sky light and no sun (what a car's body leaves the road beside it)."""
    ground = quad(-20, -20, 20, 20)
    bv, bf = box_mesh((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))
    wv, wf = box_mesh((-8.0, 8.0, 0.0), (8.0, 8.5, 3.0))
    clean = Proxy(np.concatenate([ground.vertices, wv]),
                  np.concatenate([ground.faces, wf + 4]))
    full = Proxy(np.concatenate([clean.vertices, bv]),
                 np.concatenate([clean.faces, bf + len(clean.vertices)]))
    box = Proxy(bv, bf)
    sun = np.array([-0.5, 0.6, 0.4])
    sun /= np.linalg.norm(sun)
    cams = [Camera.look_at(f"v{i}", [6 * np.cos(a), -7 + np.sin(a), 4.0], [0.3, 0.5, 0.3],
                           (0, 0, 1), W, H, fov_x_degrees=70.0)
            for i, a in enumerate(np.linspace(-0.6, 0.6, 4))]
    rng = np.random.default_rng(seed)
    staging = tmp_path / "staging"
    scene = Scene.new(staging, cams, [staging / "x.png"] * len(cams), name="lit",
                      up=(0, 0, 1), metric_scale=1.0)
    k = np.array(k_true)
    for cam in cams:
        o, d = cam.rays()
        hits = full.intersect(o, d.reshape(-1, 3))
        ok = np.isfinite(hits.t)
        X = o + d.reshape(-1, 3) * np.where(ok, hits.t, 0)[:, None]
        Nn = hits.normal
        img = np.zeros((len(X), 3))
        albedo = 0.5 + 0.1 * rng.standard_normal((len(X), 1))
        idx = np.flatnonzero(ok)
        c = np.maximum(0, Nn[idx] @ sun)
        s = shading.sun_visible(X[idx], Nn[idx], sun, full, 1e-3) & (c > 0)
        E, _ = shading.sky_light(X[idx], Nn[idx], full, None, 1e-3, 0.0, n_rays=64)
        if contact > 0:
            P = X[idx]
            gap = np.hypot(np.clip(P[:, 0], 0, 1) - P[:, 0], np.clip(P[:, 1], 0, 1) - P[:, 1])
            band = (np.abs(P[:, 2]) < 1e-3) & (gap > 0) & (gap < contact)
            s, E = s & ~band, np.where(band, 0.1 * E, E)
        img[idx] = albedo[idx] * (k * (s * c)[:, None] + E[:, None]) * 0.1
        img[~ok] = 0.8  # sky
        scene.set_image(cam.id, img.reshape(H, W, 3).astype(np.float32), "linear_exr")
        on_box = (hits.face >= len(clean.faces)).reshape(H, W)
        scene.set_mask(cam.id, "remove", on_box)
    scene.set_proxy(full)
    scene.lighting.sun = Sun(direction=tuple(sun))
    scene.save(tmp_path / "scene")
    return Scene.load(tmp_path / "scene"), sun, k, box


def test_sun_sky_ratio_recovers_k(tmp_path):
    scene, sun, k, _ = _lit_scene(tmp_path)
    ctx = RunContext(cache_dir=tmp_path / "cache")
    masks = layer_masks(scene, "remove")
    cleaned = submesh(scene.proxy, kept_faces(scene, masks, ctx))
    est, measured = shading.sun_sky_ratio(scene, masks, cleaned, sun, 1e-3, 0.0)
    np.testing.assert_allclose(est, k, rtol=0.2)
    assert measured and shading.fill_trusted(est, measured)


def test_view_gain_undoes_the_box_shadow_and_occlusion(tmp_path):
    scene, sun, k, box = _lit_scene(tmp_path, k_true=(1.5, 1.0, 0.6))
    ctx = RunContext(cache_dir=tmp_path / "cache")
    masks = layer_masks(scene, "remove")
    keep = kept_faces(scene, masks, ctx)
    cleaned = submesh(scene.proxy, keep)
    removed = submesh(scene.proxy, ~keep)
    assert len(removed.faces) >= 10  # the box but its bottom (its corners touch seen ground)
    light = shading.Correction(sun=sun, k=k, cleaned=cleaned, removed=removed, offset=1e-3,
                             reach=2.5, bounce=0.0)
    view = scene.view("v1")
    G, over = shading.view_gain(view, masks["v1"], light)
    cam = view.camera
    o, d = cam.rays()
    X = o + d.reshape(-1, 3) * cleaned.intersect(o, d.reshape(-1, 3)).t[:, None]
    X = X.reshape(H, W, 3)
    ground = np.isfinite(X[..., 2]) & (np.abs(X[..., 2]) < 1e-3) & ~masks["v1"]
    Xf = np.nan_to_num(X.reshape(-1, 3), posinf=0.0, neginf=0.0)
    in_shadow = ground & ~shading.sun_visible(Xf, np.tile([0, 0, 1.0], (len(Xf), 1)), sun,
                                              box, 1e-3).reshape(H, W)
    far = ground & (np.hypot(X[..., 0] - 0.5, X[..., 1] - 0.5) > 4) & ~in_shadow
    # away from the shadow's edge (the gain is blurred by 1.5 px against hard proxy edges)
    in_shadow = cv2.erode(in_shadow.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    assert in_shadow.sum() > 30 and far.sum() > 100
    # where the box shadowed the ground the truth is (k c + E') / E times brighter
    truth_gain = []
    for x in X[in_shadow]:
        c = max(0.0, sun[2])
        e_c, e_o = shading.sky_light(x[None], np.array([[0, 0, 1.0]]), cleaned, removed,
                                     1e-3, 0.0, n_rays=256)
        truth_gain.append((k[0] * c + e_c[0]) / e_o[0])
    g = G[in_shadow][:, 0]
    assert np.max(truth_gain) < shading.MAX_GAIN
    assert np.median(np.abs(g / np.array(truth_gain) - 1)) < 0.15
    np.testing.assert_allclose(G[far], 1.0, atol=0.02)
    np.testing.assert_allclose(G[masks["v1"]], 1.0)
    assert not over[masks["v1"]].any()
    # the fill untrusted (the images do not bear out the proxy's sun shadows): the same
    # gain, nothing filled
    G2, over2 = shading.view_gain(view, masks["v1"], dataclasses.replace(light, fill=False))
    np.testing.assert_array_equal(G2, G)
    assert over.any() and not over2.any()


def test_fill_trusted_needs_a_measured_sun_brighter_than_the_sky():
    assert shading.fill_trusted(np.array([1.5, 1.0, 0.6]), True)
    # street23_rec's (the sunlit ground per the proxy is in the shadow of unseen houses)
    assert not shading.fill_trusted(np.array([0.28, 0.20, 1.0]), True)
    assert not shading.fill_trusted(np.full(3, shading.DEFAULT_K), False)


def test_inpaint_shadows_remove(tmp_path):
    scene, sun, k, box = _lit_scene(tmp_path)
    path = tmp_path / "scene"
    before = tree_hash(path)
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--dilate", "1", "--shadows", "remove",
                "--out", out)
    assert p.returncode == 0, p.stderr
    assert tree_hash(path) == before
    res = Scene.load(out)
    changed = [v.id for v in res.views if v.mask("shadow_removed") is not None]
    assert changed
    for vid in changed:
        m = res.view(vid).mask("shadow_removed")
        a, b = scene.view(vid).image(), res.view(vid).image()
        gain = b[m].mean(-1) / np.maximum(a[m].mean(-1), 1e-6)
        # brightened where the box darkened: a little around it, much in its cast shadow
        assert gain.min() > 1.0 and np.percentile(gain, 95) > 1.5, (gain.min(),
                                                                  np.percentile(gain, 95))
        untouched = ~m & ~res.view(vid).mask("inpainted")
        np.testing.assert_allclose(b[untouched], a[untouched], atol=0.01)
    assert res.metadata["inpaint"]["shadow_views"] == len(changed)


#: the ground plane of _lit_scene, z = 0
GROUND = Plane(np.array([0.0, 0.0, 1.0]), 0.0, np.zeros((0, 3)), u=np.array([1.0, 0, 0]),
               v=np.array([0.0, 1, 0]), origin=np.zeros(3), is_ground=True)


def _seen(scene, vid, cleaned):
    """The cleaned-proxy point each pixel of view ``vid`` sees (H, W, 3), far where none."""
    cam = scene.view(vid).camera
    o, d = cam.rays()
    X = o + d.reshape(-1, 3) * cleaned.intersect(o, d.reshape(-1, 3)).t[:, None]
    return np.nan_to_num(X, posinf=1e9, neginf=-1e9).reshape(H, W, 3)


def _band(scene, vid, cleaned, contact):
    """Where view ``vid`` sees the ground within ``contact`` of the box (H, W) bool."""
    X = _seen(scene, vid, cleaned)
    gap = np.hypot(np.clip(X[..., 0], 0, 1) - X[..., 0], np.clip(X[..., 1], 0, 1) - X[..., 1])
    return (np.abs(X[..., 2]) < 1e-3) & (gap > 0) & (gap < contact)


def _contact_scene(tmp_path):
    """_lit_scene with a dark band 0.5 m wide around the box: the scene, its masks, the
    cleaned proxy and the removed box's footprint."""
    scene, _, _, _ = _lit_scene(tmp_path, contact=0.5)
    masks = layer_masks(scene, "remove")
    keep = kept_faces(scene, masks, RunContext(cache_dir=tmp_path / "cache"))
    cleaned, removed = submesh(scene.proxy, keep), submesh(scene.proxy, ~keep)
    return scene, masks, cleaned, shading.footprint(removed, GROUND, shading.CONTACT_HEIGHT_M)


def _contact(view, mask, cleaned, fp):
    return shading.contact_shadow(shading.ContactTask(
        view, mask, GROUND, cleaned, fp, shading.CONTACT_REACH_M, shading.CONTACT_NEAR_M))


def test_contact_shadow_finds_the_band_beside_the_box_and_no_other_shadow(tmp_path):
    scene, masks, cleaned, fp = _contact_scene(tmp_path)
    assert len(fp) and fp.min() > -0.01 and fp.max() < 1.01
    found = 0
    for view in scene.views:
        m = masks[view.id]
        dark = _contact(view, m, cleaned, fp)
        band = _band(scene, view.id, cleaned, 0.5) & ~m
        if dark is None:
            assert band.sum() < 20
            continue
        assert not (dark & m).any()
        # the band (a few pixels wide here), but for its edge pixels, which the 2-pixel
        # blur mixes with the lit box and ground beside it
        core = cv2.erode(band.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        assert dark[core].mean() > 0.75, dark[core].mean()
        # nothing else: not the box's or the wall's cast shadow, not the far ground
        near_band = cv2.dilate(band.astype(np.uint8), np.ones((7, 7), np.uint8)) > 0
        assert (dark & ~near_band).sum() <= 0.02 * dark.sum()
        found += int(core.sum())
    assert found > 60


def test_contact_shadow_takes_only_dark_ground_that_touches_the_target(tmp_path):
    """A stray removed vertex 3 m from the box, beside a dark patch of ground that does not
    touch the box's mask (lund's cleaning leaves such vertices along the street): the patch
    is not the box's shadow. Joined to the mask, it is taken."""
    from types import SimpleNamespace

    scene, masks, cleaned, fp = _contact_scene(tmp_path)
    view = scene.view("v1")
    X = _seen(scene, "v1", cleaned)
    patch = (np.hypot(X[..., 0] - 4.0, X[..., 1] + 1.0) < 0.6) & (np.abs(X[..., 2]) < 1e-3)
    assert patch.sum() > 20
    img = view.image().copy()
    img[patch] *= 0.02
    dark_view = SimpleNamespace(camera=view.camera, image=lambda: img)
    stray = np.concatenate([fp, [[4.0, -1.0]]])
    m = masks["v1"]
    alone = _contact(dark_view, m, cleaned, stray)
    assert alone is not None and alone[_band(scene, "v1", cleaned, 0.5)].any()
    assert not alone[patch].any()
    # a target that reaches the patch (a selection drawn over it): now it is taken
    rows, cols = np.nonzero(patch)
    joined = m.copy()
    joined[rows.min():rows.max() + 1, cols.min() - 2:cols.min() + 6] = True
    with_patch = _contact(dark_view, joined, cleaned, stray)
    assert with_patch[patch & ~joined].mean() > 0.75


def test_inpaint_shadows_contact_fills_the_band(tmp_path):
    _lit_scene(tmp_path, contact=0.5)
    path = tmp_path / "scene"
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--dilate", "1", "--shadows", "contact",
                "--out", out)
    assert p.returncode == 0, p.stderr
    res, scene = Scene.load(out), Scene.load(path)
    assert res.metadata["inpaint"]["contact_pixels"] > 100
    assert res.metadata["inpaint"]["cast_pixels"] == 0  # the cast rule is remove's
    cleaned = submesh(scene.proxy, kept_faces(scene, layer_masks(scene, "remove"),
                                              RunContext(cache_dir=tmp_path / "c")))
    for view in scene.views:
        band = _band(scene, view.id, cleaned, 0.5) & ~view.mask("remove")
        core = cv2.erode(band.astype(np.uint8), np.ones((3, 3), np.uint8)) > 0
        if core.sum() < 10:
            continue
        filled = res.view(view.id).mask("inpainted") & core
        assert filled.sum() > 0.75 * core.sum()
        # filled from the ground around it, several times brighter than the band was
        a, b = view.image()[filled].mean(), res.view(view.id).image()[filled].mean()
        assert b > 3 * a, (a, b)
    # and 'keep', chapter 3's behaviour, leaves the band as it is
    p = run_cli("-q", "chain", path, "inpaint", "--dilate", "1", "--shadows", "keep",
                "--out", tmp_path / "keep")
    assert p.returncode == 0, p.stderr
    assert Scene.load(tmp_path / "keep").metadata["inpaint"]["contact_pixels"] == 0


def test_shadows_auto_removes_where_the_scene_has_a_sun(tmp_path):
    """The default, 'auto': 'remove' (with the cast rule) on a scene with a sun; on one
    without, 'contact' (where 'remove' would refuse)."""
    _lit_scene(tmp_path)
    p = run_cli("-q", "chain", tmp_path / "scene", "inpaint", "--dilate", "1", "--out",
                tmp_path / "out")
    assert p.returncode == 0, p.stderr
    meta = Scene.load(tmp_path / "out").metadata["inpaint"]
    assert meta["shadows"] == "remove" and meta["shadow_views"] > 0
    room = tmp_path / "room"
    make_box_room(room, views=3, width=64, height=48)
    assert Scene.load(room).lighting.sun is None
    p = run_cli("-q", "chain", room, "inpaint", "--select-box", "1.5,-3.1,-0.1,2.7,-2.2,1.0",
                "--out", tmp_path / "room_out")
    assert p.returncode == 0, p.stderr
    meta = Scene.load(tmp_path / "room_out").metadata["inpaint"]
    assert meta["shadows"] == "contact" and meta["shadow_views"] == 0


def test_shadows_remove_needs_a_sun(tmp_path):
    path = tmp_path / "room"
    make_box_room(path, views=3, width=64, height=48)
    before = tree_hash(path)
    p = run_cli("chain", path, "inpaint", "--select-box", "1.5,-3.1,-0.1,2.7,-2.2,1.0",
                "--shadows", "remove", "--out", tmp_path / "out")
    assert p.returncode == 2
    assert "sun" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "out").exists()
    assert tree_hash(path) == before


@pytest.mark.parametrize("n", [16, 64])
def test_hemisphere_is_cosine_weighted(n):
    d = shading._hemisphere(n)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert (d[:, 2] > 0).all()
    # E[cos] under a cosine-weighted density is 2/3
    assert abs(d[:, 2].mean() - 2 / 3) < 0.03


def test_cast_shadow_finds_what_the_objects_proxy_misses(tmp_path):
    """_lit_scene's box casts its shadow in the images, but its proxy is the front half
    only (y < 0.5, what MVS makes of an object seen from one side): the proxy's own sun
    rays miss the shadow of the back half. The cast rule finds most of that, and nothing
    of the wall's shadow or of the far ground."""
    scene, sun, _, box = _lit_scene(tmp_path)
    bv, bf = box_mesh((0.0, 0.0, 0.0), (1.0, 0.5, 1.0))
    clean_faces = len(scene.proxy.faces) - len(box.faces)
    clean = Proxy(scene.proxy.vertices[:-len(box.vertices)], scene.proxy.faces[:clean_faces])
    half = Proxy(np.concatenate([clean.vertices, bv]),
                 np.concatenate([clean.faces, bf + len(clean.vertices)]))
    scene = scene.derive(tmp_path / "staging2")
    scene.set_proxy(half)
    scene.save(tmp_path / "half")
    scene = Scene.load(tmp_path / "half")
    masks = layer_masks(scene, "remove")
    keep = kept_faces(scene, masks, RunContext(cache_dir=tmp_path / "cache"))
    cleaned, removed = submesh(scene.proxy, keep), submesh(scene.proxy, ~keep)
    assert len(removed.faces) >= 8
    up = np.array([0.0, 0.0, 1.0])
    found_missed, n_missed = 0, 0
    for view in scene.views:
        m = masks[view.id]
        X = _seen(scene, view.id, cleaned)
        ground = (np.abs(X[..., 2]) < 1e-3) & ~m
        Xf = X.reshape(-1, 3)
        n = np.tile(up, (len(Xf), 1))
        by_box = ~shading.sun_visible(Xf, n, sun, box, 1e-3).reshape(H, W)
        by_proxy = ~shading.sun_visible(Xf, n, sun, removed, 1e-3).reshape(H, W)
        by_scene = ~shading.sun_visible(Xf, n, sun, cleaned, 1e-3).reshape(H, W)
        # away from the shadows' edges (the rule blurs the luminance by 1 px)
        core = cv2.erode((ground & by_box & ~by_proxy & ~by_scene).astype(np.uint8),
                         np.ones((3, 3), np.uint8)) > 0
        wall_shadow = ground & by_scene & ~by_box
        far = ground & (np.hypot(X[..., 0] - 0.5, X[..., 1] - 0.5) > 4) & ~by_scene
        got = shading.cast_shadow(shading.CastTask(
            view, m, GROUND, cleaned, removed.vertices, sun, shading.CAST_MARGIN_M,
            shading.CAST_HEIGHT_M, shading.CAST_RING_M, shading.CAST_CELL_M, shading.CONTACT_NEAR_M,
            1e-3))
        if got is None:
            assert core.sum() < 10
            continue
        assert not (got & m).any()
        assert not (got & wall_shadow).any() and not (got & far).any()
        # only the box's shadow (and the blurred edge beside it)
        near_box = cv2.dilate((ground & by_box).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
        assert (got & ~near_box).sum() <= 0.02 * got.sum()
        found_missed += int((got & core).sum())
        n_missed += int(core.sum())
    assert n_missed > 50
    assert found_missed > 0.75 * n_missed, (found_missed, n_missed)
