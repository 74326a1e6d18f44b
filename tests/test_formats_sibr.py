"""SIBR / bundler import: the bundler camera convention, list_images.txt, scene_metadata.txt,
the recon mesh and the bundle points."""

from __future__ import annotations

import numpy as np
import pytest
from test_formats_common import assert_same_cameras, load, make_rig, write_images

from mvframe import InputError, Proxy
from mvframe_datasets.formats import SibrAdapter
from mvframe_datasets.formats._common import load_sparse_points

FLIP = np.diag([1.0, -1.0, -1.0])


def bundler_rig(n=4, w=40, h=30):
    rig = make_rig(n, w, h)
    rig.cameras = [c.model_copy(update={"fy": c.fx, "cx": w / 2, "cy": h / 2})
                   for c in rig.cameras]
    return rig


def write_sibr(root, rig, k1=0.0, k2=0.0, unregistered=()):
    write_images(root / "images", rig)
    (root / "cameras").mkdir(parents=True)
    lines = ["# Bundle file v0.3", f"{len(rig.cameras)} {len(rig.points)}"]
    for i, c in enumerate(rig.cameras):
        if i in unregistered:
            lines += ["0 0 0"] + ["0 0 0"] * 4
            continue
        Rb, tb = FLIP @ c.R, FLIP @ c.t
        lines.append(f"{c.fx!r} {k1!r} {k2!r}")
        lines += [" ".join(repr(float(x)) for x in row) for row in Rb]
        lines.append(" ".join(repr(float(x)) for x in tb))
    for p in rig.points:
        views = []
        for i, c in enumerate(rig.cameras):
            uv, z = c.project(p[None])
            if z[0] > 0 and c.in_image(uv)[0] and i not in unregistered:
                x, y = float(uv[0, 0] - c.width / 2), float(c.height / 2 - uv[0, 1])
                views.append(f"{i} 0 {x!r} {y!r}")
        lines += [" ".join(repr(float(x)) for x in p), "200 100 50",
                  f"{len(views)} " + " ".join(views)]
    (root / "cameras" / "bundle.out").write_text("\n".join(lines) + "\n")
    (root / "cameras" / "list_images.txt").write_text(
        "".join(f"{n} {c.width} {c.height}\n" for n, c in zip(rig.names, rig.cameras,
                                                                strict=True)))
    (root / "scene_metadata.txt").write_text(
        "Scene Metadata File\n\n[list_images]\n<filename> <image_width> <image_height> "
        "<near_clipping_plane> <far_clipping_plane>\n"
        + "".join(f"{n}\t{c.width}\t{c.height}\t0.5\t20\n"
                  for n, c in zip(rig.names, rig.cameras, strict=True))
        + "\n[exclude_images]\n1\n")


def test_bundler_convention_and_points(tmp_path):
    rig = bundler_rig()
    write_sibr(tmp_path / "s", rig)
    Proxy(np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.0]]), np.array([[0, 1, 2]])).save(
        tmp_path / "s" / "meshes" / "recon.ply")
    assert SibrAdapter().detect(tmp_path / "s") == pytest.approx(0.85)
    scene = load(SibrAdapter, tmp_path / "s", tmp_path / "a")
    assert_same_cameras(list(scene.cameras), rig.cameras, 1e-12)
    assert scene.has_proxy
    assert scene.views[1].metadata["sibr"] == {"index": 1, "name": "v01.png", "near": 0.5,
                                                "far": 20.0, "excluded": True}
    sp = load_sparse_points(scene)
    assert np.allclose(sp.xyz, rig.points) and (sp.rgb == [200, 100, 50]).all()
    for k, vid in enumerate(sp.view_ids):
        m = sp.obs_view == k
        uv, _ = scene.view(vid).camera.project(sp.xyz[sp.obs_point[m]])
        assert np.abs(uv - sp.obs_uv[m]).max() < 1e-9


def test_unregistered_cameras_are_left_out_and_radial_is_undistorted(tmp_path):
    rig = bundler_rig()
    write_sibr(tmp_path / "s", rig, k1=-0.05, k2=0.01, unregistered=(2,))
    scene = load(SibrAdapter, tmp_path / "s", tmp_path / "a")
    assert scene.view_ids == ("v00", "v01", "v03")
    assert scene.views[0].metadata["undistorted_from"]["model"] == "RADIAL"


def test_bad_bundle(tmp_path):
    rig = bundler_rig(2)
    write_sibr(tmp_path / "s", rig)
    b = tmp_path / "s" / "cameras" / "bundle.out"
    b.write_text("\n".join(b.read_text().splitlines()[:5]))
    with pytest.raises(InputError, match=r"bundle\.out: truncated: it declares 2 cameras"):
        load(SibrAdapter, tmp_path / "s", tmp_path / "a")
    b.write_text("hello\n")
    with pytest.raises(InputError, match="not a bundler file"):
        load(SibrAdapter, tmp_path / "s", tmp_path / "b")
