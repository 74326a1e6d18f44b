"""A tiny scene for the inpaint editor: the example room with a red box against a wall,
rendered with and without the box (the truth for object removal)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvframe import Camera, Proxy, Scene
from mvframe.core.example import box_mesh, render_room, room_proxy

BOX = ((1.6, -2.999, 0.0), (2.6, -2.3, 0.9))


def make_box_room(folder: Path, views: int = 8, width: int = 160, height: int = 120,
                  exposures: list | None = None):
    """Write the scene (with box, proxy = exact mesh with box) and return
    ``(scene, truth_images, box_masks)``: truth rendered without the box. ``exposures``:
    each view's linear gain (3,) or scalar, as a camera exposed on its own would give
    (image and truth alike; default 1)."""
    room = room_proxy()
    bv, bf = box_mesh(*BOX)
    full = Proxy(np.concatenate([room.vertices, bv]),
                 np.concatenate([room.faces, bf + len(room.vertices)]))
    cams = []
    for i in range(views):
        a = np.pi * (0.15 + 0.7 * i / max(1, views - 1))  # an arc on the +y side
        eye = np.array([3.2 * np.cos(a) + 0.5, 2.0 * np.sin(a), 1.5])
        cams.append(Camera.look_at(f"v{i:03d}", eye, [2.1, -2.8, 0.6], (0, 0, 1), width,
                                   height, fov_x_degrees=75.0))
    staging = folder.parent / (folder.name + ".staging")
    scene = Scene.new(staging, cams, [staging / "x.png"] * views, name="box-room",
                      up=(0, 0, 1), metric_scale=1.0)
    truth, masks = {}, {}
    nf = len(room.faces)
    for i, cam in enumerate(cams):
        g = np.float32(1.0) if exposures is None else np.asarray(exposures[i], np.float32)
        scene.set_image(cam.id, render_room(full, cam, 0, painted_from=nf) * g, "srgb16")
        truth[cam.id] = render_room(room, cam, 0) * g
        o, d = cam.rays()
        masks[cam.id] = (full.intersect(o, d.reshape(-1, 3)).face >= nf).reshape(height, width)
    scene.set_proxy(full)
    scene.save(folder)
    return Scene.load(folder), truth, masks
