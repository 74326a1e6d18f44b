"""The procedural outdoor world: a street or a courtyard of facades (windows, doors, steps,
balconies), trees and a pergola (thin occluders), parked cars and people (the removable
objects), their materials and textures, and the camera path, all drawn from one seed.

World frame: right-handed, +z up, metres, ground at z = 0. See docs/synthetic.md.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from mvframe import Camera

from . import textures as tx
from .meshes import (
    MeshBuilder,
    Part,
    box_mesh,
    cylinder_mesh,
    leaf_cloud,
    merge,
    prism_mesh,
    rotation_z,
)

UP = np.array([0.0, 0.0, 1.0])


@dataclass
class Material:
    """A Mitsuba material: ``kind`` is ``diffuse`` (optionally ``twosided``), ``plastic``
    (glossy: car paint, window glass) or ``glass`` (thin dielectric: car windows);
    ``texture`` an albedo image (H, W, 3) or None for the flat ``color``."""

    kind: str
    color: tuple[float, float, float] = (0.5, 0.5, 0.5)
    texture: np.ndarray | None = None
    twosided: bool = False


@dataclass
class Layout:
    """Everything the renderer and the ground truth need about one generated world."""

    variant: str
    parts: list[Part]
    materials: dict[str, Material]
    cameras: list[Camera]
    info: dict[str, Any] = field(default_factory=dict)


class _World:
    """Collects parts and materials while the layout is drawn."""

    def __init__(self, rng: np.random.Generator, tex_scale: float):
        self.rng = rng
        self.tex_scale = tex_scale
        self.parts: list[Part] = []
        self.materials: dict[str, Material] = {}
        self.count: dict[str, int] = {}

    def name(self, kind: str) -> str:
        k = self.count.get(kind, 0)
        self.count[kind] = k + 1
        return f"{kind}_{k:02d}"

    def px(self, n: float) -> int:
        """A texture size in pixels, scaled with the output size (at least 32)."""
        return max(32, int(round(n * self.tex_scale)))

    def texture(self, name: str, kind: str, metres: tuple[float, float], px_per_m: float,
                **kw) -> str:
        """Register a textured diffuse material covering ``metres`` (u, v) extent."""
        w = min(self.px(metres[0] * px_per_m), self.px(2048))
        h = min(self.px(metres[1] * px_per_m), self.px(2048))
        rng = self.rng
        if kind == "paving":
            img = tx.paving(rng, h, w, stone_px=max(4.0, 0.3 * w / metres[0]))
        elif kind == "asphalt":
            img = tx.stone(rng, h, w) * np.array([0.35, 0.35, 0.37], dtype=np.float32)
        elif kind == "brick":
            img = tx.brick(rng, h, w, brick_px=max(6.0, 0.25 * w / metres[0]))
        elif kind == "plaster":
            img = tx.plaster(rng, h, w)
        elif kind == "stone":
            img = tx.stone(rng, h, w)
        elif kind == "wood":
            img = tx.wood(rng, h, w, **kw)
        elif kind == "bark":
            img = tx.bark(rng, h, w)
        elif kind == "fabric":
            img = tx.fabric(rng, h, w)
        else:
            raise ValueError(kind)
        self.materials[name] = Material("diffuse", texture=img)
        return name

    def add(self, builder: MeshBuilder, kind: str, removable: bool = False) -> str:
        nm = self.name(kind)
        self.parts += builder.parts(nm, kind, removable)
        return nm


# -- facades ---------------------------------------------------------------------------------
def _facade(w: _World, origin, along, out, width: float, height: float, depth: float,
            door: bool) -> None:
    """A building whose street facade starts at ``origin`` and runs ``width`` metres along
    the unit axis ``along``; ``out`` points from the facade to the street. Windows are
    recessed holes with frames, glass and sills; a door with steps; some balconies."""
    rng = w.rng
    origin, along, out = (np.asarray(a, dtype=np.float64) for a in (origin, along, out))

    def to_world(s, d, z):
        return origin + s * along + d * out + z * UP

    def box(b: MeshBuilder, lo, hi, mat: str, scale=(1.0, 1.0)) -> None:
        a, c = to_world(*lo), to_world(*hi)
        b.box(np.minimum(a, c), np.maximum(a, c), mat, uv_scale=scale, uv_origin=origin)

    fid = w.count.get("facade", 0)
    wall = w.texture(f"facade{fid}", "brick" if rng.random() < 0.35 else "plaster",
                     (width, height), 60)
    trim = w.texture(f"trim{fid}", "stone", (width, height), 40)
    doorm = w.texture(f"door{fid}", "wood", (2.0, 3.0), 100)
    if "window_glass" not in w.materials:
        w.materials["window_glass"] = Material("plastic", color=(0.02, 0.025, 0.03))
        w.materials["metal"] = Material("diffuse", color=(0.06, 0.06, 0.065))
    b = MeshBuilder()
    t_wall = 0.3
    floors = max(2, int(height // 3.0))
    fh = height / floors
    bays = max(1, int(width // 2.6))
    bw = width / bays
    ww, wh, sill = bw * rng.uniform(0.38, 0.55), fh * rng.uniform(0.42, 0.55), fh * 0.3
    holes = []  # (s0, s1, z0, z1, kind)
    door_bay = int(rng.integers(bays)) if door else -1
    n_steps = int(rng.integers(1, 4)) if door else 0
    for f in range(floors):
        for k in range(bays):
            sc = (k + 0.5) * bw
            if f == 0 and k == door_bay:
                dw, dh = rng.uniform(1.0, 1.4), rng.uniform(2.1, 2.4)
                z0 = n_steps * 0.16
                holes.append((sc - dw / 2, sc + dw / 2, z0, z0 + dh, "door"))
            elif f == 0:
                sw = min(bw - 0.4, ww * 1.6)
                holes.append((sc - sw / 2, sc + sw / 2, 0.6, min(fh - 0.4, 2.6), "window"))
            else:
                z0 = f * fh + sill
                holes.append((sc - ww / 2, sc + ww / 2, z0, z0 + wh, "window"))
                if rng.random() < 0.3:
                    _balcony(b, box, f * fh, sc, ww + 0.6, rng.uniform(0.8, 1.1), trim)
    # the wall slab minus the holes, as vertical strips (s) of z-intervals
    cuts = sorted({0.0, width, *[h[0] for h in holes], *[h[1] for h in holes]})
    for s0, s1 in zip(cuts[:-1], cuts[1:], strict=False):
        mid = (s0 + s1) / 2
        zs = sorted((h[2], h[3]) for h in holes if h[0] < mid < h[1])
        z = 0.0
        for z0, z1 in [*zs, (height, height)]:
            if z0 > z + 1e-6:
                box(b, (s0, -t_wall, z), (s1, 0.0, z0), wall, (width, height))
            z = max(z, z1)
    box(b, (0.0, -depth, 0.0), (width, -t_wall, height), wall, (width, height))  # body
    box(b, (-0.05, -0.0, height - 0.35), (width + 0.05, 0.3, height), trim, (width, height))
    for s0, s1, z0, z1, kind in holes:
        if kind == "door":
            box(b, (s0, -t_wall, z0), (s1, -t_wall + 0.06, z1), doorm, (2.0, 3.0))
            for k in range(1, n_steps + 1):
                box(b, (s0 - 0.25, 0.0, 0.0), (s1 + 0.25, (n_steps - k + 1) * 0.3, k * 0.16),
                    trim, (width, height))
            continue
        box(b, (s0, -t_wall, z0), (s1, -t_wall + 0.02, z1), "window_glass")
        fw = 0.05
        for lo, hi in (((s0, z0), (s0 + fw, z1)), ((s1 - fw, z0), (s1, z1)),
                       ((s0, z0), (s1, z0 + fw)), ((s0, z1 - fw), (s1, z1)),
                       (((s0 + s1) / 2 - fw / 2, z0), ((s0 + s1) / 2 + fw / 2, z1))):
            box(b, (lo[0], -t_wall + 0.02, lo[1]), (hi[0], -t_wall + 0.08, hi[1]), "metal")
        box(b, (s0 - 0.05, 0.0, z0 - 0.06), (s1 + 0.05, 0.06, z0), trim, (width, height))
    w.add(b, "facade")


def _balcony(b: MeshBuilder, box, z_floor: float, sc: float, bw: float, bd: float,
             trim: str) -> None:
    """A balcony slab with a railing of thin posts (thin occluders)."""
    s0, s1 = sc - bw / 2, sc + bw / 2
    box(b, (s0, 0.0, z_floor - 0.15), (s1, bd, z_floor), trim)
    post = 0.025
    for s in np.arange(s0 + 0.05, s1 - 0.04, 0.14):
        box(b, (s, bd - 0.06, z_floor), (s + post, bd - 0.06 + post, z_floor + 1.0), "metal")
    for d in np.arange(0.1, bd - 0.06, 0.14):
        for s in (s0 + 0.05, s1 - 0.05 - post):
            box(b, (s, d, z_floor), (s + post, d + post, z_floor + 1.0), "metal")
    box(b, (s0 + 0.03, bd - 0.08, z_floor + 1.0), (s1 - 0.03, bd - 0.02, z_floor + 1.05), "metal")
    for s in (s0 + 0.03, s1 - 0.09):
        box(b, (s, 0.0, z_floor + 1.0), (s + 0.06, bd - 0.02, z_floor + 1.05), "metal")


# -- occluders and removable objects ------------------------------------------------------------
def _tree(w: _World, x: float, y: float) -> None:
    rng = w.rng
    h = rng.uniform(2.4, 3.2)
    r = rng.uniform(1.2, 1.9)
    b = MeshBuilder()
    barkm = "bark" if "bark" in w.materials else w.texture("bark", "bark", (1.0, 4.0), 60)
    v, f = cylinder_mesh((x, y), rng.uniform(0.11, 0.17), 0.0, h + 0.6 * r, 8)
    b.add(v, f, barkm, uv_scale=(1.0, 4.0))
    leafm = f"leaves{w.count.get('tree', 0)}"
    g = rng.uniform(0.6, 1.0)
    w.materials[leafm] = Material("diffuse", color=(0.05 * g, 0.16 * g, 0.03 * g), twosided=True)
    v, f = leaf_cloud(rng, (x, y, h + 0.8 * r), (r, r, 0.8 * r), int(rng.integers(900, 1400)),
                      0.14)
    b.add(v, f, leafm, uv=np.zeros((len(v), 2)))
    w.add(b, "tree")


def _pergola(w: _World, x0: float, y0: float, lx: float, ly: float) -> None:
    """Posts, two beams along x and thin slats along y: stripes of shadow."""
    rng = w.rng
    h = rng.uniform(2.5, 2.8)
    woodm = w.texture("pergola_wood", "wood", (lx, ly), 120, base=[0.30, 0.22, 0.15])
    b = MeshBuilder()
    p = 0.12
    for x in (x0, x0 + lx - p):
        for y in (y0, y0 + ly - p):
            b.box((x, y, 0.0), (x + p, y + p, h), woodm, uv_scale=(lx, ly))
    for y in (y0, y0 + ly - p):
        b.box((x0 - 0.2, y, h - 0.22), (x0 + lx + 0.2, y + p, h), woodm, uv_scale=(lx, ly))
    gap = rng.uniform(0.28, 0.4)
    for x in np.arange(x0, x0 + lx, gap):
        b.box((x, y0 - 0.25, h), (x + 0.05, y0 + ly + 0.25, h + 0.15), woodm, uv_scale=(lx, ly))
    w.add(b, "pergola")


def _car(w: _World, x: float, y: float, yaw: float) -> None:
    rng = w.rng
    length, width = rng.uniform(3.9, 4.6), rng.uniform(1.7, 1.9)
    k = w.count.get("car", 0)
    paint = f"car_paint{k}"
    hue = rng.choice([[0.5, 0.02, 0.02], [0.03, 0.08, 0.3], [0.6, 0.6, 0.62], [0.02, 0.02, 0.02],
                      [0.1, 0.25, 0.1], [0.7, 0.5, 0.05]])
    w.materials[paint] = Material("plastic", color=tuple(float(c) for c in hue))
    w.materials.setdefault("car_glass", Material("glass"))
    w.materials.setdefault("tyre", Material("diffuse", color=(0.02, 0.02, 0.02)))
    b = MeshBuilder()
    hl, hw = length / 2, width / 2
    v, f = box_mesh((-hl, -hw, 0.3), (hl, hw, 0.95))
    b.add(v, f, paint, uv=np.zeros((len(v), 2)))
    c0, c1 = rng.uniform(-0.9, -0.6), rng.uniform(0.6, 1.0)
    prof = np.array([[c0 - 0.5, 0.95], [c1 + 0.4, 0.95], [c1, 1.45], [c0 + 0.15, 1.45]])
    v, f = prism_mesh(prof, -hw + 0.08, hw - 0.08)
    b.add(v, f, "car_glass", uv=np.zeros((len(v), 2)))
    ang = np.linspace(0, 2 * np.pi, 10, endpoint=False)
    wheel = np.column_stack([np.cos(ang), np.sin(ang)]) * 0.32
    for wx in (-hl + 0.75, hl - 0.75):
        for y0, y1 in ((-hw - 0.02, -hw + 0.2), (hw - 0.2, hw + 0.02)):
            v, f = prism_mesh(wheel + [wx, 0.32], y0, y1)
            b.add(v, f, "tyre", uv=np.zeros((len(v), 2)))
    _place(b, x, y, yaw)
    w.add(b, "car", removable=True)


def _person(w: _World, x: float, y: float, yaw: float, z: float = 0.0) -> None:
    rng = w.rng
    s = rng.uniform(1.6, 1.85) / 1.75
    k = w.count.get("person", 0)
    top = w.texture(f"shirt{k}", "fabric", (1.0, 1.0), 64)
    legs = w.texture(f"trousers{k}", "fabric", (1.0, 1.0), 64)
    w.materials.setdefault("skin", Material("diffuse", color=(0.45, 0.3, 0.22)))
    b = MeshBuilder()
    for y0 in (-0.17, 0.03):
        b.box((-0.07 * s, y0 * s, 0.0), (0.07 * s, (y0 + 0.14) * s, 0.85 * s), legs)
    b.box((-0.11 * s, -0.2 * s, 0.85 * s), (0.11 * s, 0.2 * s, 1.45 * s), top)
    for y0 in (-0.3, 0.21):
        b.box((-0.05 * s, y0 * s, 0.85 * s), (0.05 * s, (y0 + 0.09) * s, 1.42 * s), top)
    b.box((-0.04 * s, -0.05 * s, 1.45 * s), (0.04 * s, 0.05 * s, 1.52 * s), "skin")
    v, f = cylinder_mesh((0.0, 0.0), 0.1 * s, 1.52 * s, 1.75 * s, 8)
    b.add(v, f, "skin", uv=np.zeros((len(v), 2)))
    _place(b, x, y, yaw, z)
    w.add(b, "person", removable=True)


def _place(b: MeshBuilder, x: float, y: float, yaw: float, z: float = 0.0) -> None:
    """Rotate a builder's pieces by ``yaw`` about +z and move them to (x, y, z)."""
    R = rotation_z(yaw)
    b.pieces = [(v @ R.T + [x, y, z], f, uv, m) for v, f, uv, m in b.pieces]


