"""COLMAP import and export: text and binary models, every camera model's undistortion,
round trips, bad input, and the real captures of ../shared/data/real."""

from __future__ import annotations

import shutil
import struct

import numpy as np
import pytest
from test_formats_common import (
    REAL,
    assert_same_cameras,
    load,
    make_rig,
    rig_model,
    run_cli,
    write_colmap_project,
)

import mvframe
from mvframe import InputError, Proxy, RunContext, imageio
from mvframe_datasets.formats import ColmapAdapter, ColmapExporter, colmap_io
from mvframe_datasets.formats._common import load_sparse_points
from mvframe_datasets.formats.distortion import Distorted, undistort_points, undistortion_maps


@pytest.mark.parametrize("binary", [False, True])
def test_pinhole_model_imports_exactly(tmp_path, binary):
    rig = make_rig()
    root = write_colmap_project(tmp_path / "proj", rig, binary=binary)
    assert ColmapAdapter().detect(root) == pytest.approx(0.9)
    assert ColmapAdapter().detect(root / "sparse" / "0") == pytest.approx(0.9)
    scene = load(ColmapAdapter, root, tmp_path)
    assert scene.view_ids == tuple(c.id for c in rig.cameras)
    assert_same_cameras(list(scene.cameras), rig.cameras, 1e-12)
    # pinhole views reference the originals: the saved files are byte-identical copies
    for v, n in zip(scene.views, rig.names, strict=True):
        assert v.image_path.read_bytes() == (root / "images" / n).read_bytes()
    sp = load_sparse_points(scene)
    assert sp is not None and np.allclose(sp.xyz, rig.points)
    for k, vid in enumerate(sp.view_ids):
        m = sp.obs_view == k
        uv, _ = scene.view(vid).camera.project(sp.xyz[sp.obs_point[m]])
        assert np.abs(uv - sp.obs_uv[m]).max() < 1e-9


def test_binary_and_text_parsers_agree_with_pycolmap(tmp_path):
    pycolmap = pytest.importorskip("pycolmap")
    rig = make_rig()
    cams, images, pts, tracks = rig_model(rig)
    colmap_io.write_model_binary(tmp_path / "b", cams, images, pts, tracks)
    colmap_io.write_model_text(tmp_path / "t", cams, images, pts, tracks)
    mb, mt = colmap_io.read_model(tmp_path / "b"), colmap_io.read_model(tmp_path / "t")
    rec = pycolmap.Reconstruction(str(tmp_path / "b"))
    assert rec.num_reg_images() == len(images) and rec.num_points3D() == len(rig.points)
    for iid, im in rec.images.items():
        R = im.cam_from_world().rotation.matrix()
        assert np.abs(mb.images[iid].R - R).max() < 1e-12
        assert np.abs(mt.images[iid].R - R).max() < 1e-12
        assert mb.images[iid].name == mt.images[iid].name == im.name
        assert np.allclose(mb.images[iid].xys, mt.images[iid].xys, atol=1e-12)
    for pid, p in rec.points3D.items():
        k = int(np.flatnonzero(mb.points.ids == pid)[0])
        assert np.allclose(mb.points.xyz[k], p.xyz) and np.allclose(mt.points.xyz[k], p.xyz)


def test_quaternion_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        q = q if q[0] >= 0 else -q
        assert np.abs(colmap_io.rotation_to_qvec(colmap_io.qvec_to_rotation(q)) - q).max() < 1e-12


