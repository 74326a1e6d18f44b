"""The built-in example scene: a textured box room with two pillars, rendered by ray
casting its exact mesh (seconds, no Mitsuba), with the mesh as proxy. Tests, the ULR
benchmark and ``mvframe demo`` use it when no synthetic outdoor scene is wanted."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from pydantic import Field, field_validator

from .camera import Camera
from .components import Params, Synthesizer
from .proxy import Proxy
from .scene import Scene


def parse_size(text: str) -> tuple[int, int]:
    """``"WxH"`` to ``(W, H)``, both positive."""
    try:
        w, h = (int(x) for x in text.lower().split("x"))
    except ValueError:
        raise ValueError(f"size must look like 640x480, got {text!r}") from None
    if w <= 0 or h <= 0:
        raise ValueError(f"size must be positive, got {text!r}")
    return w, h


def box_mesh(lo, hi, inward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box as 12 triangles; normals outward (or inward for a room)."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    v = np.array([[x, y, z] for z in (lo[2], hi[2]) for y in (lo[1], hi[1])
                  for x in (lo[0], hi[0])])
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    tris: list[tuple[int, int, int]] = []
    for a, b, c, d in quads:
        tris += [(a, b, c), (a, c, d)]
    f = np.array(tris)
    if inward:
        f = f[:, ::-1]
    return v, f


def room_proxy() -> Proxy:
    """The example room: 8 x 6 x 3 m, z up, two pillars."""
    parts = [box_mesh((-4, -3, 0), (4, 3, 3), inward=True),
             box_mesh((-1.2, -0.4, 0), (-0.4, 0.4, 2.2)),
             box_mesh((1.0, 0.8, 0), (1.6, 1.4, 1.2))]
    verts, faces, off = [], [], 0
    for v, f in parts:
        verts.append(v)
        faces.append(f + off)
        off += len(v)
    return Proxy(np.concatenate(verts), np.concatenate(faces))


def room_albedo(points: np.ndarray, seed: int = 0) -> np.ndarray:
    """A band-limited procedural texture of 3D position: (N, 3) -> (N, 3) linear RGB.

    Sums of oriented sinusoids (0.5 to 6 cycles per metre) so that renders at the example's
    resolutions are free of aliasing, and non-repeating so views are distinguishable.
    """
    rng = np.random.default_rng(seed)
    out = np.full((len(points), 3), 0.35)
    for _ in range(12):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        f = rng.uniform(0.5, 6.0)
        ph = rng.uniform(0, 2 * np.pi)
        amp = rng.uniform(0.02, 0.06, size=3)
        out += np.sin(2 * np.pi * f * (points @ d) + ph)[:, None] * amp
    return np.clip(out, 0.02, 1.0)


def render_room(proxy: Proxy, camera: Camera, seed: int = 0,
                painted_from: int | None = None,
                paint: tuple[float, float, float] = (0.6, 0.05, 0.04)) -> np.ndarray:
    """Ground-truth image of the room: albedo times Lambertian shading from a ceiling light
    plus ambient, view independent (so IBR can reproduce it). Faces from index
    ``painted_from`` on (objects added after the room's) get the flat albedo ``paint``."""
    origin, d = camera.rays()
    d = d.reshape(-1, 3)
    hits = proxy.intersect(origin, d)
    p = origin + d * np.where(hits.hit, hits.t, 0)[:, None]
    light = np.array([0.5, -0.5, 2.9])
    to_l = light - p
    to_l /= np.linalg.norm(to_l, axis=1, keepdims=True) + 1e-12
    shade = 0.35 + 0.65 * np.clip(np.einsum("ij,ij->i", hits.normal, to_l), 0, 1)
    albedo = room_albedo(p, seed)
    if painted_from is not None:
        albedo[hits.face >= painted_from] = paint
    img = albedo * shade[:, None]
    img[~hits.hit] = 0
    return img.reshape(camera.height, camera.width, 3).astype(np.float32)


def room_cameras(views: int, width: int, height: int, seed: int = 0) -> list[Camera]:
    """Cameras on an ellipse inside the room at eye height, looking across it, jittered."""
    rng = np.random.default_rng(seed + 1)
    cams = []
    for i in range(views):
        a = 2 * np.pi * i / views + rng.uniform(-0.05, 0.05)
        eye = np.array([3.0 * np.cos(a), 2.1 * np.sin(a), 1.5 + rng.uniform(-0.1, 0.1)])
        target = np.array([-0.6 * np.cos(a), -0.5 * np.sin(a), 1.2]) + rng.normal(0, 0.1, 3)
        cams.append(Camera.look_at(f"v{i:03d}", eye, target, (0, 0, 1), width, height,
                                   fov_x_degrees=70.0))
    return cams


def make_room_scene(out: str | Path, views: int = 12, width: int = 160, height: int = 120,
                    seed: int = 0) -> Scene:
    """Write the example room scene (images, exact proxy) to the folder ``out``."""
    from .context import RunContext
    from .paths import atomic_directory

    params = ExampleRoomParams(seed=seed, views=views, size=f"{width}x{height}")
    ctx = RunContext()
    try:
        with atomic_directory(out) as tmp:
            ExampleRoom().generate(params, tmp, ctx)
    finally:
        ctx.close()
    return Scene.load(out)

class ExampleRoomParams(Params):
    seed: int = Field(0, description="texture and camera jitter seed")
    views: int = Field(12, ge=2, description="number of views")
    size: str = Field("160x120", description="image size WxH")

    @field_validator("size")
    @classmethod
    def _size(cls, v: str) -> str:
        parse_size(v)
        return v


class ExampleRoom(Synthesizer):
    """A textured box room with two pillars and its exact mesh as proxy, rendered by ray
    casting in seconds: the built-in example for trying renderers and editors."""

    name = "example"
    summary = "textured box room with exact proxy (ray cast, seconds)"
    Params = ExampleRoomParams

    def generate(self, params: ExampleRoomParams, out: Path, ctx) -> None:
        w, h = parse_size(params.size)
        staging = ctx.scratch("example")
        proxy = room_proxy()
        cams = room_cameras(params.views, w, h, params.seed)
        scene = Scene.new(staging, cams, [staging / "placeholder.png"] * len(cams),
                          name="example-room", up=(0, 0, 1), metric_scale=1.0)
        for cam in cams:
            scene.set_image(cam.id, render_room(proxy, cam, params.seed), "srgb8")
        scene.set_proxy(proxy)
        scene.write_into(out, move_from=staging)
