"""The inpaint editor end to end on a tiny generated scene (a room with a red box)."""

import numpy as np
import pytest
from inpaint_fixture import BOX, make_box_room

from conftest import run_cli, tree_hash
from mvframe import RunContext, Scene, imageio, metrics
from mvframe_inpaint_planes import selection
from mvframe_inpaint_planes.editor import OVERLAYS


@pytest.fixture(scope="module")
def box_room(tmp_path_factory):
    d = tmp_path_factory.mktemp("boxroom")
    scene, truth, masks = make_box_room(d / "scene", views=6, width=128, height=96)
    return d / "scene", truth, masks


def box_arg(margin=0.05):
    lo = np.array(BOX[0]) - margin
    hi = np.array(BOX[1]) + margin
    return ",".join(f"{x:.3f}" for x in (*lo, *hi))


def _removal_gains(src, res, truth, masks) -> list[float]:
    """Per view with a box of at least 50 pixels: asserts the red box is gone from the
    result (97 % of the removed pixels not red) and returns input L1 / result L1 against
    the truth in the removed region."""
    gains = []
    for v in src.views:
        m = masks[v.id]
        if m.sum() < 50:
            continue
        gains.append(metrics.l1(v.image(), truth[v.id], m)
                     / metrics.l1(res.view(v.id).image(), truth[v.id], m))
        img = imageio.tonemap(res.view(v.id).image())[m]
        assert (img[:, 0] - img[:, 1] < 0.3).mean() > 0.97
    return gains


def test_inpaint_removes_the_box(box_room, tmp_path):
    path, truth, masks = box_room
    before = tree_hash(path)
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--select-box", box_arg(), "--dilate", "2",
                "--out", out)
    assert p.returncode == 0, p.stderr
    assert tree_hash(path) == before
    src, res = Scene.load(path), Scene.load(out)
    assert [h.editor for h in res.history] == ["inpaint"]
    gains, rep_l1 = [], []
    for v in src.views:
        m = masks[v.id]
        if m.sum() < 50:
            continue
        e0 = metrics.l1(v.image(), truth[v.id], m)
        e1 = metrics.l1(res.view(v.id).image(), truth[v.id], m)
        gains.append(e0 / e1)
        img = imageio.tonemap(res.view(v.id).image())[m]
        assert (img[:, 0] - img[:, 1] < 0.3).mean() > 0.97  # the red box is gone
        filled = res.view(v.id).mask("inpainted")
        assert filled[m].mean() > 0.97
        syn = res.view(v.id).mask("inpainted_synthesised")
        rep = res.view(v.id).mask("inpainted_reprojected")
        assert not (syn & rep).any() and np.array_equal(syn | rep, filled)
        # the overlay (Fig. 3.12, row 3): reprojected magenta, synthesised blue
        shown = imageio.tonemap(imageio.read_image(res.files[OVERLAYS] / f"{v.id}.jpg"))
        plain = imageio.tonemap(res.view(v.id).image())
        lift = shown - plain
        if rep.sum() > 20:
            assert lift[rep][:, [0, 2]].mean() > 0.1 and lift[rep][:, 1].mean() < -0.1
        if syn.sum() > 20:
            assert lift[syn][:, 2].mean() > 0.1 and lift[syn][:, :2].mean() < -0.1
        away = ~selection.dilate(filled, 8)  # (JPEG rings near the tint's edges)
        assert np.abs(shown[away] - plain[away]).mean() < 0.02
        # pixels whose wall point another view sees are that view's colour (3.4.4): the
        # truth up to resampling
        if (rep & m).sum() > 20:
            rep_l1.append(metrics.l1(res.view(v.id).image(), truth[v.id], rep & m))
        # outside the selection the image is untouched (up to 16-bit rounding)
        far = ~filled
        np.testing.assert_allclose(res.view(v.id).image()[far], v.image()[far], atol=2e-3)
    assert gains and min(gains) > 2.0  # measured 3-4x lower L1 in the removed region
    assert len(rep_l1) >= 3 and max(rep_l1) < 0.05, rep_l1
    # the inpainted proxy no longer contains the box: its depth there is the wall's
    ctx = RunContext(cache_dir=tmp_path / "c")
    del ctx
    cam = src.views[2].camera
    d_res = res.proxy.render_depth(cam)
    d_src = src.proxy.render_depth(cam)
    m = masks[src.views[2].id]
    assert np.median(d_res[m] - d_src[m]) > 0.3