MODELS = {
    "SIMPLE_PINHOLE": (60.0, 32.0, 24.0),
    "PINHOLE": (60.0, 62.0, 32.5, 23.5),
    "SIMPLE_RADIAL": (60.0, 32.0, 24.0, -0.08),
    "RADIAL": (60.0, 32.0, 24.0, -0.06, 0.01),
    "OPENCV": (60.0, 61.0, 32.3, 23.7, -0.05, 0.01, 0.002, -0.001),
    "OPENCV_FISHEYE": (60.0, 61.0, 32.0, 24.0, 0.05, -0.01, 0.002, 0.0),
    "FULL_OPENCV": (60.0, 61.0, 32.0, 24.0, -0.05, 0.01, 0.001, 0.001, 0.002, 0.01, 0.0, 0.0),
    "FOV": (60.0, 61.0, 32.0, 24.0, 0.3),
    "SIMPLE_RADIAL_FISHEYE": (60.0, 32.0, 24.0, 0.04),
    "RADIAL_FISHEYE": (60.0, 32.0, 24.0, 0.04, -0.01),
    "THIN_PRISM_FISHEYE": (60.0, 61.0, 32.0, 24.0, 0.04, -0.01, 0.001, 0.001, 0.0, 0.0, 0.001,
                           -0.001),
    "RAD_TAN_THIN_PRISM_FISHEYE": (60.0, 61.0, 32.0, 24.0, 0.01, -0.01, 0.0, 0.0, 0.0, 0.0,
                                   0.001, 0.001, 0.001, 0.0, -0.001, 0.0),
    "SIMPLE_DIVISION": (60.0, 32.0, 24.0, -0.05),
    "DIVISION": (60.0, 61.0, 32.0, 24.0, -0.05),
    "SIMPLE_FISHEYE": (60.0, 32.0, 24.0),
    "FISHEYE": (60.0, 61.0, 32.0, 24.0),
    "EUCM": (60.0, 61.0, 32.0, 24.0, 0.3, 1.0),
}


