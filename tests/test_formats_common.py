"""Fixture builders shared by the tests of the capture formats (no tests of its own):
small synthetic rigs written as COLMAP models, transforms.json files and SIBR folders."""

from __future__ import annotations

import os
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import mvframe
from mvframe import Camera, imageio
from mvframe_datasets.formats import colmap_io

REPO = Path(__file__).resolve().parents[1]
REAL = REPO.parent / "shared" / "data" / "real"
MVFRAME = str(Path(sys.executable).with_name("mvframe"))


@dataclass
class Rig:
    cameras: list[Camera]
    names: list[str]
    points: np.ndarray  # (P, 3)


def make_rig(n: int = 5, width: int = 40, height: int = 30, seed: int = 0) -> Rig:
    """``n`` pinhole cameras on an arc looking at the origin, and points near the origin."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        a = 0.3 * i
        eye = np.array([4 * np.sin(a), 0.5 + 0.1 * i, -4 * np.cos(a)])
        c = Camera.look_at(f"v{i:02d}", eye, [0, 0, 0], [0, 1, 0], width, height, 55.0)
        cams.append(c.model_copy(update={"cx": width / 2 + 0.3 * i, "cy": height / 2 - 0.2,
                                         "fy": c.fx * 1.01}))
    return Rig(cams, [f"v{i:02d}.png" for i in range(n)], rng.uniform(-1, 1, (60, 3)))


def write_images(folder: Path, rig: Rig, seed: int = 0) -> None:
    """Random 8-bit sRGB PNGs of the rig's sizes."""
    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    for c, n in zip(rig.cameras, rig.names, strict=True):
        img = rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8)
        imageio.write_image(folder / n, imageio.srgb_to_linear(img / 255.0), "srgb8")


def rig_model(rig: Rig, models: list[tuple[str, tuple]] | None = None):
    """COLMAP cameras/images/points of a rig (PINHOLE unless ``models`` gives
    ``(model, params)`` per camera), observations = exact projections."""
    cams, images, tracks = [], [], [[] for _ in rig.points]
    for i, (c, name) in enumerate(zip(rig.cameras, rig.names, strict=True)):
        model, params = (models[i] if models else ("PINHOLE", (c.fx, c.fy, c.cx, c.cy)))
        cams.append(colmap_io.ColmapCamera(i + 1, model, c.width, c.height,
                                           np.array(params, dtype=np.float64)))
        uv, z = c.project(rig.points)
        ok = np.flatnonzero((z > 0) & c.in_image(uv))
        for j, k in enumerate(ok):
            tracks[k].append((i + 1, j))
        images.append(colmap_io.ColmapImage(i + 1, colmap_io.rotation_to_qvec(c.R),
                                            np.asarray(c.t), i + 1, name, uv[ok],
                                            ok.astype(np.int64) + 1))
    pts = colmap_io.ColmapPoints(np.arange(1, len(rig.points) + 1), rig.points,
                                 np.full((len(rig.points), 3), 128, np.uint8),
                                 np.zeros(len(rig.points)))
    return cams, images, pts, [np.array(t, dtype=np.int64).reshape(-1, 2) for t in tracks]


def write_colmap_project(root: Path, rig: Rig, binary: bool = False, models=None) -> Path:
    """``root/images`` + ``root/sparse/0`` for a rig; returns ``root``."""
    write_images(root / "images", rig)
    cams, images, pts, tracks = rig_model(rig, models)
    writer = colmap_io.write_model_binary if binary else colmap_io.write_model_text
    writer(root / "sparse" / "0", cams, images, pts, tracks)
    return root


def load(adapter_cls, path: Path, tmp: Path, **params) -> mvframe.Scene:
    """Import through the Python API: load into staging, save, load the saved scene."""
    a = adapter_cls()
    scene = a.load(Path(path), a.Params(**params), tmp / "staging", mvframe.RunContext())
    out = tmp / "scene"
    scene.save(out)
    return mvframe.Scene.load(out)


def assert_same_cameras(a: list[Camera], b: list[Camera], tol: float = 1e-9) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert (x.width, x.height) == (y.width, y.height)
        assert np.allclose([x.fx, x.fy, x.cx, x.cy], [y.fx, y.fy, y.cx, y.cy], atol=tol,
                           rtol=0)
        assert np.abs(x.R - y.R).max() <= tol
        assert np.abs(x.t - y.t).max() <= tol


def run_cli(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, MVFRAME_THREADS="1")
    return subprocess.run([MVFRAME, *map(str, args)], capture_output=True, text=True, env=env,
                          timeout=300)
