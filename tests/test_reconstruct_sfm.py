"""SfM (pycolmap, CPU) on six downscaled real photos of freiburg_desk: views register and
the robust similarity aligns them with the poses shipped beside the data (skipped when
../shared/data/real is absent)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def test_sfm_registers_and_aligns_real_views(tmp_path):
    desk = REAL / "freiburg_desk"
    if not desk.is_dir():
        pytest.skip(f"{REAL} is absent")
    from PIL import Image

    from mvframe_datasets.formats import colmap_io
    from mvframe_datasets.reconstruct.sfm import robust_similarity, run_sfm

    model = colmap_io.read_model(desk / "sparse" / "0")
    by_name = {im.name: im for im in model.images.values()}
    names = sorted(by_name)[:6]
    img = tmp_path / "images"
    img.mkdir()
    for n in names:
        Image.open(desk / "images" / n).convert("RGB").resize((320, 240)).save(img / n)
    res = run_sfm(img, names, tmp_path / "work", threads=2, max_features=2048,
                  max_image_size=320)
    assert res.registered >= 5 and res.total == 6
    reg = list(res.cameras)
    src = np.array([res.cameras[n].center for n in reg])
    dst = np.array([-by_name[n].R.T @ by_name[n].tvec for n in reg])
    ext = float(np.linalg.norm(dst.max(0) - dst.min(0)))
    s, R, T, inl = robust_similarity(src, dst, 0.05 * ext)
    err = np.linalg.norm(s * src @ R.T + T - dst, axis=1)
    assert inl.sum() >= 5
    assert np.median(err) < 0.05 * ext


def test_scene_without_poses_gets_sfm_poses(tmp_path):
    """A scene imported without poses (RAW without --poses: placeholder cameras, metadata
    needs_poses) is refused with --poses keep and gets SfM poses with auto."""
    desk = REAL / "freiburg_desk"
    if not desk.is_dir():
        pytest.skip(f"{REAL} is absent")
    from PIL import Image

    import mvframe
    from mvframe_datasets.reconstruct import RECONSTRUCTORS

    names = sorted(p.name for p in (desk / "images").iterdir())[:6]
    src = tmp_path / "src"
    src.mkdir()
    cams, paths = [], []
    for i, n in enumerate(names):
        Image.open(desk / "images" / n).convert("RGB").resize((320, 240)).save(src / n)
        cams.append(mvframe.Camera(id=f"v{i}", width=320, height=240, fx=384, fy=384,
                                   cx=160, cy=120))
        paths.append(src / n)
    s = mvframe.Scene.new(tmp_path / "st", cams, paths, metadata={"needs_poses": True})
    s.save(tmp_path / "scene")
    rec = RECONSTRUCTORS[0]
    ctx = mvframe.RunContext(cache_dir=tmp_path / "cache")
    with pytest.raises(mvframe.InputError, match="without camera poses"):
        rec().reconstruct(tmp_path / "scene", rec.Params(poses="keep"), tmp_path / "a", ctx)
    out = rec().reconstruct(tmp_path / "scene", rec.Params(quality="low", mvs_size=160),
                            tmp_path / "b", ctx)
    assert "needs_poses" not in out.metadata and len(out) >= 5
    centres = np.array([c.center for c in out.cameras])
    assert np.linalg.norm(centres - centres[0], axis=1).max() > 1e-3  # real, distinct poses
