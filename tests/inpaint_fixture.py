"""A tiny scene for the inpaint editor: the example room with a red box against a wall,
rendered with and without the box (the truth for object removal)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from mvframe import Camera, Proxy, Scene
from mvframe.core.example import box_mesh, room_albedo, room_proxy

BOX = ((1.6, -2.999, 0.0), (2.6, -2.3, 0.9))


def _render(proxy: Proxy, n_room_faces: int, cam: Camera) -> np.ndarray:
    origin, d = cam.rays()
    d = d.reshape(-1, 3)
    hits = proxy.intersect(origin, d)
    p = origin + d * np.where(hits.hit, hits.t, 0)[:, None]
    light = np.array([0.5, -0.5, 2.9])
    to_l = light - p
    to_l /= np.linalg.norm(to_l, axis=1, keepdims=True) + 1e-12
    shade = 0.35 + 0.65 * np.clip(np.einsum("ij,ij->i", hits.normal, to_l), 0, 1)
    albedo = room_albedo(p, 0)
    albedo[hits.face >= n_room_faces] = (0.6, 0.05, 0.04)
    img = albedo * shade[:, None]
    img[~hits.hit] = 0
    return img.reshape(cam.height, cam.width, 3).astype(np.float32)


def make_box_room(folder: Path, views: int = 8, width: int = 160, height: int = 120):
    """Write the scene (with box, proxy = exact mesh with box) and return
    ``(scene, truth_images, box_masks)``: truth rendered without the box."""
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
    for cam in cams:
        scene.set_image(cam.id, _render(full, nf, cam), "srgb16")
        truth[cam.id] = _render(room, nf, cam)
        o, d = cam.rays()
        masks[cam.id] = (full.intersect(o, d.reshape(-1, 3)).face >= nf).reshape(height, width)
    scene.set_proxy(full)
    scene.save(folder)
    return Scene.load(folder), truth, masks
