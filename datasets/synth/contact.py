"""A contact sheet of one view's ground truth: composite, sun/sky/cloudy layers, object-free
composite, depth, normals, instances and shadow masks, as one labelled PNG."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from PIL import Image

from mvframe import Scene, imageio

from .outdoor import read_depth, read_instances, read_normals


def _u8(img: np.ndarray) -> np.ndarray:
    return imageio.to_uint8(np.clip(img, 0, None))


def contact_sheet(scene_dir: Path, out: Path, view: str | None = None, tile_width: int = 160,
                  columns: int = 5) -> Path:
    """Write a labelled grid of the ground-truth images of ``view`` (default the first)."""
    scene_dir = Path(scene_dir)
    scene = Scene.load(scene_dir)
    v = scene.view(view) if view else scene.views[0]
    gt = scene_dir / "gt"
    syn = scene.metadata["synth"]
    tiles: list[tuple[str, np.ndarray]] = [("composite sun_00+sky_00", _u8(v.image()))]
    for s in syn["suns"][:4]:
        img = imageio.read_image(gt / "layers" / s["name"] / f"{v.id}.exr")
        tiles.append((f"{s['name']} az{s['azimuth_deg']:.0f} el{s['elevation_deg']:.0f}",
                      _u8(img)))
    for s in syn["skies"][:2]:
        img = imageio.read_image(gt / "layers" / s["name"] / f"{v.id}.exr")
        tiles.append((f"{s['name']} T{s['turbidity']:.1f} (x4)", _u8(4 * img)))
    tiles.append(("cloudy", _u8(imageio.read_image(gt / "layers" / "cloudy" / f"{v.id}.exr"))))
    p = gt / "composite_noobj" / f"{v.id}.exr"
    if p.exists():
        tiles.append(("without removable objects", _u8(imageio.read_image(p))))
    d = read_depth(gt / "depth" / f"{v.id}.exr")
    fin = np.isfinite(d)
    dn = np.zeros_like(d)
    if fin.any():
        lo, hi = np.percentile(d[fin], [1, 99])
        dn[fin] = np.clip((d[fin] - lo) / max(hi - lo, 1e-6), 0, 1)
    dc = cv2.applyColorMap((255 * (1 - dn)).astype(np.uint8), cv2.COLORMAP_VIRIDIS)[..., ::-1]
    dc[~fin] = 0
    tiles.append(("depth", dc))
    n = read_normals(gt / "normals" / f"{v.id}.exr")
    tiles.append(("normals", np.round((n * 0.5 + 0.5) * 255 * (np.abs(n).sum(-1, keepdims=True)
                                                                > 0)).astype(np.uint8)))
    ids = read_instances(gt / "instance" / f"{v.id}.png")
    rng = np.random.default_rng(0)
    lut = rng.integers(40, 255, size=(max(int(ids.max()) + 1, 1), 3)).astype(np.uint8)
    lut[0] = 0
    tiles.append(("instances", lut[ids]))
    m = v.mask("removable")
    tiles.append(("mask: removable", np.repeat((m * 255).astype(np.uint8)[..., None], 3, 2)))
    for s in syn["suns"][:2]:
        sm = imageio.read_mask(gt / "shadow" / s["name"] / f"{v.id}.png")
        tiles.append((f"sunlit {s['name']}", np.repeat((sm * 255).astype(np.uint8)[..., None],
                                                       3, 2)))
    h0, w0 = tiles[0][1].shape[:2]
    th = int(round(tile_width * h0 / w0))
    rows = (len(tiles) + columns - 1) // columns
    label_h = 14
    sheet = np.full((rows * (th + label_h), columns * tile_width, 3), 255, np.uint8)
    for k, (label, img) in enumerate(tiles):
        r, c = divmod(k, columns)
        y, x = r * (th + label_h), c * tile_width
        sheet[y + label_h:y + label_h + th, x:x + tile_width] = cv2.resize(
            img, (tile_width, th), interpolation=cv2.INTER_AREA)
        cv2.putText(sheet, label, (x + 2, y + 11), cv2.FONT_HERSHEY_SIMPLEX, 0.33, (0, 0, 0), 1,
                    cv2.LINE_AA)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    # a 256-colour palette keeps the sheet small enough to live in the repository
    Image.fromarray(sheet).quantize(256, method=Image.Quantize.MEDIANCUT).save(out,
                                                                               optimize=True)
    return out
