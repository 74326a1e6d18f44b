"""transforms.json import (nerfstudio, NeRF-synthetic, distortion, masks, missing frames,
bad matrices) and the nerfstudio exporter's round trips."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from test_formats_common import (
    assert_same_cameras,
    load,
    make_rig,
    run_cli,
    write_colmap_project,
    write_images,
)

from mvframe import InputError, RunContext, geometry, imageio
from mvframe_datasets.formats import (
    ColmapAdapter,
    ColmapExporter,
    TransformsAdapter,
    TransformsExporter,
)


def write_nerfstudio(root, rig, per_frame=False, **extra) -> dict:
    write_images(root / "images", rig)
    c0 = rig.cameras[0]
    data = {"camera_model": "OPENCV", **extra}
    if not per_frame:
        data.update(fl_x=c0.fx, fl_y=c0.fy, cx=c0.cx, cy=c0.cy, w=c0.width, h=c0.height)
    frames = []
    for c, n in zip(rig.cameras, rig.names, strict=True):
        fr = {"file_path": f"images/{n}",
              "transform_matrix": geometry.opencv_w2c_to_opengl_c2w(c.R, c.t).tolist()}
        if per_frame:
            fr.update(fl_x=c.fx, fl_y=c.fy, cx=c.cx, cy=c.cy, w=c.width, h=c.height)
        frames.append(fr)
    data["frames"] = frames
    (root / "transforms.json").write_text(json.dumps(data))
    return data


def test_per_frame_intrinsics_and_opengl_conversion(tmp_path):
    rig = make_rig(4)
    write_nerfstudio(tmp_path / "ns", rig, per_frame=True)
    assert TransformsAdapter().detect(tmp_path / "ns") == pytest.approx(0.9)
    assert TransformsAdapter().detect(tmp_path / "ns" / "transforms.json") > 0
    scene = load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    assert_same_cameras(list(scene.cameras), rig.cameras, 1e-12)
    # a world point in front of the OpenCV camera has z > 0 and projects where it should
    c = scene.cameras[0]
    uv, z = c.project(np.zeros(3))
    assert z > 0 and np.allclose(uv, rig.cameras[0].project(np.zeros(3))[0])


def test_nerf_synthetic_camera_angle_x(tmp_path):
    rig = make_rig(2, 40, 40)
    root = tmp_path / "syn"
    write_images(root / "train", rig)
    frames = [{"file_path": f"./train/{n[:-4]}",  # NeRF-synthetic: no extension
               "transform_matrix": geometry.opencv_w2c_to_opengl_c2w(c.R, c.t).tolist()}
              for c, n in zip(rig.cameras, rig.names, strict=True)]
    (root / "transforms_train.json").write_text(json.dumps(
        {"camera_angle_x": 0.6911112070083618, "frames": frames}))
    scene = load(TransformsAdapter, root, tmp_path / "a")
    f = 0.5 * 40 / math.tan(0.5 * 0.6911112070083618)
    c = scene.cameras[0]
    assert (c.width, c.height) == (40, 40)
    assert c.fx == pytest.approx(f) and c.fy == pytest.approx(f)
    assert (c.cx, c.cy) == (20.0, 20.0)
    assert scene.view_ids == ("train/v00", "train/v01")


def test_distortion_is_undistorted(tmp_path):
    rig = make_rig(2, 48, 36)
    write_nerfstudio(tmp_path / "ns", rig, k1=-0.05, k2=0.01, p1=0.001, p2=0.0)
    scene = load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    v = scene.views[0]
    assert v.metadata["undistorted_from"]["model"] == "OPENCV"
    assert v.metadata["undistorted_from"]["params"][4:] == [-0.05, 0.01, 0.001, 0.0]
    assert v.image().shape == (36, 48, 3)


def test_missing_frames_are_each_reported(tmp_path):
    rig = make_rig(4)
    write_nerfstudio(tmp_path / "ns", rig)
    (tmp_path / "ns" / "images" / "v00.png").unlink()
    (tmp_path / "ns" / "images" / "v02.png").unlink()
    with pytest.raises(InputError) as e:
        load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    msg = str(e.value)
    assert "transforms.json" in msg and "2 of 4 images are missing" in msg
    assert "frames[0] (images/v00.png)" in msg and "frames[2] (images/v02.png)" in msg
    scene = load(TransformsAdapter, tmp_path / "ns", tmp_path / "b", skip_missing=True)
    assert scene.view_ids == ("images/v01", "images/v03")


def test_nan_matrix_is_refused(tmp_path):
    rig = make_rig(3)
    data = write_nerfstudio(tmp_path / "ns", rig)
    data["frames"][1]["transform_matrix"][0][3] = float("nan")
    (tmp_path / "ns" / "transforms.json").write_text(json.dumps(data))  # writes NaN
    with pytest.raises(InputError) as e:
        load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    msg = str(e.value)
    assert "transforms.json" in msg and "frames[1] (images/v01.png)" in msg and "NaN" in msg


def test_scaled_matrix_and_bad_json_are_refused(tmp_path):
    rig = make_rig(2)
    data = write_nerfstudio(tmp_path / "ns", rig)
    m = np.array(data["frames"][0]["transform_matrix"])
    m[:3, :3] *= 2
    data["frames"][0]["transform_matrix"] = m.tolist()
    (tmp_path / "ns" / "transforms.json").write_text(json.dumps(data))
    with pytest.raises(InputError, match=r"frames\[0\].*not a rotation"):
        load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    (tmp_path / "ns" / "transforms.json").write_text('{"frames": [')
    with pytest.raises(InputError, match="not valid JSON"):
        load(TransformsAdapter, tmp_path / "ns", tmp_path / "b")


def test_round_trip_through_nerfstudio_export(tmp_path):
    rig = make_rig(4)
    write_nerfstudio(tmp_path / "ns", rig, per_frame=True)
    first = load(TransformsAdapter, tmp_path / "ns", tmp_path / "a")
    TransformsExporter().export(first, tmp_path / "exp", TransformsExporter.Params(),
                                RunContext())
    data = json.loads((tmp_path / "exp" / "transforms.json").read_text())
    assert "fl_x" in data["frames"][0] and "mask_path" not in data["frames"][0]
    second = load(TransformsAdapter, tmp_path / "exp", tmp_path / "b")
    assert_same_cameras(list(first.cameras), list(second.cameras))
    for a, b in zip(first.views, second.views, strict=True):
        assert np.array_equal(a.image(), b.image())


def test_colmap_to_nerfstudio_and_back(tmp_path):
    rig = make_rig(3)
    scene = load(ColmapAdapter, write_colmap_project(tmp_path / "p", rig), tmp_path / "a")
    TransformsExporter().export(scene, tmp_path / "ns", TransformsExporter.Params(),
                                RunContext())
    data = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert data["ply_file_path"] == "sparse_pc.ply"
    assert (tmp_path / "ns" / "sparse_pc.ply").read_text().startswith("ply")
    again = load(TransformsAdapter, tmp_path / "ns", tmp_path / "b")
    assert_same_cameras(list(scene.cameras), list(again.cameras))
    ColmapExporter().export(again, tmp_path / "c", ColmapExporter.Params(), RunContext())
    third = load(ColmapAdapter, tmp_path / "c", tmp_path / "d")
    assert_same_cameras(list(scene.cameras), list(third.cameras))
    assert np.array_equal(scene.views[1].image(), third.views[1].image())


def test_masks_export_as_nerfstudio_masks_and_import_back(tmp_path):
    rig = make_rig(2)
    scene = load(ColmapAdapter, write_colmap_project(tmp_path / "p", rig), tmp_path / "a")
    ed = scene.derive(tmp_path / "edit")
    remove = np.zeros((30, 40), bool)
    remove[5:12, 8:20] = True
    ed.set_mask("v01", "remove", remove)
    TransformsExporter().export(ed, tmp_path / "ns", TransformsExporter.Params(),
                                RunContext())
    data = json.loads((tmp_path / "ns" / "transforms.json").read_text())
    assert all("mask_path" in f for f in data["frames"])  # nerfstudio wants all or none
    m = imageio.read_mask(tmp_path / "ns" / data["frames"][1]["mask_path"])
    assert np.array_equal(m, ~remove)  # 0 = ignore
    assert imageio.read_mask(tmp_path / "ns" / data["frames"][0]["mask_path"]).all()
    again = load(TransformsAdapter, tmp_path / "ns", tmp_path / "b")
    assert np.array_equal(again.view("images/v01").mask("ignore"), remove)


def test_cli_nan_matrix_exits_2_and_writes_nothing(tmp_path):
    rig = make_rig(2)
    data = write_nerfstudio(tmp_path / "ns", rig)
    data["frames"][0]["transform_matrix"][1][1] = float("nan")
    (tmp_path / "ns" / "transforms.json").write_text(json.dumps(data))
    r = run_cli("import", tmp_path / "ns", "--out", tmp_path / "s")
    assert r.returncode == 2, r.stderr
    assert "frames[0]" in r.stderr and "transforms.json" in r.stderr
    assert not (tmp_path / "s").exists()
    r = run_cli("import", tmp_path / "ns", "--out", tmp_path / "s", "--format", "transforms",
                "--skip-missing")
    assert r.returncode == 2 and "frames[0]" in r.stderr
