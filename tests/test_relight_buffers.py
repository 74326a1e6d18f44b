"""sun_relight geometry: sun frame and parsing, shadow masks, RGB shadow images (eq. 4.1),
illumination buffers, the proxy-shadows baseline and ``--source-sun auto``, on tiny analytic
scenes built here (flat-coloured or Lambertian ray-cast renders of boxes and quads)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mvframe import Camera, InputError, Proxy, RequirementError, RunContext, Scene, imageio
from mvframe_sun_relight import buffers as B
from mvframe_sun_relight import estimate as E
from mvframe_sun_relight import sun as S

UP = (0.0, 0.0, 1.0)


# -- tiny scene construction ------------------------------------------------------------------
def quad(lo, hi, z):
    """A horizontal square [lo, hi]^2 at height z: 4 vertices, 2 triangles."""
    v = np.array([[lo[0], lo[1], z], [hi[0], lo[1], z], [hi[0], hi[1], z], [lo[0], hi[1], z]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def vquad(p0, p1, p2, p3):
    """Any planar quad from its four corners."""
    return np.array([p0, p1, p2, p3], dtype=float), np.array([[0, 1, 2], [0, 2, 3]])


def box(lo, hi):
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1])
                  for x in (lo[0], hi[0])])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    f = [t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))]
    return v, np.array(f)


def merge(parts, confidence=None):
    """Proxy from parts, and the part index of each face (F,)."""
    verts, faces, part, off = [], [], [], 0
    for k, (v, f) in enumerate(parts):
        verts.append(v)
        faces.append(f + off)
        part += [k] * len(f)
        off += len(v)
    conf = None if confidence is None else np.concatenate(
        [np.full(len(v), c, dtype=np.float32) for (v, _), c in zip(parts, confidence,
                                                                    strict=True)])
    return Proxy(np.concatenate(verts), np.concatenate(faces), confidence=conf), np.array(part)


def flat_render(proxy, part, colors, cam):
    """Each pixel takes the flat colour of the part its centre ray hits (black: sky)."""
    o, d = cam.rays()
    hits = proxy.intersect(o, d.reshape(-1, 3))
    img = np.zeros((cam.height * cam.width, 3), dtype=np.float32)
    img[hits.hit] = np.asarray(colors, dtype=np.float32)[part[hits.face[hits.hit]]]
    return img.reshape(cam.height, cam.width, 3)


def make_scene(tmp: Path, proxy, cams, images, name="s", **kw) -> Scene:
    tmp.mkdir(parents=True, exist_ok=True)
    paths = []
    for c, img in zip(cams, images, strict=True):
        p = tmp / f"{c.id}.exr"
        imageio.write_image(p, img, "linear_exr")
        paths.append(p)
    s = Scene.new(tmp / f"{name}-stage", cams, paths, up=UP, metric_scale=1.0, **kw)
    s.set_proxy(proxy)
    return s


@pytest.fixture()
def ctx(tmp_path):
    c = RunContext(cache_dir=tmp_path / "cache")
    yield c
    c.close()


def ground_points(cam):
    """Analytic intersection of every pixel ray with z = 0: (H, W, 3), nan when missed."""
    o, d = cam.rays()
    t = -o[2] / d[..., 2]
    p = o + d * t[..., None]
    p[t <= 0] = np.nan
    return p


# -- sun frame and parsing ----------------------------------------------------------------------
def test_sun_frame_round_trip_and_synthetic_convention(tmp_path):
    from mvframe_datasets.synth.truth import sun_vector

    f = S.SunFrame.from_axes(UP)
    np.testing.assert_allclose(f.reference, [1, 0, 0])
    np.testing.assert_allclose(f.second, [0, 1, 0])
    for az, el in ((0, 45), (135, 30), (250.5, 12), (359, 89), (90, 5)):
        d = S.direction_from_az_el(f, az, el)
        np.testing.assert_allclose(d, sun_vector(az, el), atol=1e-12)  # the synth convention
        a2, e2 = S.az_el_from_direction(f, d)
        assert abs((a2 - az + 180) % 360 - 180) < 1e-9 and abs(e2 - el) < 1e-9
    # a tilted up and a metadata reference axis
    up = np.array([0.0, 1.0, 1.0]) / math.sqrt(2)
    g = S.SunFrame.from_axes(up, (0, 0, 1))
    d = S.direction_from_az_el(g, 0, 0)
    assert abs(d @ up) < 1e-12 and d @ np.array([0, 0, 1]) > 0
    np.testing.assert_allclose(S.direction_from_az_el(g, 77, 90), up, atol=1e-12)
    cam = Camera.look_at("a", (0, -5, 2), (0, 0, 0), UP, 16, 12)
    s = Scene.new(tmp_path / "st", [cam], [tmp_path / "a.png"], up=UP)
    assert np.allclose(S.sun_frame(s).reference, [1, 0, 0])
    s.metadata["sun_reference_axis"] = "+y"
    np.testing.assert_allclose(S.direction_from_az_el(s, 0, 0), [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(S.direction_from_az_el(s, 90, 0), [-1, 0, 0], atol=1e-12)
    s.metadata["sun_reference_axis"] = [0, 0, 5]
    with pytest.raises(InputError, match="parallel to up"):
        S.sun_frame(s)


def test_parse_az_el_and_errors():
    assert S.parse_az_el("135,30") == (135.0, 30.0)
    assert S.parse_az_el(" -90 , 90 ") == (270.0, 90.0)
    for bad, msg in (("135,-5", "sun below the horizon"), ("10,0", "sun below the horizon"),
                     ("10,95", "above 90"), ("10", "AZIMUTH,ELEVATION"),
                     ("a,b", "two numbers"), ("nan,10", "finite")):
        with pytest.raises(InputError, match=msg):
            S.parse_az_el(bad, "--sun")
    with pytest.raises(InputError, match="--source-sun"):
        S.parse_az_el("1,2,3", "--source-sun")
    with pytest.raises(InputError, match="sun below the horizon"):
        S.check_above_horizon((UP,), np.array([1.0, 0, -0.1]))
    np.testing.assert_allclose(S.sun_from_text((UP,), "90,30"),
                               [0, math.cos(math.radians(30)), 0.5], atol=1e-12)


def test_sun_from_caster_shadow_pair():
    d_true = S.direction_from_az_el((UP,), 200, 35)
    caster = np.array([1.0, 2.0, 3.0])
    shadow = caster - 4.2 * d_true
    d = S.sun_from_shadow_pair(caster, shadow, (UP,))
    np.testing.assert_allclose(d, d_true, atol=1e-12)
    c, s = S.parse_shadow_pair(f"1,2,3:{shadow[0]},{shadow[1]},{shadow[2]}")
    np.testing.assert_allclose(S.sun_from_shadow_pair(c, s, (UP,)), d_true, atol=1e-12)
    with pytest.raises(InputError, match="swap"):
        S.sun_from_shadow_pair(shadow, caster, (UP,))
    with pytest.raises(InputError, match="same point"):
        S.sun_from_shadow_pair(caster, caster, (UP,))
    for bad in ("1,2,3", "1,2:3,4,5", "1,2,x:3,4,5"):
        with pytest.raises(InputError, match="--source-from-shadow"):
            S.parse_shadow_pair(bad)


# -- shadow masks -----------------------------------------------------------------------------
BOX_LO, BOX_HI = (-1.0, -1.0, 2.0), (1.0, 1.0, 3.0)


def footprint(points, sun, grow):
    """Whether ground points (N, 3) lie in the analytic shadow of the box, its square grown
    by ``grow`` (negative: shrunk): exists z in [2, 3] with |p_xy + z / d_z d_xy| <= 1 + grow."""
    zs = np.linspace(BOX_LO[2], BOX_HI[2], 201)
    shift = zs[:, None] / sun[2] * sun[None, :2]  # (Z, 2)
    q = points[None, :, :2] + shift[:, None, :]
    return (np.abs(q).max(axis=2) <= 1.0 + grow).any(axis=0)


def test_shadow_mask_box_over_plane_and_removed_occluder(tmp_path, ctx):
    cam = Camera.look_at("v0", (0.0, -14.0, 10.0), (0.0, 1.0, 0.0), UP, 96, 72, 70.0)
    sun = S.direction_from_az_el((UP,), 30.0, 55.0)
    full, _ = merge([quad((-12, -12), (12, 12), 0.0), box(BOX_LO, BOX_HI)])
    plane, _ = merge([quad((-12, -12), (12, 12), 0.0)])
    img = np.full((72, 96, 3), 0.5, np.float32)
    s1 = make_scene(tmp_path / "a", full, [cam], [img])
    s2 = make_scene(tmp_path / "b", plane, [cam], [img])
    v = s1.views[0]
    lit = ctx.buffers().get(B.ShadowMaskBuffer, s1, v, {"sun": tuple(sun)}).data[..., 0]
    assert lit.shape == (72, 96) and set(np.unique(lit)) <= {0.0, 1.0}
    g = ctx.buffers().get(B.ViewGeometryBuffer, s1, v).data
    on_ground = (g[..., 8] > 0) & (np.abs(g[..., 2]) < 1e-4)
    gp = ground_points(cam)
    np.testing.assert_allclose(g[on_ground][:, :3], gp[on_ground], atol=1e-3)
    pts = gp[on_ground]
    inside = footprint(pts, sun, -0.1)
    outside = ~footprint(pts, sun, 0.1)
    assert inside.sum() > 30 and outside.sum() > 1000
    assert np.all(lit[on_ground][inside] == 0)
    assert np.all(lit[on_ground][outside] == 1)
    # box top faces the sun: lit; the box side facing away (-x, -y sides seen from -y):
    top = (g[..., 8] > 0) & (np.abs(g[..., 2] - 3.0) < 1e-4)
    assert top.sum() > 5 and np.all(lit[top] == 1)
    front = (g[..., 8] > 0) & (np.abs(g[..., 1] + 1.0) < 1e-4)  # the y = -1 face
    assert front.sum() > 5 and np.all(lit[front] == 0)  # attached shadow: n . sun < 0
    # the occluder removed: the same pixels are lit
    lit2 = ctx.buffers().get(B.ShadowMaskBuffer, s2, s2.views[0], {"sun": tuple(sun)}).data
    ys, xs = np.nonzero(on_ground)
    k = np.flatnonzero(inside)[0]
    assert lit[ys[k], xs[k]] == 0 and lit2[ys[k], xs[k], 0] == 1
    assert lit2.min() == 1.0
    # cached: a second get is a hit with the same data
    bc = ctx.buffers()
    again = bc.get(B.ShadowMaskBuffer, s1, v, {"sun": tuple(sun)}).data[..., 0]
    assert bc.hits == 1 and np.array_equal(again, lit)


# -- RGB shadow images --------------------------------------------------------------------------
def test_eq41_weights():
    sun = np.array([0.0, 0.0, 1.0])
    x_o = np.array([[0.0, 0.0, 2.0]] * 2)
    # same occlusion distance 0.5: camera above (towards the sun) vs camera to the side
    p = x_o + np.array([0.0, 0.0, 0.5])
    w_up = B.eq41_weights(x_o, np.array([0.0, 0.1, 10.0]), p, sun)
    w_side = B.eq41_weights(x_o, np.array([10.0, 0.0, 2.0]), p, sun)
    assert np.all(w_up > 10 * w_side)
    # unoccluded (p = x_o): 1 / eps whatever the direction
    np.testing.assert_allclose(B.eq41_weights(x_o, np.array([10.0, 0, 2]), x_o, sun), 1e5)
    # the closed form
    c = x_o[0] - np.array([10.0, 0, 2])
    c /= np.linalg.norm(c)
    np.testing.assert_allclose(w_side, 1 / (0.25 * (1 + c @ sun) ** 2 + 1e-5))


def test_rgb_shadow_two_views(tmp_path, ctx):
    """Reference view sees the caster's shadow on the ground; view A sees the caster (red)
    unoccluded; view B sees it through a green wall. The shadowed pixels take the caster's
    colour: B's weight is negligible."""
    sun = S.direction_from_az_el((UP,), 90.0, 60.0)  # towards +y, up
    ground = quad((-15, -15), (15, 15), 0.0)
    caster = quad((-1.0, -1.0), (1.0, 1.0), 2.0)
    wall = vquad((-6, 3, 0.5), (6, 3, 0.5), (6, 3, 9), (-6, 3, 9))  # plane y = 3, between B
    proxy, part = merge([ground, caster, wall], confidence=[0.8, 0.25, 1.0])
    colors = [(0.3, 0.3, 0.3), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    ref = Camera.look_at("ref", (0.0, -10.0, 9.0), (0.0, 1.0, 0.0), UP, 64, 48, 60.0)
    cam_a = Camera.look_at("a", (0.0, -4.0, 12.0), (0.0, 0.0, 2.0), UP, 64, 48, 50.0)
    cam_b = Camera.look_at("b", (0.0, 9.0, 7.0), (0.0, 0.0, 2.0), UP, 64, 48, 50.0)
    cams = [ref, cam_a, cam_b]
    imgs = [flat_render(proxy, part, colors, c) for c in cams]
    # B really sees the wall where the caster projects, A the caster
    uv_b, _ = cam_b.project(np.array([0.0, 0.0, 2.0]))
    assert imgs[2][int(uv_b[1]), int(uv_b[0]), 1] == 1.0
    uv_a, _ = cam_a.project(np.array([0.0, 0.0, 2.0]))
    assert imgs[1][int(uv_a[1]), int(uv_a[0]), 0] == 1.0
    s = make_scene(tmp_path / "rgb", proxy, cams, imgs)
    v = s.views[0]
    rgb = ctx.buffers().get(B.RGBShadowBuffer, s, v, {"sun": tuple(sun)}).data
    lit = ctx.buffers().get(B.ShadowMaskBuffer, s, v, {"sun": tuple(sun)}).data[..., 0]
    g = ctx.buffers().get(B.ViewGeometryBuffer, s, v).data
    assert rgb.shape == (48, 64, 5)
    on_ground = (np.abs(g[..., 2]) < 1e-4) & (g[..., 8] > 0)
    x_o = g[..., :3] + (2.0 / sun[2]) * sun  # where the shadow ray meets z = 2
    under = np.abs(x_o[..., :2]).max(axis=-1) < 0.95  # ... inside the caster quad
    cast = (lit == 0) & on_ground & under  # the caster's shadow (the wall casts one too)
    assert cast.sum() > 20
    wall_shadow = (lit == 0) & on_ground & ~under & (np.abs(x_o[..., :2]).max(axis=-1) > 1.05)
    assert wall_shadow.sum() > 20  # its caster is the wall, seen (green) by both views
    seen = rgb[wall_shadow][:, :3].sum(axis=1) > 0  # where some view has x_o in its image
    assert seen.sum() > 10
    np.testing.assert_allclose(rgb[wall_shadow][seen][:, :3].mean(0), [0, 1, 0], atol=0.02)
    np.testing.assert_allclose(rgb[cast][:, :3], [[1.0, 0.0, 0.0]] * int(cast.sum()),
                               atol=1e-3)
    assert np.all(rgb[lit == 1][:, :3] == 0)
    # distance ratio |x - x_o| / |C - x| with x_o = x + (2 / d_z) d
    x = g[cast][:, :3].astype(np.float64)
    want = (2.0 / sun[2]) / np.linalg.norm(x - ref.center, axis=1)
    np.testing.assert_allclose(rgb[cast][:, 3], want, rtol=1e-3)
    # confidence: the caster's (0.25) in cast shadow, the visible point's elsewhere
    np.testing.assert_allclose(rgb[cast][:, 4], 0.25, atol=1e-5)
    lit_ground = (lit == 1) & (np.abs(g[..., 2]) < 1e-4) & (g[..., 8] > 0)
    np.testing.assert_allclose(rgb[lit_ground][:, 4], 0.8, atol=1e-5)
    # the weights themselves: with A's image black, the green left is B's share
    # w_B / (w_A + w_B), which eq. 4.1 makes tiny (B sees x_o through the wall)
    images = {vv.id: im for vv, im in zip(s.views, imgs, strict=True)}
    images["a"] = np.zeros_like(imgs[1])
    share = B.rgb_shadow_image(s, v, sun, ctx, images=lambda vv: images[vv.id])[cast][:, 1]
    assert np.all(share > 0) and np.all(share < 1e-3)
    # two suns in one pass (each image decoded once) = one at a time; relight_inputs too
    sun2 = S.direction_from_az_el((UP,), 60.0, 45.0)
    both = B.rgb_shadow_images(s, v, [sun, sun2], ctx)
    np.testing.assert_array_equal(both[0], rgb)
    np.testing.assert_array_equal(both[1], B.rgb_shadow_image(s, v, sun2, ctx))
    ins = B.relight_inputs(s, v, sun2, sun, ctx)
    np.testing.assert_array_equal(ins["rgb_shadow_src"], both[1])
    np.testing.assert_array_equal(ins["rgb_shadow_tgt"], rgb)
    # several layers reprojected in one pass: colours stacked, then ratio and confidence
    stacked = B.rgb_shadow_image(
        s, v, sun, ctx, channels=6,
        images=lambda vv: np.concatenate([imgs[s.view_ids.index(vv.id)]] * 2, -1) * 0.5)
    assert stacked.shape == (48, 64, 8)
    # (cv2.remap, under geometry.bilinear_sample, quantises its weights to 1/32 on some
    # channel counts: hence the tolerance)
    np.testing.assert_allclose(stacked[..., 0:3], rgb[..., 0:3] * 0.5, atol=5e-3)
    np.testing.assert_allclose(stacked[..., 3:6], rgb[..., 0:3] * 0.5, atol=5e-3)
    np.testing.assert_array_equal(stacked[..., 6:], rgb[..., 3:])


# -- illumination buffers -------------------------------------------------------------------
def test_illumination_buffers_on_a_plane(tmp_path, ctx):
    cam = Camera.look_at("v", (1.0, -6.0, 4.0), (0.0, 0.0, 0.0), UP, 40, 30, 60.0)
    proxy, _ = merge([quad((-3, -3), (3, 3), 0.0)])
    s = make_scene(tmp_path / "ill", proxy, [cam], [np.full((30, 40, 3), 0.2, np.float32)])
    src = S.direction_from_az_el(s, 250.0, 40.0)
    tgt = S.direction_from_az_el(s, 100.0, 20.0)
    out = B.relight_inputs(s, s.views[0], src, tgt, ctx)
    ill = out["illumination"]
    assert ill.shape == (30, 40, len(B.ILLUMINATION_CHANNELS)) == (30, 40, 13)
    ch = {n: ill[..., i] for i, n in enumerate(B.ILLUMINATION_CHANNELS)}
    valid = out["valid"] > 0
    assert valid.sum() > 100 and (~valid).sum() > 20
    R = cam.R
    np.testing.assert_allclose(ch["elevation_src"], 40 / 90, atol=1e-6)
    np.testing.assert_allclose(ch["elevation_tgt"], 20 / 90, atol=1e-6)
    np.testing.assert_allclose(ill[..., 2:5][valid], np.broadcast_to(R @ src, (valid.sum(), 3)),
                               atol=1e-6)
    np.testing.assert_allclose(ill[..., 5:8][0, 0], R @ tgt, atol=1e-6)
    n_cam = R @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(ill[..., 8:11][valid], np.broadcast_to(n_cam, (valid.sum(), 3)),
                               atol=1e-6)
    assert np.all(ill[..., 8:][~valid] == 0)
    # reflection by hand for one pixel: v . (l - 2 (l . n) n), l = -sun
    j, i = np.argwhere(valid)[len(np.argwhere(valid)) // 2]
    _, d = cam.rays(np.array([[i + 0.5, j + 0.5]]))
    vdir, n = d[0], np.array([0.0, 0.0, 1.0])
    for name, sun in (("reflection_src", src), ("reflection_tgt", tgt)):
        l_in = -sun
        want = vdir @ (l_in - 2 * (l_in @ n) * n)
        assert abs(ch[name][j, i] - want) < 1e-5
    # shapes of everything the network gets, and the grey-shadow ablation
    assert out["image"].shape == (30, 40, 3)
    for k in ("shadow_src", "shadow_tgt"):
        assert out[k].shape == (30, 40)
    for k in ("rgb_shadow_src", "rgb_shadow_tgt"):
        assert out[k].shape == (30, 40, 5)
    # everything came through the cache: a second call computes nothing
    stored = sorted(ctx.cache_dir.rglob("*.npy"))
    assert len(stored) == 6  # geometry, 2 masks, 2 RGB shadow images, illumination
    again = B.relight_inputs(s, s.views[0], src, tgt, ctx)
    assert all(np.array_equal(again[k], out[k]) for k in out)
    assert sorted(ctx.cache_dir.rglob("*.npy")) == stored
    grey = B.relight_inputs(s, s.views[0], src, tgt, ctx, grey_shadows=True)
    np.testing.assert_array_equal(grey["rgb_shadow_tgt"],
                                  np.repeat(grey["shadow_tgt"][..., None], 5, axis=-1))
    with pytest.raises(InputError, match="sun below the horizon"):
        B.relight_inputs(s, s.views[0], src, -tgt, ctx)
    bare = Scene.new(tmp_path / "bare", [cam], [tmp_path / "ill" / "v.exr"], up=UP)
    with pytest.raises(RequirementError, match="proxy"):
        B.relight_inputs(bare, bare.views[0], src, tgt, ctx)


def test_apply_proxy_shadows():
    rng = np.random.default_rng(0)
    albedo = rng.uniform(0.3, 0.6, (20, 30, 3)).astype(np.float32)
    src = np.ones((20, 30), np.float32)
    src[:, :10] = 0
    tgt = np.ones((20, 30), np.float32)
    tgt[:, 20:] = 0
    sky, sunlight = 0.25, 0.75  # ratio 4
    img = albedo * (sky + sunlight * src)[..., None]
    assert abs(B.lit_shadow_ratio(img, src) - 4.0) < 0.5
    out = B.apply_proxy_shadows(img, src, tgt, ratio=4.0)
    np.testing.assert_allclose(out, albedo * (sky + sunlight * tgt)[..., None], rtol=1e-5)
    assert B.lit_shadow_ratio(img, np.ones_like(src)) == B.DEFAULT_LIT_SHADOW_RATIO


# -- --source-sun auto ----------------------------------------------------------------------
def lambert_render(proxy, albedo_of, cam, sun, sky=0.3, sunlight=1.0, offset=1e-3):
    """albedo * (sky + sunlight * V * max(0, n . sun)) by ray casting, V by shadow rays."""
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = proxy.intersect(o, d)
    hit = hits.hit
    p = o + d * np.where(hit, hits.t, 0)[:, None]
    n = hits.normal
    lit = B.cast_shadows(proxy, p, n, hit, sun, offset)
    cos = np.clip(n @ sun, 0, None)
    a = albedo_of(p)
    img = a * (sky + sunlight * (lit & hit) * cos)[:, None]
    img[~hit] = (0.4, 0.5, 0.8)
    return img.reshape(cam.height, cam.width, 3).astype(np.float32)


def test_auto_source_sun_recovers_known_sun(tmp_path, ctx):
    rng = np.random.default_rng(3)
    parts = [quad((-14, -14), (14, 14), 0.0)]
    for cx, cy, hgt in ((-5, 2, 3.0), (0, 4, 5.0), (5, 1, 2.0), (-2, -3, 1.5), (4, -4, 4.0)):
        parts.append(box((cx - 1, cy - 1, 0.0), (cx + 1, cy + 1, hgt)))
    parts.append(quad((-3, -1), (1, 1), 3.2))  # a floating slab
    proxy, _ = merge(parts)

    def albedo(p):  # per-cell albedo: a checker of random greys, so dark is not shadow
        cell = np.floor(p[:, :2] / 1.7).astype(int)
        k = (cell[:, 0] * 7919 + cell[:, 1] * 104729) % 97
        a = 0.35 + 0.35 * (k / 96.0)
        return np.stack([a, a * 0.95, a * 0.9], axis=1) * (0.9 + 0.2 * rng.random((len(p), 1)))

    sun_true = S.direction_from_az_el((UP,), 215.0, 38.0)
    cams = [Camera.look_at(f"v{k}", (16 * math.cos(a), 16 * math.sin(a), 9.0), (0, 0, 1), UP,
                           96, 72, 65.0)
            for k, a in enumerate(np.radians([200, 250, 300, 340]))]
    imgs = [lambert_render(proxy, albedo, c, sun_true) for c in cams]
    s = make_scene(tmp_path / "auto", proxy, cams, imgs)
    # the log-luminance cue: the shadow detector is trained on rendered streets, not on
    # this analytic scene (its cue is tested in test_relight_detector.py)
    est = E.estimate_source_sun(s, ctx, width=96, cue="luminance")
    err = S.angle_between_deg(est.direction, sun_true)
    assert err < 10.0, (err, est)
    assert est.seconds < 20 and est.evaluations > 50
    assert len(est.views) == 4


def test_bench_reads_the_true_shadow_masks(tmp_path):
    """`bench relight`'s mask_l1 keys compare with gt/shadow/SUN/VIEW.png (1 lit); a scene
    without them gives None (the keys are then left out)."""
    from mvframe_sun_relight.bench import _true_mask

    m = np.zeros((6, 8), bool)
    m[:, 3:] = True
    (tmp_path / "gt" / "shadow" / "sun_01").mkdir(parents=True)
    imageio.write_mask(tmp_path / "gt" / "shadow" / "sun_01" / "v000.png", m)
    got = _true_mask(tmp_path, "sun_01", "v000")
    assert got.dtype == np.float32 and np.array_equal(got, m.astype(np.float32))
    assert _true_mask(tmp_path, "sun_02", "v000") is None


def test_orientation_segments_split_surfaces_and_drop_noise():
    """`--source-sun auto` high-passes within surface orientations: a ground and a wall
    with noisy normals get one label each, pixels between them (45 degrees) none."""
    rng = np.random.default_rng(0)
    rows, cols = 20, 30
    n = np.zeros((rows, cols, 3))
    n[:, :15] = (0, 0, 1)  # ground
    n[:, 15:] = (1, 0, 0)  # wall
    n += rng.normal(0, 0.05, n.shape)  # a few degrees of MVS noise
    n[5, 5] = n[6, 20] = (1, 0, 1)  # 45 degrees from both
    valid = np.ones((rows, cols), bool)
    valid[0, 0] = False
    seg = E.orientation_segments(n, valid, k=6, max_angle=25.0)
    assert seg[0, 0] == -1 and seg[5, 5] == -1 and seg[6, 20] == -1
    ground = seg[:, :15][valid[:, :15] & (seg[:, :15] >= 0)]
    wall = seg[:, 15:][seg[:, 15:] >= 0]
    assert len(np.unique(ground)) == 1 and len(np.unique(wall)) == 1
    assert ground[0] != wall[0]
    assert (seg >= 0).sum() == rows * cols - 3
    # the high-pass of a per-surface constant (an albedo or Lambertian step at the wall's
    # foot) is zero within orientations, not across them
    step = np.where(np.arange(cols) < 15, 1.0, 0.2)[None, :].repeat(rows, 0)
    assert np.abs(E._highpass(step, seg, 4.0)).max() < 1e-5
    one = np.where(valid, 0, -1)
    assert np.abs(E._highpass(step, one, 4.0)).max() > 0.1
