"""CPU reconstruction on the example room (given poses): surface scores against the true
mesh, per-view depth maps against the true depth, proxy confidence, ground truth that
travels, and bad input refused with status 2 and nothing written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mvframe import Camera, RunContext, Scene
from mvframe.core.example import make_room_scene, render_room, room_proxy
from mvframe_datasets.reconstruct import CpuReconstructor, ReconstructParams, load_depth_map
from mvframe_datasets.reconstruct.bench import surface_scores
from mvframe_datasets.reconstruct.sfm import robust_similarity, umeyama

MVFRAME = str(Path(sys.executable).with_name("mvframe"))


@pytest.fixture(scope="module")
def room(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rec-room")
    scene = make_room_scene(tmp / "room", views=10, width=320, height=240)
    truth = scene.proxy
    inp = scene.derive(tmp / "staging")
    inp.set_proxy(None)  # the reconstructor must not see the true mesh
    gt = tmp / "gt-src"
    gt.mkdir()
    (gt / "note.txt").write_text("ground truth travels")
    inp.add_file("gt", gt)
    inp.metadata["synth"] = {"seed": 0}
    inp.save(tmp / "input")
    ctx = RunContext.create(threads=2, quiet=True)
    try:
        rec = CpuReconstructor().reconstruct(tmp / "input", ReconstructParams(quality="low"),
                                             tmp / "out-staging", ctx)
        rec.save(tmp / "out")
    finally:
        ctx.close()
    return Scene.load(tmp / "out"), truth, scene


def test_surface_scores_against_true_mesh(room):
    rec, truth, scene = room
    s = surface_scores(rec.proxy, truth, scene.cameras, 0.01 * truth.extent(), samples=30000)
    # measured 0.84 / 0.41 (10 views, 320x240, --quality low, reconstruct 0.4 with its
    # geometric pass; 0.83 / 0.33 before it, and the plane sweep PatchMatch replaced had
    # 0.86 / 0.22); the bounds leave margin for noise.
    # Completeness stays lowish: the far walls are seen by 1-2 views each and their
    # textures alias at this size, so the consistency filter drops them (a real MVS hole).
    assert s["accuracy"] > 0.77
    assert s["completeness"] > 0.28


def test_depth_maps_close_to_true_depth_where_confident(room):
    rec, truth, _ = room
    errs, total = [], 0
    for v in rec.views:
        cam, depth, conf = load_depth_map(rec.files["mvs"] / f"{v.id}.npz")
        assert depth.shape == (cam.height, cam.width) == conf.shape
        gt = truth.render_depth(cam)
        m = (conf > 0.5) & (depth > 0) & np.isfinite(gt)
        total += int(m.sum())
        errs.append(np.abs(depth[m] - gt[m]) / gt[m])
        assert np.all(conf[depth == 0] == 0)
    e = np.concatenate(errs)
    assert total > 200_000  # measured 323k of 768k pixels
    assert np.median(e) < 0.003  # measured 0.0009
    assert (e < 0.02).mean() > 0.87  # measured 0.90-0.92


def test_proxy_has_confidence_and_ground_truth_travels(room):
    rec, _, _ = room
    p = rec.proxy
    assert p.confidence is not None and p.confidence.shape == (len(p.vertices),)
    assert 0 <= p.confidence.min() and p.confidence.max() <= 1 and p.confidence.max() > 0.5
    assert (rec.files["gt"] / "note.txt").read_text() == "ground truth travels"
    assert rec.metadata["synth"] == {"seed": 0}
    md = rec.metadata["reconstruct"]
    assert md["poses"] == "keep" and md["views"] == 10
    assert set(md["per_view"]) == set(rec.view_ids)
    # written in canonical order (the TSDF extraction's own order changes run to run)
    c = p.canonical()
    assert np.array_equal(c.vertices, p.vertices) and np.array_equal(c.faces, p.faces)


def test_umeyama_and_ransac_recover_a_similarity():
    rng = np.random.default_rng(0)
    src = rng.normal(size=(12, 3))
    a = 0.7
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    dst = 2.5 * src @ R.T + np.array([1.0, -2.0, 0.5])
    s, R2, T = umeyama(src, dst)
    assert abs(s - 2.5) < 1e-9 and np.allclose(R2, R) and np.allclose(T, [1, -2, 0.5])
    dst[3] += 10  # an outlier
    s, R2, T, inl = robust_similarity(src, dst, 0.1)
    assert abs(s - 2.5) < 1e-6 and not inl[3] and inl.sum() == 11


def test_alignment_of_a_straight_walk_uses_the_camera_axes():
    # centres on a line (with centimetre noise) leave the rotation about it free; the
    # cameras' axes pin it
    rng = np.random.default_rng(1)
    line = np.column_stack([np.linspace(0, 10, 15), np.zeros(15), np.zeros(15)])
    src = line + rng.normal(0, 0.01, line.shape)
    axes = np.tile(np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0]]), (15, 1, 1))
    a = 0.9  # rotation about the walking direction x, then about z
    Rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    Rz = np.array([[np.cos(0.3), -np.sin(0.3), 0], [np.sin(0.3), np.cos(0.3), 0], [0, 0, 1]])
    R = Rz @ Rx
    dst = 2.0 * line @ R.T + np.array([3.0, 1.0, 0.0]) + rng.normal(0, 0.02, line.shape)
    true_axes = axes @ R.T
    _, R_centres, _, _ = robust_similarity(src, dst, 0.2)
    s, R_axes, T, inl = robust_similarity(src, dst, 0.2, src_axes=axes, dst_axes=true_axes)

    def angle(Ra):
        return np.degrees(np.arccos(np.clip((np.trace(Ra.T @ R) - 1) / 2, -1, 1)))

    assert angle(R_centres) > 5  # measured 33 degrees: the roll is a guess from the noise
    assert angle(R_axes) < 0.5 and abs(s - 2.0) < 0.01 and inl.all()  # measured 0.03


# -- bad input: status 2, nothing written ---------------------------------------------------------
def _run(args, tmp: Path):
    out = tmp / "out"
    r = subprocess.run([MVFRAME, "reconstruct", *map(str, args), "--out", str(out)],
                       capture_output=True, text=True, timeout=120)
    return r, out


def test_single_image_refused(tmp_path):
    from PIL import Image

    folder = tmp_path / "one"
    folder.mkdir()
    Image.fromarray((np.random.default_rng(0).random((64, 80, 3)) * 255).astype(np.uint8)).save(
        folder / "a.png")
    r, out = _run([folder], tmp_path)
    assert r.returncode == 2, r.stderr
    assert "at least 2" in r.stderr and "Traceback" not in r.stderr
    assert not out.exists()


def test_cameras_at_one_point_refused(tmp_path):
    proxy = room_proxy()
    cams = [Camera.look_at(f"v{i}", (0.5, 0.2, 1.5), (3 * np.cos(a), 2 * np.sin(a), 1.2),
                           (0, 0, 1), 80, 60) for i, a in enumerate([0.0, 0.3, 0.6])]
    s = Scene.new(tmp_path / "st", cams, [tmp_path / "x.png"] * 3)
    for c in cams:
        s.set_image(c.id, render_room(proxy, c), "srgb8")
    s.save(tmp_path / "scene")
    r, out = _run([tmp_path / "scene"], tmp_path)
    assert r.returncode == 2, r.stderr
    assert "one point" in r.stderr
    assert not out.exists()


def test_images_without_shared_features_refused(tmp_path):
    from PIL import Image

    folder = tmp_path / "noise"
    folder.mkdir()
    for k in range(3):
        img = np.random.default_rng(k).random((120, 160, 3))
        Image.fromarray((img * 255).astype(np.uint8)).save(folder / f"{k}.png")
    r, out = _run([folder], tmp_path)
    assert r.returncode == 2, r.stderr
    assert "registered 0 of 3" in r.stderr or "registered 1 of 3" in r.stderr
    assert "Try" in r.stderr
    assert not out.exists()


def test_sfm_that_bends_the_walk_is_run_again(tmp_path, monkeypatch):
    """pycolmap's mapping is not the same every run; when the scene has poses to check
    against, a run that disagrees with them is repeated with the next seed."""
    from mvframe_datasets.reconstruct import pipeline, sfm
    from mvframe_datasets.reconstruct.sfm import SfmResult, transform_camera

    scene = make_room_scene(tmp_path / "room", views=8, width=160, height=120)
    seeds = []

    def fake_run_sfm(image_dir, names, workdir, *, seed=0, **kw):
        seeds.append(seed)
        by_view = {v.id: v.camera for v in scene.views}
        staged = sfm.stage_images(scene.views, tmp_path / f"names-{seed}")
        cams = {}
        for k, (name, vid) in enumerate(sorted(staged.items())):
            # the SfM frame: the scene's scaled by 0.5 (and bent on the first run)
            c = transform_camera(by_view[vid], 0.5, np.eye(3), np.zeros(3))
            if seed == 0:
                a = 0.15 * k
                Rb = np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])
                c = c.with_pose(np.asarray(c.R) @ Rb, np.asarray(c.t) + [0.3 * k, 0, 0])
            cams[name] = c
        return SfmResult(cameras=cams, points=np.zeros((0, 3)), colors=np.zeros((0, 3)),
                         total=len(names), reconstruction=None)

    monkeypatch.setattr(sfm, "run_sfm", fake_run_sfm)
    ctx = RunContext.create(threads=1, quiet=True)
    try:
        out, _, info = pipeline.CpuReconstructor()._sfm(
            tmp_path / "room", scene, ReconstructParams(quality="low", poses="sfm"),
            pipeline.PRESETS["low"], tmp_path / "staging", ctx)
    finally:
        ctx.close()
    assert seeds == [0, 1] and info["sfm_attempts"] == 2
    assert info["alignment"]["median_centre_error"] < 1e-6
    for v in out.views:
        assert np.allclose(v.camera.center, scene.view(v.id).camera.center, atol=1e-6)
