"""Procedural textures from the seed: paving, plaster and brick, stone, wood, bark, fabric.

Each texture covers a whole surface (no tiling), carries multi-octave noise down to the
texel so that SfM finds features everywhere, and is returned as float32 linear RGB
(H, W, 3) in [0, 1] (albedo). :func:`write_texture` stores it as an sRGB PNG, which is how
Mitsuba's ``bitmap`` texture reads it (``raw`` false: sRGB-decoded).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from mvframe import imageio


def value_noise(rng: np.random.Generator, h: int, w: int, octaves: int = 6,
                base_cells: int = 4, persistence: float = 0.55) -> np.ndarray:
    """Fractal value noise (H, W) float32 with zero mean and unit-ish amplitude: random
    grids of growing resolution, bicubically upsampled and summed."""
    out = np.zeros((h, w), dtype=np.float32)
    amp, total = 1.0, 0.0
    cells = base_cells
    for _ in range(octaves):
        gh = max(2, int(round(cells * h / max(h, w))) + 1)
        gw = max(2, int(round(cells * w / max(h, w))) + 1)
        g = rng.standard_normal((gh, gw)).astype(np.float32)
        out += amp * cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= persistence
        cells *= 2
        if cells > max(h, w):
            break
    return out / total


def _tint(base, variation: np.ndarray, strength: float) -> np.ndarray:
    """Base colour (3,) modulated multiplicatively by a noise field (H, W)."""
    f = np.exp(strength * variation)[..., None]
    return np.clip(np.asarray(base, dtype=np.float32) * f, 0.0, 1.0)


def paving(rng: np.random.Generator, h: int, w: int, stone_px: float) -> np.ndarray:
    """Paving stones in running bond: per-stone colour, dark joints, fine grain."""
    base = np.array(rng.choice([[0.30, 0.28, 0.26], [0.36, 0.33, 0.29], [0.26, 0.27, 0.28]]))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    sh = stone_px * rng.uniform(0.5, 0.8)
    row = np.floor(yy / sh)
    xs = xx / stone_px + 0.5 * (row % 2)
    col = np.floor(xs)
    ids = (row * 7919 + col).astype(np.int64)
    uniq, inv = np.unique(ids, return_inverse=True)
    per_stone = rng.normal(0, 1, size=(len(uniq), 3)).astype(np.float32)[inv.reshape(h, w)]
    fx, fy = xs - col, yy / sh - row
    joint_w = 0.06
    joint = (np.minimum(fx, 1 - fx) < joint_w * sh / stone_px) | (np.minimum(fy, 1 - fy) < joint_w)
    img = base * np.exp(0.12 * per_stone + 0.25 * value_noise(rng, h, w, 8, 8)[..., None])
    img = img * np.exp(0.08 * rng.standard_normal((h, w, 1)).astype(np.float32))
    img[joint] *= 0.45
    return np.clip(img, 0, 1).astype(np.float32)


def plaster(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """A painted facade: pastel base colour, large stains, fine grain."""
    hue = rng.uniform(0, 1)
    base = np.array(_pastel(hue, rng))
    n = 0.35 * value_noise(rng, h, w, 3, 3) + 0.25 * value_noise(rng, h, w, 8, 16)
    img = _tint(base, n, 1.0)
    streaks = cv2.resize(rng.standard_normal((4, w // 4 + 1)).astype(np.float32), (w, h),
                         interpolation=cv2.INTER_CUBIC)
    img = img * np.exp(0.08 * streaks)[..., None]
    return np.clip(img * np.exp(0.05 * rng.standard_normal((h, w, 1))), 0, 1).astype(np.float32)


def brick(rng: np.random.Generator, h: int, w: int, brick_px: float) -> np.ndarray:
    """Brick in running bond, per-brick colour, light mortar."""
    base = np.array(rng.choice([[0.45, 0.18, 0.10], [0.50, 0.30, 0.20], [0.38, 0.22, 0.16]]))
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    bh = brick_px / 3.0
    row = np.floor(yy / bh)
    xs = xx / brick_px + 0.5 * (row % 2)
    col = np.floor(xs)
    ids = (row * 104729 + col).astype(np.int64)
    uniq, inv = np.unique(ids, return_inverse=True)
    per = rng.normal(0, 1, size=(len(uniq), 3)).astype(np.float32)[inv.reshape(h, w)]
    img = base * np.exp(0.15 * per + 0.2 * value_noise(rng, h, w, 8, 16)[..., None])
    fx, fy = xs - col, yy / bh - row
    mortar = (np.minimum(fx, 1 - fx) * brick_px < 1.2) | (np.minimum(fy, 1 - fy) * bh < 1.2)
    grain = np.exp(0.1 * rng.standard_normal((int(mortar.sum()), 1)))
    img[mortar] = np.array([0.55, 0.53, 0.50]) * grain
    return np.clip(img, 0, 1).astype(np.float32)


def stone(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Light stone (sills, steps, trims): grey with grain and mottling."""
    base = np.array([0.55, 0.53, 0.49]) * rng.uniform(0.8, 1.1)
    n = 0.3 * value_noise(rng, h, w, 8, 6) + 0.15 * rng.standard_normal((h, w))
    return _tint(base, n.astype(np.float32), 1.0).astype(np.float32)


def wood(rng: np.random.Generator, h: int, w: int, base=None) -> np.ndarray:
    """Wood planks: grain stretched along the texture's u axis."""
    base = np.array(base if base is not None else [0.35, 0.20, 0.10]) * rng.uniform(0.8, 1.2)
    g = rng.standard_normal((h, max(2, w // 32))).astype(np.float32)
    grain = cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    n = 0.25 * grain + 0.15 * value_noise(rng, h, w, 6, 4)
    return _tint(base, n, 1.0).astype(np.float32)


def bark(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Tree bark: dark brown, grain along v."""
    g = rng.standard_normal((max(2, h // 16), w)).astype(np.float32)
    grain = cv2.resize(g, (w, h), interpolation=cv2.INTER_CUBIC)
    return _tint([0.18, 0.12, 0.08], 0.4 * grain + 0.2 * value_noise(rng, h, w, 6, 4),
                 1.0).astype(np.float32)


def fabric(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """Clothing: a random saturated colour with weave noise."""
    base = np.array(_pastel(rng.uniform(0, 1), rng)) * rng.uniform(0.3, 0.8)
    n = 0.2 * value_noise(rng, h, w, 5, 4) + 0.1 * rng.standard_normal((h, w))
    return _tint(base, n.astype(np.float32), 1.0).astype(np.float32)


def _pastel(hue: float, rng: np.random.Generator) -> tuple[float, float, float]:
    """A muted linear-RGB colour of the given hue (facade paint)."""
    s = rng.uniform(0.15, 0.45)
    v = rng.uniform(0.45, 0.75)
    rgb = cv2.cvtColor(np.array([[[hue * 360, s, v]]], dtype=np.float32), cv2.COLOR_HSV2RGB)
    lin = imageio.srgb_to_linear(rgb[0, 0])
    return float(lin[0]), float(lin[1]), float(lin[2])


def write_texture(path: Path, albedo: np.ndarray) -> None:
    """Store a linear albedo texture (H, W, 3) as an 8-bit sRGB PNG (what Mitsuba reads)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(imageio.to_uint8(albedo)).save(path)