def _pattern(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """A smooth linear-RGB pattern of normalised camera coordinates, period ~10 px."""
    w = 2 * np.pi * 60 / 10
    return np.stack([0.5 + 0.4 * np.sin(w * x), 0.5 + 0.4 * np.cos(w * y),
                     0.5 + 0.2 * np.sin(w * (x + y))], axis=-1).astype(np.float32)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_every_camera_model_undistorts_to_the_right_pixels(tmp_path, model):
    """The distorted image shows a pattern of the ray direction; after import, pixel centre
    (i + 0.5, j + 0.5) of the pinhole image shows the pattern of its own ray. A half-pixel
    convention slip gives an error of ~0.1; bilinear resampling alone stays near 0.01."""
    import pycolmap

    w, h = 64, 48
    params = MODELS[model]
    cam = pycolmap.Camera(model=model, width=w, height=h, params=list(params))
    src = np.stack(np.meshgrid(np.arange(w) + 0.5, np.arange(h) + 0.5), -1).reshape(-1, 2)
    xy = cam.cam_from_img(src)
    img = _pattern(xy[:, 0], xy[:, 1]).reshape(h, w, 3)
    (tmp_path / "p" / "images").mkdir(parents=True)
    imageio.write_image(tmp_path / "p" / "images" / "a.png", img, "srgb8")
    c = colmap_io.ColmapCamera(1, model, w, h, np.array(params))
    im = colmap_io.ColmapImage(1, np.array([1.0, 0, 0, 0]), np.zeros(3), 1, "a.png")
    colmap_io.write_model_text(tmp_path / "p" / "sparse" / "0", [c], [im],
                               colmap_io.ColmapPoints.empty())
    scene = ColmapAdapter().load(tmp_path / "p", ColmapAdapter.Params(), tmp_path / "st",
                                 RunContext())
    v = scene.views[0]
    out = v.image()
    pc = v.camera
    u = (np.arange(w) + 0.5 - pc.cx) / pc.fx
    vv = (np.arange(h) + 0.5 - pc.cy) / pc.fy
    expect = _pattern(*np.meshgrid(u, vv))
    d = Distorted(model, w, h, tuple(params))
    mx, my = undistortion_maps(d) if not d.is_pinhole else (None, None)
    inside = np.ones((h, w), bool)
    if mx is not None:  # away from the border, where the source pixels are all inside
        inside = (mx > 1) & (mx < w - 2) & (my > 1) & (my < h - 2)
    inside[:2], inside[-2:], inside[:, :2], inside[:, -2:] = False, False, False, False
    err = np.abs(out - expect)[inside].mean()
    assert inside.sum() > 0.3 * w * h
    assert err < 0.02, f"{model}: mean error {err:.4f}"


def test_undistort_points_matches_closed_form_simple_radial():
    f, cx, cy, k = 500.0, 320.0, 240.0, -0.1
    d = Distorted("SIMPLE_RADIAL", 640, 480, (f, cx, cy, k))
    n = np.random.default_rng(0).uniform(-0.4, 0.4, (100, 2))
    r2 = (n**2).sum(1, keepdims=True)
    distorted = n * (1 + k * r2) * f + [cx, cy]
    assert np.abs(undistort_points(distorted, d) - (n * f + [cx, cy])).max() < 1e-6


def test_distorted_import_round_trips_through_export(tmp_path):
    rig = make_rig(4, 48, 36)
    models = [("OPENCV", (c.fx, c.fy, c.cx, c.cy, -0.05, 0.01, 0.001, 0.0)) for c in rig.cameras]
    root = write_colmap_project(tmp_path / "proj", rig, models=models)
    first = load(ColmapAdapter, root, tmp_path / "a")
    assert_same_cameras(list(first.cameras), rig.cameras, 1e-12)
    assert first.views[0].metadata["undistorted_from"]["model"] == "OPENCV"
    ColmapExporter().export(first, tmp_path / "exp", ColmapExporter.Params(), RunContext())
    assert (tmp_path / "exp" / "sparse" / "0" / "cameras.txt").read_text().count("PINHOLE") == 4
    second = load(ColmapAdapter, tmp_path / "exp", tmp_path / "b")
    assert_same_cameras(list(first.cameras), list(second.cameras))
    for a, b in zip(first.views, second.views, strict=True):
        assert np.array_equal(a.image(), b.image())
    s1, s2 = load_sparse_points(first), load_sparse_points(second)
    assert np.allclose(s1.xyz, s2.xyz, atol=1e-12)
    assert len(s1.obs_uv) == len(s2.obs_uv)
    assert np.allclose(np.sort(s1.obs_uv, axis=0), np.sort(s2.obs_uv, axis=0), atol=1e-9)


def test_export_samples_points_from_the_proxy(tmp_path):
    rig = make_rig(4, 40, 30)
    root = write_colmap_project(tmp_path / "proj", rig)
    quad = Proxy(np.array([[-2, -2, 0.5], [2, -2, 0.5], [2, 2, 0.5], [-2, 2, 0.5]]),
                 np.array([[0, 1, 2], [0, 2, 3]]))
    quad.save(tmp_path / "mesh.ply")
    scene = load(ColmapAdapter, root, tmp_path / "a", mesh=str(tmp_path / "mesh.ply"))
    assert scene.has_proxy
    ColmapExporter().export(scene, tmp_path / "exp", ColmapExporter.Params(points=500),
                            RunContext())
    m = colmap_io.read_model(tmp_path / "exp" / "sparse" / "0")
    assert len(m.points.ids) > 100
    assert np.allclose(m.points.xyz[:, 2], 0.5)  # on the plane
    pos = {pid: k for k, pid in enumerate(m.points.ids)}
    n_obs = 0
    for im in m.images.values():
        c = scene.view(im.name.rsplit(".", 1)[0]).camera
        uv, _ = c.project(m.points.xyz[[pos[i] for i in im.point3d_ids]])
        assert np.abs(uv - im.xys).max() < 1e-9
        n_obs += len(im.xys)
    assert n_obs >= 2 * len(m.points.ids)


def test_mesh_in_project_becomes_the_proxy(tmp_path):
    rig = make_rig(3)
    root = write_colmap_project(tmp_path / "proj", rig)
    Proxy(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]])).save(
        root / "meshed-poisson.ply")
    scene = load(ColmapAdapter, root, tmp_path)
    assert scene.has_proxy and len(scene.proxy.faces) == 1