def test_no_overlays(box_room, tmp_path):
    path, _, _ = box_room
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--select-box", box_arg(), "--no-overlays",
                "--out", out)
    assert p.returncode == 0, p.stderr
    res = Scene.load(out)
    assert OVERLAYS not in res.files and not (out / OVERLAYS).exists()
    assert any(v.mask("inpainted").any() for v in res.views)


def test_the_runs_seed_is_the_editors_default(box_room, tmp_path):
    # `mvframe --seed N chain ... inpaint` drew with seed 0 whatever N: the editor had a
    # seed of its own, default 0; it now defaults to the run's
    path, _, _ = box_room
    runs = {}
    for name, before, after in (("run", ["--seed", "3"], []), ("editor", [], ["--seed", "3"]),
                                ("zero", [], [])):
        out = tmp_path / name
        p = run_cli("-q", *before, "chain", path, "inpaint", "--select-box", box_arg(),
                    *after, "--no-overlays", "--out", out)
        assert p.returncode == 0, p.stderr
        runs[name] = Scene.load(out)
    seeds = {k: r.metadata["inpaint"]["seed"] for k, r in runs.items()}
    assert seeds == {"run": 3, "editor": 3, "zero": 0}
    # the plane stage drawn four times (the default --plane-draws), each draw scored
    scores = runs["run"].metadata["inpaint"]["plane_draw_scores"]
    assert len(scores) == 4 and all(0 < x < 1 for x in scores)
    same = [np.array_equal(runs["run"].view(v.id).image(), runs["editor"].view(v.id).image())
            for v in runs["run"].views]
    other = [np.array_equal(runs["run"].view(v.id).image(), runs["zero"].view(v.id).image())
             for v in runs["run"].views]
    assert all(same) and not all(other)


def test_selection_covering_nothing(box_room, tmp_path):
    path, _, _ = box_room
    out = tmp_path / "o"
    p = run_cli("chain", path, "inpaint", "--select-box", "10,10,10,11,11,11", "--out", out)
    assert p.returncode == 2 and "covers no pixel" in p.stderr and not out.exists()
    assert "Traceback" not in p.stderr


def test_no_proxy(box_room, tmp_path):
    import json
    import shutil

    path, _, _ = box_room
    s = tmp_path / "s"
    shutil.copytree(path, s)
    data = json.loads((s / "scene.json").read_text())
    data["proxy"] = None
    (s / "scene.json").write_text(json.dumps(data))
    p = run_cli("chain", s, "inpaint", "--select-box", box_arg(), "--out", tmp_path / "o")
    assert p.returncode == 2 and "mvframe reconstruct" in p.stderr
    assert not (tmp_path / "o").exists()


def test_bad_options(box_room, tmp_path):
    path, _, _ = box_room
    p = run_cli("chain", path, "inpaint", "--out", tmp_path / "o")
    assert p.returncode == 2 and "nothing selected" in p.stderr
    p = run_cli("chain", path, "inpaint", "--select-box", "1,2,3", "--out", tmp_path / "o")
    assert p.returncode == 2 and "--select-box" in p.stderr
    # a box around the cameras (it counts as solid: every pixel of theirs would be selected)
    p = run_cli("chain", path, "inpaint", "--select-box", "-5,-5,0,5,5,3", "--out",
                tmp_path / "o")
    assert p.returncode == 2 and "contains the camera of view 'v000' and 5 more" in p.stderr
    assert "Traceback" not in p.stderr and not (tmp_path / "o").exists()
    p = run_cli("chain", path, "inpaint", "--mask-view", "v000", "--out", tmp_path / "o")
    assert p.returncode == 2 and "--mask and --mask-view go together" in p.stderr


