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