def test_missing_images_are_listed_and_skippable(tmp_path):
    rig = make_rig(4)
    root = write_colmap_project(tmp_path / "proj", rig)
    (root / "images" / "v01.png").unlink()
    (root / "images" / "v03.png").unlink()
    with pytest.raises(InputError) as e:
        load(ColmapAdapter, root, tmp_path / "a")
    msg = str(e.value)
    assert "v01.png" in msg and "v03.png" in msg and "--skip-missing" in msg
    scene = load(ColmapAdapter, root, tmp_path / "b", skip_missing=True)
    assert scene.view_ids == ("v00", "v02")


# -- bad input --------------------------------------------------------------------------------
def test_truncated_images_bin(tmp_path):
    rig = make_rig(3)
    root = write_colmap_project(tmp_path / "proj", rig, binary=True)
    p = root / "sparse" / "0" / "images.bin"
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 40])
    with pytest.raises(InputError) as e:
        load(ColmapAdapter, root, tmp_path / "a")
    msg = str(e.value)
    assert "images.bin" in msg and "truncated" in msg and "image record 3 of 3" in msg
    assert not (tmp_path / "a" / "scene").exists()


def test_truncated_header_count(tmp_path):
    rig = make_rig(3)
    root = write_colmap_project(tmp_path / "proj", rig, binary=True)
    p = root / "sparse" / "0" / "images.bin"
    p.write_bytes(struct.pack("<Q", 1000) + p.read_bytes()[8:200])
    with pytest.raises(InputError, match=r"images\.bin.*declares 1000 images"):
        load(ColmapAdapter, root, tmp_path / "a")


def test_images_txt_naming_a_missing_camera(tmp_path):
    rig = make_rig(3)
    root = write_colmap_project(tmp_path / "proj", rig)
    p = root / "sparse" / "0" / "images.txt"
    lines = p.read_text().splitlines()
    idx = next(i for i, s in enumerate(lines) if s.startswith("2 "))
    parts = lines[idx].split()
    parts[8] = "7"
    lines[idx] = " ".join(parts)
    p.write_text("\n".join(lines) + "\n")
    with pytest.raises(InputError) as e:
        load(ColmapAdapter, root, tmp_path / "a")
    msg = str(e.value)
    assert "images.txt" in msg and "image 2 (v01.png)" in msg and "camera id 7" in msg


def test_unknown_model_and_bad_lines(tmp_path):
    rig = make_rig(2)
    root = write_colmap_project(tmp_path / "proj", rig)
    cams = root / "sparse" / "0" / "cameras.txt"
    cams.write_text("1 PINHOLE 40 30 50 50 20 15\n2 WEIRD 40 30 1 2 3\n")
    with pytest.raises(InputError, match=r"cameras\.txt: line 2: camera 2 has unknown model"):
        load(ColmapAdapter, root, tmp_path / "a")
    cams.write_text("1 PINHOLE 40 30 50 50 20\n")
    with pytest.raises(InputError, match=r"line 1: camera 1 \(PINHOLE\) has 3 parameters"):
        load(ColmapAdapter, root, tmp_path / "b")


def test_equirectangular_is_refused(tmp_path):
    rig = make_rig(1)
    root = write_colmap_project(tmp_path / "proj", rig,
                                models=[("EQUIRECTANGULAR", (40.0, 30.0))])
    with pytest.raises(InputError, match="EQUIRECTANGULAR"):
        load(ColmapAdapter, root, tmp_path / "a")


# -- the command line ---------------------------------------------------------------------------
def test_cli_import_export_and_bad_input(tmp_path):
    rig = make_rig(3)
    root = write_colmap_project(tmp_path / "proj", rig, binary=True)
    r = run_cli("import", root, "--out", tmp_path / "s")
    assert r.returncode == 0, r.stderr
    r = run_cli("export", tmp_path / "s", "--format", "colmap", "--out", tmp_path / "e")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "e" / "sparse" / "0" / "images.txt").is_file()
    p = root / "sparse" / "0" / "images.bin"
    p.write_bytes(p.read_bytes()[:-30])
    r = run_cli("import", root, "--out", tmp_path / "bad")
    assert r.returncode == 2
    assert "images.bin" in r.stderr and "truncated" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "bad").exists()
    assert not [q for q in tmp_path.iterdir() if q.name.startswith(".bad")]