def test_box_selects_an_object_the_proxy_lacks(box_room, tmp_path):
    """--select-box with the box seen as a solid through the proxy: on the proxy with the
    red box in it and on the room alone (the reconstruction missed the object, as MVS
    misses a car's specular paint), the box's pixels are selected in every view, and
    little else (the box's 5 cm margin)."""
    from inpaint_fixture import room_proxy

    from mvframe_inpaint_planes.selection import _proxy_points, box_masks

    path, _, masks = box_room
    box = tuple(float(x) for x in box_arg().split(","))
    ctx = RunContext(cache_dir=tmp_path / "cache")
    scene = Scene.load(path)
    bare = ctx.derive(scene, "bare")
    bare.set_proxy(room_proxy())
    for s in (scene, bare):
        sel = box_masks(s, box, ctx)
        for vid, m in masks.items():
            if m.sum() < 50:
                continue
            assert sel[vid][m].mean() > 0.97, (vid, sel[vid][m].mean())
            assert (sel[vid] & ~m).sum() < 0.5 * m.sum(), (vid, (sel[vid] & ~m).sum())
    # a box clear of the wall and the floor behind the object: the room alone has no
    # surface in it, so a selection of the proxy inside the box finds nothing, while the
    # solid box still covers the object (but for the sliver below z = 5 cm)
    clear = (1.55, -2.95, 0.05, 2.65, -2.25, 0.95)
    sel = box_masks(bare, clear, ctx)
    for v in bare.views:
        m = masks[v.id]
        if m.sum() < 50:
            continue
        with np.errstate(invalid="ignore"):
            X = _proxy_points(bare, v, ctx)
            inside = np.all((X >= clear[:3]) & (X <= clear[3:]), axis=-1)
        assert not inside.any()
        assert sel[v.id][m].mean() > 0.9, (v.id, sel[v.id][m].mean())


def test_mask_drawn_in_one_view(box_room, tmp_path):
    path, _, masks = box_room
    mfile = tmp_path / "m.png"
    imageio.write_mask(mfile, masks["v002"])
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--mask-view", "v002", "--mask", mfile,
                "--out", out)
    assert p.returncode == 0, p.stderr
    res = Scene.load(out)
    assert res.view("v002").mask("inpainted")[masks["v002"]].all()
    for vid, m in masks.items():  # lifted to 3D and reprojected into the other views
        if m.sum() > 50:
            # the box's sides hidden in v002 are not selected elsewhere (measured 0.84-1.0)
            assert res.view(vid).mask("inpainted")[m].mean() > 0.75


def test_inpaint_views_through_worker_processes(box_room, tmp_path):
    """The per-view stages (plane labels, write-back) go through the run's executor: with
    the views spread over two spawned worker processes the result is the same, image for
    image and mask for mask, as with every view in this process."""
    path, _, _ = box_room
    outs = {}
    for executor in ("serial", "processes"):
        out = tmp_path / executor
        p = run_cli("-q", "--threads", "2", "--executor", executor, "chain", path, "inpaint",
                    "--select-box", box_arg(), "--dilate", "2", "--out", out)
        assert p.returncode == 0, p.stderr
        outs[executor] = Scene.load(out)
    a, b = outs["serial"], outs["processes"]
    for v in a.views:
        assert np.array_equal(v.image(), b.view(v.id).image()), v.id
        for layer in ("inpainted", "inpainted_synthesised"):
            ma, mb = v.mask(layer), b.view(v.id).mask(layer)
            assert (ma is None and mb is None) or np.array_equal(ma, mb), (v.id, layer)
    assert a.metadata["inpaint"]["plane_pixels"] == b.metadata["inpaint"]["plane_pixels"] > 0


def test_lifted_mask_tolerance_is_metric(box_room, tmp_path):
    """The lifted mask's tolerance is in metres (10 cm, or 1.5 pixel spacings), not a
    share of the scene's extent: a far stray triangle in the proxy (an outlier of the
    fusion, which made lund's extent 32 units) does not change what is selected, and the
    selection stays on the box: the faces v002 sees, 58-64 % of the box in the other
    views, and at most 21 pixels beside it (a share of the extent, 1 %, grew to 1.75 m
    with the stray and took 5 to 14 times the box's area of wall and floor around it)."""
    from mvframe import Proxy
    from mvframe_inpaint_planes.selection import lifted_masks

    path, _, masks = box_room
    ctx = RunContext(cache_dir=tmp_path / "cache")
    scene = Scene.load(path)
    far = ctx.derive(scene, "far")
    p = scene.proxy
    stray = np.array([[150.0, 80.0, 0.0], [150.1, 80.0, 0.0], [150.0, 80.1, 0.0]])
    far.set_proxy(Proxy(np.concatenate([p.vertices, stray]),
                        np.concatenate([p.faces, [[len(p.vertices) + i for i in range(3)]]])))
    assert far.extent() > 15 * scene.extent()
    near_sel = lifted_masks(scene, "v002", masks["v002"], ctx)
    far_sel = lifted_masks(far, "v002", masks["v002"], ctx)
    for vid, m in masks.items():
        assert (near_sel[vid] == far_sel[vid]).all(), vid
        if m.sum() > 50 and vid != "v002":
            assert far_sel[vid][m].mean() > 0.5, (vid, far_sel[vid][m].mean())
            assert (far_sel[vid] & ~m).sum() < 0.1 * m.sum(), (vid, (far_sel[vid] & ~m).sum())


