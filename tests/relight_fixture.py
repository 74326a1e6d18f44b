"""A precomputed sun_relight training scene built by hand, for the trainers' tests."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mvframe import Camera, Scene, View
from mvframe_sun_relight import data as D


def fake_cache(tmp_path: Path, K=3, J=1, h=40, w=48, sun_in_shadow=False) -> D.SceneCache:
    """Masks with known shadows (sun k: columns 10k to 10k+12), RGB shadow colours equal to
    the layers (so they must come out equal to the image). The sun layers are constant,
    or with ``sun_in_shadow`` horizontal albedo stripes that are dark where the mask says
    shadow, as a rendered sun layer is (the shadow detector can learn that)."""
    rng = np.random.default_rng(1)
    cdir = tmp_path / "cache"
    cdir.mkdir()
    cam = Camera(id="v0", width=w, height=h, fx=40.0, fy=40.0, cx=w / 2, cy=h / 2,
                 t=np.array([0.0, 0.0, 5.0]))
    suns = np.array([[0.3, 0.2, 0.93], [-0.5, 0.1, 0.86], [0.1, -0.6, 0.79]])[:K]
    suns /= np.linalg.norm(suns, axis=1, keepdims=True)
    gts = []
    for k in range(K):
        gt = np.ones((h, w), np.uint8)
        gt[:, k * 10:k * 10 + 12] = 0
        gts.append(gt)
    albedo = np.where((np.arange(h)[:, None] // 5) % 2 == 0, 0.8, 0.4) * np.ones((h, w))
    arr = {f"sun{k}": ((albedo * gts[k])[..., None].repeat(3, -1) if sun_in_shadow else
                       np.full((h, w, 3), 0.3 + 0.2 * k)).astype(np.float16) for k in range(K)}
    for k in range(K):
        arr[f"gt{k}"] = gts[k]
        arr[f"proxy{k}"] = np.roll(gts[k], 3, axis=1)
        arr[f"rgbgeo{k}"] = rng.random((h, w, 2)).astype(np.float16)
        for p in range(K):
            arr[f"rgb{k}_s{p}"] = arr[f"sun{p}"]
    for j in range(J):
        arr[f"sky{j}"] = np.full((h, w, 3), 0.1, np.float16)
        for k in range(K):
            arr[f"rgb{k}_y{j}"] = arr[f"sky{j}"]
    arr["cloudy"] = np.full((h, w, 3), 0.2, np.float16)
    geom = np.zeros((h, w, 9), np.float16)
    geom[..., 2] = 5.0  # points 5 m in front (relative to the camera centre)
    geom[..., 5] = -1.0  # normals facing the camera
    geom[..., 8] = 1.0
    arr["geom"] = geom
    np.savez(cdir / "v0.npz", **arr)
    meta = {"version": D.CACHE_VERSION, "name": "fake", "seed": 7, "views": ["v0"],
            "size": [w, h], "suns": suns.tolist(), "colour_suns": list(range(K)),
            "skies": J, "cloudy_scale": 1.5, "offset": 1e-4, "up": [0.0, 0.0, 1.0]}
    (cdir / "meta.json").write_text(json.dumps(meta))
    scene = Scene([View(id="v0", camera=cam, image_path=tmp_path / "none.png")], name="fake")
    return D.SceneCache(folder=tmp_path, cache=cdir, meta=meta, scene=scene)