def test_cli_no_adapter_recognises(tmp_path):
    (tmp_path / "junk").mkdir()
    (tmp_path / "junk" / "notes.txt").write_text("hello")
    r = run_cli("import", tmp_path / "junk", "--out", tmp_path / "s")
    assert r.returncode == 2
    for what in ("colmap", "transforms", "sibr", "raw", "mvframe", "bundle.out", "cameras.txt"):
        assert what in r.stderr
    assert not (tmp_path / "s").exists()


def test_no_adapter_detects_an_unrelated_folder(tmp_path):
    from mvframe_datasets.formats import ADAPTERS

    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "cameras.txt").write_text("not colmap at all\n")
    (tmp_path / "x" / "images.txt").write_text("")
    assert all(a().detect(tmp_path / "x") == 0.0 for a in ADAPTERS)


# -- real captures ------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def real_scenes(tmp_path_factory):
    if not REAL.is_dir():
        pytest.skip(f"{REAL} is absent")
    out = {}
    for name in ("lund", "freiburg_desk"):
        if not (REAL / name).is_dir():
            pytest.skip(f"{REAL / name} is absent")
        out[name] = load(ColmapAdapter, REAL / name, tmp_path_factory.mktemp(name))
    return out


@pytest.mark.parametrize("name,views", [("lund", 29), ("freiburg_desk", 17)])
def test_real_capture_imports_and_points_reproject(real_scenes, name, views):
    scene = real_scenes[name]
    assert len(scene) == views
    sp = load_sparse_points(scene)
    errs = []
    for k, vid in enumerate(sp.view_ids):
        v = scene.view(vid)
        m = sp.obs_view == k
        uv, z = v.camera.project(sp.xyz[sp.obs_point[m]])
        assert (z > 0).all()
        errs.append(np.linalg.norm(uv - sp.obs_uv[m], axis=1))
    e = np.concatenate(errs)
    assert len(e) > 5000
    assert e.mean() < 1.0, f"{name}: mean reprojection error {e.mean():.3f} px"


def test_lund_is_undistorted_and_freiburg_references_originals(real_scenes):
    lund, desk = real_scenes["lund"], real_scenes["freiburg_desk"]
    v = lund.views[0]
    assert v.metadata["undistorted_from"]["model"] == "SIMPLE_RADIAL"
    assert v.image_path.suffix == ".png" and v.image().shape == (768, 1024, 3)
    d = desk.views[0]
    assert "undistorted_from" not in d.metadata
    assert d.image_path.read_bytes() == (REAL / "freiburg_desk" / "images" /
                                         d.metadata["colmap"]["name"]).read_bytes()


def test_real_capture_round_trips_through_colmap_export(real_scenes, tmp_path):
    scene = real_scenes["freiburg_desk"]
    ColmapExporter().export(scene, tmp_path / "e", ColmapExporter.Params(), RunContext())
    again = load(ColmapAdapter, tmp_path / "e", tmp_path / "b")
    assert_same_cameras(list(scene.cameras), list(again.cameras))
    assert np.array_equal(scene.views[3].image(), again.views[3].image())


def test_native_adapter_derives_a_copy(tmp_path):
    from mvframe_datasets.formats import NativeAdapter

    rig = make_rig(2)
    scene = load(ColmapAdapter, write_colmap_project(tmp_path / "p", rig), tmp_path / "a")
    folder = tmp_path / "a" / "scene"
    assert NativeAdapter().detect(folder) == 1.0
    assert ColmapAdapter().detect(folder) == 0.0
    again = load(NativeAdapter, folder, tmp_path / "b")
    assert_same_cameras(list(scene.cameras), list(again.cameras), 0.0)
    assert again.digest() == scene.digest()
    shutil.rmtree(tmp_path / "b")
    assert mvframe.Scene.load(folder).digest() == scene.digest()