def test_select_mesh(box_room, tmp_path):
    """--select-mesh: the proxy surface inside or within 10 cm of a closed mesh (here the
    box, 2 cm larger than the object) is selected in every view, and nothing farther; a mesh
    file that cannot be read is refused with status 2, nothing written."""
    import trimesh

    from mvframe.core.example import box_mesh
    from mvframe_inpaint_planes.selection import _proxy_points

    path, _, masks = box_room
    mesh = tmp_path / "box.ply"
    v, f = box_mesh(np.array(BOX[0]) - 0.02, np.array(BOX[1]) + 0.02)
    trimesh.Trimesh(v, f, process=False).export(mesh)
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--select-mesh", mesh, "--dilate", "0",
                "--out", out)
    assert p.returncode == 0, p.stderr
    res, src = Scene.load(out), Scene.load(path)
    ctx = RunContext(cache_dir=tmp_path / "cache")
    lo, hi = np.array(BOX[0]) - 0.02 - 0.101, np.array(BOX[1]) + 0.02 + 0.101
    for vid, m in masks.items():
        sel = res.view(vid).mask("inpainted")
        if sel is None:  # nothing removed in this view
            assert not m.any(), vid
            continue
        if m.sum() > 50:
            assert sel[m].mean() > 0.95, (vid, sel[m].mean())
        # and nothing farther than the tolerance from the mesh: wall and floor in a rim
        X = _proxy_points(src, src.view(vid), ctx)[sel]
        assert np.all((X >= lo) & (X <= hi)), vid
    bad = tmp_path / "bad.ply"
    bad.write_text("not a mesh")
    p = run_cli("chain", path, "inpaint", "--select-mesh", bad, "--out", tmp_path / "o2")
    assert p.returncode == 2 and "--select-mesh" in p.stderr and "Traceback" not in p.stderr
    assert not (tmp_path / "o2").exists()


def test_inpaint_in_camera_clusters(box_room, tmp_path):
    """--cluster-size 3 splits the 6 views into 2 clusters (3.5): each is inpainted after
    the other (the second reuses the first's rectified results), the box is still gone in
    every view and the error in the removed region still drops; with the resolution
    cascade of 3.4.1.2 (--levels 2) on."""
    path, truth, masks = box_room
    out = tmp_path / "out"
    p = run_cli("-q", "chain", path, "inpaint", "--select-box", box_arg(), "--dilate", "2",
                "--cluster-size", "3", "--levels", "2", "--out", out)
    assert p.returncode == 0, p.stderr
    src, res = Scene.load(path), Scene.load(out)
    assert res.metadata["inpaint"]["clusters"] == 2
    gains = _removal_gains(src, res, truth, masks)
    assert len(gains) >= 4 and min(gains) > 2.0, gains


def test_write_back_tasks_carry_only_what_lends_pixels(box_room, tmp_path, monkeypatch):
    """In two camera clusters the write-back's tasks carry the rectified results and the
    source views that can lend the view a pixel, not every finished group and every view
    of the cluster; its output is the same as from the whole lists, bit for bit, and a
    task pickles (for a process or a Ray worker) without the images decoded here."""
    import pickle

    from mvframe_inpaint_planes import editor as ed

    tasks = []
    real = ed._write_back_task

    def spy(vid, vd, planes, results, sources, consensus, exposure):
        t = real(vid, vd, planes, results, sources, consensus, exposure)
        tasks.append((t, ed._WriteBack(vid, vd, planes, list(results), dict(sources),
                                       consensus, exposure)))
        return t

    monkeypatch.setattr(ed, "_write_back_task", spy)
    path, _, _ = box_room
    src = Scene.load(path)
    ctx = RunContext(cache_dir=tmp_path / "c", workdir=tmp_path / "w")
    lo, hi = np.array(BOX[0]) - 0.05, np.array(BOX[1]) + 0.05
    res = ed.Inpaint().apply(src, ed.InpaintParams(select_box=(*lo, *hi), dilate=2,
                                                   cluster_size=3), ctx)
    assert res.metadata["inpaint"]["clusters"] == 2 and len(tasks) >= 4
    assert sum(len(t.results) for t, _ in tasks) < sum(len(f.results) for _, f in tasks)
    for t, whole in tasks:
        assert set(t.sources) <= set(whole.sources) and t.vid in t.sources
        a, b = ed._write_back(t), ed._write_back(whole)
        assert np.array_equal(a.image, b.image) and np.array_equal(a.filled, b.filled)
        assert np.array_equal(a.synthesised, b.synthesised) and a.counts == b.counts
        assert len(pickle.dumps(t)) <= len(pickle.dumps(whole))
        # the images decoded here stay here: the worker decodes its own from the files
        t.view.srgb()
        back = pickle.loads(pickle.dumps(t))
        assert back.view._srgb is None and all(s.image._vd is None
                                               for s in back.sources.values())
        assert np.array_equal(back.view.srgb(), t.view.srgb())
        for k, s in back.sources.items():
            assert np.array_equal(s.image(), t.sources[k].image())