# -- the two worlds ---------------------------------------------------------------------------
def _row(w: _World, start: float, end: float, y: float, out_y: float,
         h_range: tuple[float, float]) -> None:
    """A row of buildings along x between ``start`` and ``end`` with facades at ``y``,
    on the +y side of it when ``out_y`` > 0, else on the -y side."""
    rng = w.rng
    x = start
    while x < end - 1.0:
        bw = min(rng.uniform(6.0, 11.0), end - x)
        if end - x - bw < 4.0:
            bw = end - x
        h = rng.uniform(*h_range)
        setback = rng.uniform(-0.25, 0.25)
        if out_y > 0:  # building on the +y side, facing -y
            _facade(w, (x, y + setback, 0.0), (1, 0, 0), (0, -1, 0), bw, h, 9.0, True)
        else:
            _facade(w, (x, y - setback, 0.0), (1, 0, 0), (0, 1, 0), bw, h, 9.0, True)
        x += bw


def street(w: _World, views: int, size: tuple[int, int], fov: float) -> tuple[list, dict]:
    """A street along x between two rows of buildings; cameras walk along the -y side and
    look across at the +y side where the trees, the pergola, cars and people are."""
    rng = w.rng
    half_w = rng.uniform(5.0, 7.0)
    path = float(np.clip(0.9 * (views - 1), 2.0, 30.0))
    length = max(30.0, path + 16.0)
    walk = 2.6
    # ground: asphalt street plus raised paved sidewalks
    g = MeshBuilder()
    asph = w.texture("asphalt", "asphalt", (length + 20, 2 * half_w + 20), 40)
    g.box((-length / 2 - 10, -half_w - 10, -0.2), (length / 2 + 10, half_w + 10, 0.0), asph,
          uv_scale=(length + 20, 2 * half_w + 20), uv_origin=(-length / 2 - 10, -half_w - 10, 0))
    for side in (-1, 1):
        pav = w.texture(f"sidewalk{(side + 1) // 2}", "paving", (length, walk), 120)
        y0, y1 = sorted((side * (half_w - walk), side * (half_w + 0.4)))
        g.box((-length / 2, y0, 0.0), (length / 2, y1, 0.12), pav, uv_scale=(length, walk),
              uv_origin=(-length / 2, y0, 0.0))
    w.add(g, "ground")
    _row(w, -length / 2, length / 2, half_w, 1, (8.0, 15.0))
    _row(w, -length / 2, length / 2, -half_w, -1, (7.0, 14.0))
    # occluders and removable objects on the +y side, within the cameras' view
    span = path / 2 + 4.0
    px = rng.uniform(-span, span - 4.0)
    _pergola(w, px, half_w - walk + 0.2, rng.uniform(3.0, 4.5), walk - 0.4)
    for tx_ in rng.uniform(-span - 3, span + 3, size=int(rng.integers(2, 4))):
        if abs(tx_ - px - 2) > 3.5:
            _tree(w, float(tx_), half_w - walk + 0.6)
    cx = -span + rng.uniform(0.0, 3.0)
    while cx <= span:  # parked cars along the +y curb, 5.5-9 m apart
        _car(w, float(cx), half_w - walk - 1.2, float(rng.choice([0, np.pi]) +
             rng.normal(0, 0.03)))
        cx += rng.uniform(5.5, 9.0)
    for _ in range(int(rng.integers(2, 4)) + int(path // 8)):
        _person(w, float(rng.uniform(-span + 1, span - 1)),
                float(rng.uniform(half_w - walk + 0.4, half_w - 0.6)), float(rng.uniform(0, 6.28)),
                z=0.12)
    # cameras: a walk along x at eye height, looking across and slightly forward
    cams = []
    y_cam = -half_w + rng.uniform(2.0, 3.0)
    for i in range(views):
        x = -path / 2 + path * i / max(1, views - 1) + rng.normal(0, 0.08)
        eye = np.array([x, y_cam + rng.normal(0, 0.08), 1.6 + rng.normal(0, 0.04)])
        yaw = np.radians(90 - rng.uniform(25, 45))
        pitch = np.radians(rng.uniform(0, 6))
        fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
        cams.append(_camera(i, eye, fwd, size, fov, rng))
    # the composited sun shines from the cameras' side (-y) onto the facades they look at
    return cams, {"street_half_width": half_w, "length": length,
                  "first_sun_azimuth": (200.0, 340.0), "first_sun_elevation": (30.0, 55.0)}


def courtyard(w: _World, views: int, size: tuple[int, int], fov: float) -> tuple[list, dict]:
    """A square courtyard closed by four facades; cameras walk an arc and look across."""
    rng = w.rng
    s = rng.uniform(18.0, 24.0)
    h = s / 2
    g = MeshBuilder()
    pav = w.texture("courtyard_tiles", "paving", (s, s), 70)
    g.box((-h - 12, -h - 12, -0.2), (h + 12, h + 12, 0.0), pav, uv_scale=(s, s),
          uv_origin=(-h, -h, 0.0))
    w.add(g, "ground")
    for k in range(4):
        ang = k * np.pi / 2
        R = rotation_z(ang)
        out = R @ np.array([0.0, -1.0, 0.0])
        along = R @ np.array([1.0, 0.0, 0.0])
        origin = R @ np.array([-h, h, 0.0])
        _facade(w, origin, along, out, s, rng.uniform(7.0, 13.0), 9.0, k % 2 == 0)
    _pergola(w, rng.uniform(-h + 1, -1.0), rng.uniform(1.0, h - 4.0), rng.uniform(3.0, 4.5),
             rng.uniform(2.5, 3.2))
    for _ in range(int(rng.integers(2, 4))):
        _tree(w, float(rng.uniform(1.0, h - 2.5)), float(rng.uniform(1.0, h - 2.5)))
    for _ in range(int(rng.integers(1, 3))):
        _car(w, float(rng.uniform(-h + 3, h - 3)), float(rng.uniform(-h + 2.5, -1.5)),
             float(rng.uniform(0, np.pi)))
    for _ in range(int(rng.integers(1, 4))):
        _person(w, float(rng.uniform(-3, 3)), float(rng.uniform(-3, 3)),
                float(rng.uniform(0, 6.28)))
    cams = []
    radius = 0.3 * s
    arc = np.radians(min(200.0, 10.0 * max(1, views - 1)))
    a0 = rng.uniform(0, 2 * np.pi)
    for i in range(views):
        a = a0 + arc * (i / max(1, views - 1) - 0.5) + rng.normal(0, 0.01)
        eye = np.array([radius * np.cos(a), radius * np.sin(a), 1.6 + rng.normal(0, 0.04)])
        target = -0.6 * eye + np.array([*rng.normal(0, 0.5, 2), 2.2])
        cams.append(_camera(i, eye, target - eye, size, fov, rng))
    # the composited sun is high and behind the cameras: the facades they face are lit
    behind = float(np.degrees(a0))
    return cams, {"courtyard_size": s, "first_sun_azimuth": (behind - 50.0, behind + 50.0),
                  "first_sun_elevation": (45.0, 65.0)}


def _camera(i: int, eye: np.ndarray, forward: np.ndarray, size: tuple[int, int], fov: float,
            rng: np.random.Generator) -> Camera:
    roll = rng.normal(0, np.radians(1.0))
    f = forward / np.linalg.norm(forward)
    right = np.cross(f, UP)
    right /= np.linalg.norm(right)
    up = np.cross(right, f)
    up_rolled = np.cos(roll) * up + np.sin(roll) * right
    return Camera.look_at(f"v{i:03d}", eye, eye + f, up_rolled, size[0], size[1], fov)


#: no geometry nearer a camera than this (metres)
CAMERA_CLEARANCE_M = 0.4


def _clear_cameras(parts: list[Part], cams: list[Camera], step: float = 0.25,
                   tries: int = 16) -> list[Camera]:
    """Cameras moved forward (horizontally, along their view) in ``step``s until no part
    lies within :data:`CAMERA_CLEARANCE_M` of them: trees, cars and pergola posts are placed
    at random and can stand where a camera does (seed 32's courtyard had a camera inside
    a trunk, its image black). Cameras already clear are returned unchanged, so the
    scenes of every other seed stay as they were."""
    from mvframe import Proxy

    mesh = Proxy(*merge([(p.vertices, p.faces) for p in parts]))
    dirs = np.array([[x, y, z] for x in (-1, 0, 1) for y in (-1, 0, 1) for z in (-1, 0, 1)
                     if (x, y, z) != (0, 0, 0)], float)
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    out = []
    for cam in cams:
        eye = cam.center
        fwd = np.asarray(cam.R[2], float).copy()
        fwd[2] = 0.0
        fwd /= max(np.linalg.norm(fwd), 1e-9)
        for _ in range(tries):
            hits = mesh.intersect(np.broadcast_to(eye, dirs.shape).copy(), dirs).t
            if np.all(hits > CAMERA_CLEARANCE_M):
                break
            eye = eye + step * fwd
        if not np.allclose(eye, cam.center):
            cam = cam.model_copy(update={"t": -np.asarray(cam.R) @ eye})
        out.append(cam)
    return out


def build(seed: int, views: int, size: tuple[int, int], variant: str) -> Layout:
    """Draw the whole world from ``seed``: parts, materials (textures), cameras."""
    rng = np.random.default_rng(seed)
    if variant == "auto":
        variant = "street" if rng.random() < 0.6 else "courtyard"
    tex_scale = float(np.clip(max(size) / 640.0, 0.25, 1.0))
    w = _World(rng, tex_scale)
    fov = float(rng.uniform(50.0, 70.0))
    make = street if variant == "street" else courtyard
    cams, info = make(w, views, size, fov)
    cams = _clear_cameras(w.parts, cams)
    info.update({"fov_x_degrees": fov, "texture_scale": tex_scale})
    return Layout(variant=variant, parts=w.parts, materials=w.materials, cameras=cams, info=info)