def test_texture_runs_each_level_from_its_own_pyramid(box_room, tmp_path, monkeypatch):
    """--texture: no cascade level starts from the coarser level's fill (each runs its own
    PatchMatch pyramid); the box is still removed and the error still drops."""
    from mvframe_inpaint_planes import patchmatch, rectified

    inits = []
    real = patchmatch.inpaint

    def spy(*a, **k):
        inits.append(k.get("init") is not None)
        return real(*a, **k)

    monkeypatch.setattr(rectified.patchmatch, "inpaint", spy)
    path, truth, masks = box_room
    src = Scene.load(path)
    from mvframe_inpaint_planes.editor import Inpaint, InpaintParams

    ctx = RunContext(cache_dir=tmp_path / "c", workdir=tmp_path / "w")
    lo, hi = np.array(BOX[0]) - 0.05, np.array(BOX[1]) + 0.05
    for texture in (False, True):
        inits.clear()
        res = Inpaint().apply(src, InpaintParams(select_box=(*lo, *hi), dilate=2,
                                                 texture=texture), ctx)
        assert inits and any(inits) != texture  # the cascade starts levels from the coarser
        gains = _removal_gains(src, res, truth, masks)
        assert min(gains) > 2.0, (texture, gains)


def test_write_back_blend_pulls_the_fill_to_its_surroundings():
    """The write-back's Poisson blend (3.4.4) with the fill extended past the region: a fill
    0.3 brighter than its surroundings keeps its texture but takes their level (with the
    composite itself as guidance the blend gave the composite back unchanged)."""
    from mvframe_inpaint_planes import poisson
    from mvframe_inpaint_planes.editor import _extend

    rng = np.random.default_rng(0)
    image = np.full((60, 80, 3), 0.2, np.float32)
    region = np.zeros((60, 80), bool)
    region[20:40, 25:55] = True
    texture = 0.05 * rng.standard_normal((60, 80, 1)).astype(np.float32)
    composite = image.copy()
    composite[region] = (0.5 + texture)[region]
    stale = poisson.blend_into(image, composite, region)
    assert np.abs(stale[region] - composite[region]).max() < 1e-4  # the old no-op
    out = poisson.blend_into(image, _extend(composite, region), region)
    assert abs(float(out[region].mean()) - 0.2) < 0.03
    # the texture (the fill's gradients) is kept
    inner = region & np.roll(region, 1, 1)
    d_out = (out - np.roll(out, 1, 1))[inner]
    d_fill = (composite - np.roll(composite, 1, 1))[inner]
    assert np.corrcoef(d_out[:, 0], d_fill[:, 0])[0, 1] > 0.9


def test_write_back_reads_the_views_own_group_first():
    """Two groups of the same plane cover a view's target: another view's, listed first,
    and the view's own. The write-back reads the view's own group (before, the first in
    the list: on lund another group's coarse grid blurred a whole stretch of road)."""
    from mvframe import Camera
    from mvframe_inpaint_planes.editor import _write_back, _WriteBack
    from mvframe_inpaint_planes.extents import ViewData
    from mvframe_inpaint_planes.planes import Plane
    from mvframe_inpaint_planes.rectified import GroupResult, Level
    from mvframe_inpaint_planes.rectify import RectifiedGrid
    from mvframe_inpaint_planes.reproject import Source

    ground = Plane(np.array([0.0, 0.0, 1.0]), 0.0, np.zeros((0, 3)), u=np.array([1.0, 0, 0]),
                   v=np.array([0.0, 1, 0]), origin=np.zeros(3), is_ground=True)
    cam = Camera.look_at("v0", (0.0, 0.0, 5.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 64, 48,
                         60.0)

    def group(pixel, along, views):
        g = RectifiedGrid(ground, np.array([-5.0, -5.0]), pixel, int(10 / pixel),
                          int(10 / pixel))
        xy = (np.indices((g.height, g.width))[::-1].transpose(1, 2, 0) + 0.5) * pixel - 5
        img = np.repeat((0.5 + 0.3 * np.sin(2 * np.pi * xy[..., along]))[..., None], 3, 2)
        ones = np.ones((g.height, g.width), bool)
        lv = Level(g, img.astype(np.float32), ones, ~ones,
                   np.ones((g.height, g.width), np.float32))
        return GroupResult(0, [lv], np.array([-5.0, -5, 5, 5]), frozenset(views))

    target = np.zeros((48, 64), bool)
    target[14:34, 22:42] = True
    vd = ViewData(cam, np.zeros((48, 64), np.float32), target, np.zeros((48, 64), int),
                  _srgb=np.full((48, 64, 3), 0.5, np.float32))
    results = [group(0.25, 1, {"v1"}),  # another view's group: stripes along y
               group(0.05, 0, {"v0"})]  # the view's own: stripes along x

    sources = {"v0": Source("v0", cam, np.zeros((48, 64), np.float32), target, vd.srgb)}
    written = _write_back(_WriteBack("v0", vd, [ground], results, sources))
    fill = imageio.linear_to_srgb(written.image)[16:32, 24:40, 0]
    along_cols = float(np.abs(np.diff(fill, axis=1)).mean())  # image columns: world x
    along_rows = float(np.abs(np.diff(fill, axis=0)).mean())
    assert along_cols > 4 * along_rows, (along_cols, along_rows)


def test_a_level_with_the_coarser_levels_grid_reuses_its_fill(box_room, tmp_path,
                                                              monkeypatch):
    """Cascade levels capped by --max-size over the same box get the same grid: the finer
    one takes the coarser one's fill instead of running PatchMatch on it again, and the
    result is the same as running it again."""
    from mvframe_inpaint_planes import patchmatch, rectified, rectify
    from mvframe_inpaint_planes.editor import Inpaint, InpaintParams

    calls = []
    real = patchmatch.inpaint

    def spy(*a, **k):
        calls.append(1)
        return real(*a, **k)

    monkeypatch.setattr(rectified.patchmatch, "inpaint", spy)
    path, _, _ = box_room
    src = Scene.load(path)
    lo, hi = np.array(BOX[0]) - 0.05, np.array(BOX[1]) + 0.05
    params = InpaintParams(select_box=(*lo, *hi), dilate=2, max_size=40, levels=4,
                           overlays=False)
    runs = {}
    for reuse in (True, False):
        if not reuse:
            monkeypatch.setattr(rectify.RectifiedGrid, "same_as", lambda a, b: False)
        calls.clear()
        ctx = RunContext(cache_dir=tmp_path / f"c{reuse}", workdir=tmp_path / f"w{reuse}")
        out = Inpaint().apply(src, params, ctx)
        runs[reuse] = (len(calls), {v.id: out.view(v.id).image() for v in src.views})
    assert 0 < runs[True][0] < runs[False][0]
    for vid, image in runs[True][1].items():
        assert np.array_equal(image, runs[False][1][vid])


def test_view_masks_keep_each_mask_as_the_bits_of_its_box(box_room, tmp_path):
    path, _, drawn = box_room
    scene = RunContext(cache_dir=tmp_path / "cache").derive(Scene.load(path), "test")
    for vid, m in drawn.items():
        scene.set_mask(vid, "remove", m)
    rng = np.random.default_rng(0)
    masks = {"a": np.zeros((768, 1024), bool), "b": np.zeros((768, 1024), bool),
             "c": np.zeros((3, 5), bool)}
    masks["a"][300:420, 500:700] = rng.random((120, 200)) < 0.7  # an object with holes
    masks["b"][-1, -1] = True  # a corner pixel
    vm = selection.ViewMasks(masks)
    assert list(vm) == ["a", "b", "c"] and len(vm) == 3
    for k, m in masks.items():
        got = vm[k]
        assert got.dtype == bool and got.shape == m.shape and np.array_equal(got, m)
        assert vm.count(k) == int(m.sum()) and vm.shape(k) == m.shape
    # the 120 x 200 box's bits, a byte for the corner, nothing for the empty mask
    assert vm.nbytes == 120 * 200 // 8 + 1
    got = vm["a"]
    got[:] = True  # reading gives a copy: the stored mask is not changed through it
    assert np.array_equal(vm["a"], masks["a"])
    vm["c"] = vm["c"] | np.eye(3, 5, dtype=bool)  # the editor's union with a dark band
    assert vm.count("c") == 3 and vm.get("missing") is None
    del vm["b"]
    assert "b" not in vm
    # the selections return them: the scene's layer, dilated one view at a time
    layer = selection.layer_masks(scene, "remove", 3)
    assert isinstance(layer, selection.ViewMasks) and len(layer) == len(scene)
    for vid, m in drawn.items():
        assert np.array_equal(layer[vid], selection.dilate(m, 3))


def test_camera_clusters_never_exceed_the_cluster_size():
    from mvframe import Camera
    from mvframe_inpaint_planes.clusters import camera_clusters

    rng = np.random.default_rng(0)
    # a walk of 12 cameras, a clump of 22 where the capture lingered and 8 at one spot
    eyes = [(x, 0.0, 1.5) for x in np.linspace(0, 22, 12)]
    eyes += [(30 + rng.normal(0, 0.05), rng.normal(0, 0.05), 1.5) for _ in range(22)]
    eyes += [(40.0, 0.0, 1.5)] * 8
    cams = [Camera.look_at(f"c{i}", e, (e[0], 10.0, 1.0), (0, 0, 1), 64, 48, 50.0)
            for i, e in enumerate(eyes)]
    for size in (5, 10, 20):
        groups = camera_clusters(cams, size, seed=1)
        assert max(len(g) for g in groups) <= size
        assert sorted(i for g in groups for i in g) == list(range(len(cams)))
    # the coinciding cameras cannot be told apart: cut in their order
    same = camera_clusters(cams[-8:], 3)
    assert sorted(len(g) for g in same) == [2, 3, 3]


def test_views_exposed_otherwise_are_filled_at_their_own_exposure(box_room, tmp_path):
    """The box room with each view exposed on its own (linear gains 0.6-1.8, one with
    another white balance): the rectified planes sample every view at the views' common
    exposure (reproject.view_exposures) and the write-back brings their fill to the edited
    view's, as the reprojection does with what it lends. Measured (the run that set the
    bounds): synthesised pixels' L1 against each view's own truth 0.067 on average (the
    room exposed alike: 0.067), 0.104 with --no-exposure-match; the exposures found within
    5 % of the views' own against their geometric mean."""
    gains = [1.0, 1.8, 0.6, [1.4, 1.2, 0.9], 0.7, 1.25]
    path = tmp_path / "exposed"
    _, truth, masks = make_box_room(path, views=6, width=128, height=96, exposures=gains)
    alike_path, alike_truth, _ = box_room

    def synthesised_l1(scene_path, truth, *flags):
        out = tmp_path / f"out{len(list(tmp_path.iterdir()))}"
        p = run_cli("-q", "chain", scene_path, "inpaint", "--select-box", box_arg(),
                    "--dilate", "2", *flags, "--out", out)
        assert p.returncode == 0, p.stderr
        res = Scene.load(out)
        errors = []
        for vid, m in masks.items():
            syn = res.view(vid).mask("inpainted_synthesised")
            if m.sum() >= 50 and syn is not None and (syn & m).sum() >= 20:
                errors.append(metrics.l1(res.view(vid).image(), truth[vid], syn & m))
        return float(np.mean(errors)), res.metadata["inpaint"]

    alike, _ = synthesised_l1(alike_path, alike_truth)
    matched, stats = synthesised_l1(path, truth)
    as_they_are, plain = synthesised_l1(path, truth, "--no-exposure-match")
    assert matched < 1.1 * alike, (matched, alike)
    assert as_they_are > 1.4 * alike, (as_they_are, alike)
    scalar = np.array([np.mean(g) for g in gains])
    common = np.exp(np.log(scalar).mean())
    lo, hi = stats["exposure_range"]
    np.testing.assert_allclose([lo, hi], [scalar.min() / common, scalar.max() / common],
                               rtol=0.06)
    assert "exposure_range" not in plain
