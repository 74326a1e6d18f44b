"""Planes of inpaint_planes (thesis 3.3.1) on the example room, whose planes are known."""

import numpy as np
import pytest

from mvframe import Scene
from mvframe_inpaint_planes import planes as pl


def test_known_planes_recovered(room):
    s = Scene.load(room)
    planes = pl.estimate_planes(s, samples=30000, max_planes=8, seed=1)
    # the room: floor z=0, ceiling z=3, walls x=+-4, y=+-3 (pillars are small)
    truth = {"floor": ([0, 0, 1], 0.0), "ceiling": ([0, 0, -1], -3.0),
             "x+": ([-1, 0, 0], -4.0), "x-": ([1, 0, 0], -4.0),
             "y+": ([0, -1, 0], -3.0), "y-": ([0, 1, 0], -3.0)}
    for name, (n, d) in truth.items():
        n = np.array(n, float)
        match = [p for p in planes if p.normal @ n > 0.999 and abs(p.d - d) < 0.02]
        found = [(p.normal.round(3), round(p.d, 3)) for p in planes]
        assert match, f"{name} not recovered: {found}"
    ground = [p for p in planes if p.is_ground]
    assert len(ground) == 1 and ground[0].normal @ [0, 0, 1] > 0.999
    for p in planes:  # orthonormal right-handed bases, eq. 3.2
        np.testing.assert_allclose([p.u @ p.u, p.v @ p.v, p.u @ p.v, p.u @ p.normal], [1, 1, 0, 0],
                                   atol=1e-9)
        np.testing.assert_allclose(np.cross(p.u, p.v), p.normal, atol=1e-9)
        # man-made structure: u follows the main direction, here a room axis
        assert max(abs(p.u[0]), abs(p.u[1]), abs(p.u[2])) > 0.999


def test_clustering_merges_nearby_parallel_planes():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (3000, 3))
    pts[:1000, 2] = 0.0
    pts[1000:2000, 2] = 0.05  # 5 cm above: same plane for alpha = 30 cm
    pts[2000:, 2] = 1.0  # 1 m above: a different plane
    raw = [(np.array([0, 0, 1.0]), z, np.arange(i * 1000, (i + 1) * 1000))
           for i, z in enumerate((0.0, 0.05, 1.0))]
    merged = pl.cluster_planes(raw, pts, alpha=0.3)
    assert sorted(len(m[2]) for m in merged) == [1000, 2000]
    assert pl.plane_distance(np.array([0, 0, 1.0]), 0, np.array([0, 0, 1.0]), 0.5, 0.3) == np.inf


def test_clustering_merges_a_run_of_close_setbacks():
    """Facades at setbacks 6.0, 6.07, 6.28 and 5.8 m: complete linkage alone keeps the
    run's ends (48 cm apart) in different clusters although each cluster's plane is within
    alpha of the next (street16: three facade planes 7 and 28 cm apart); the second pass
    merges them, keeping the best-supported plane. A wall 1 m behind stays apart."""
    offsets = (6.0, 6.07, 6.28, 5.8, 7.3)
    sizes = (400, 300, 200, 150, 250)
    n = np.array([0, -1.0, 0])
    raw, start = [], 0
    for d, k in zip(offsets, sizes, strict=True):
        raw.append((n, -d, np.arange(start, start + k)))
        start += k
    pts = np.zeros((start, 3))
    merged = pl.cluster_planes(raw, pts, alpha=0.3)
    assert sorted(len(m[2]) for m in merged) == [250, 1050]
    big = max(merged, key=lambda m: len(m[2]))
    assert big[1] == -6.0  # the plane of the best-supported member


def test_ransac_finds_planes_in_noise():
    rng = np.random.default_rng(3)
    a = np.column_stack([rng.uniform(-1, 1, (2000, 2)), rng.normal(0, 0.002, 2000)])
    b = np.column_stack([rng.normal(0.5, 0.002, 1500), rng.uniform(-1, 1, (1500, 2))])
    noise = rng.uniform(-1, 1, (500, 3))
    found = pl.ransac_planes(np.concatenate([a, b, noise]), 0.01, 200, rng=rng)
    normals = [abs(n) for n, _, _ in found[:2]]
    assert any(n[2] > 0.999 for n in normals) and any(n[0] > 0.999 for n in normals)


def test_image_basis_eq_3_3(room):
    s = Scene.load(room)
    cam = s.views[0].camera
    p = pl.Plane(normal=np.array([0, 0, 1.0]), d=0.0, points=np.zeros((3, 3)),
                 u=np.array([1.0, 0, 0]), v=np.array([0, 1.0, 0]), origin=np.zeros(3))
    uv = np.array([[80.5, 110.5]])
    ui, vi = pl.image_basis(p, cam, uv)
    o, d = cam.rays(uv)
    X = o + d * p.intersect_rays(o, d)[..., None]
    np.testing.assert_allclose(uv + ui, cam.project(X + [1, 0, 0])[0], atol=1e-9)


def test_ground_extent_reaches_the_cameras():
    """E_g stays within the plane's support; the ground's support includes the cameras it
    runs on under, so a road the MVS left without depth (no inliers between the cameras
    and the cars) is still a source."""
    from mvframe_inpaint_planes.extents import Group, Region, set_extents

    rng = np.random.default_rng(0)
    inliers = np.column_stack([rng.uniform(-10, 10, 500), rng.uniform(4, 9, 500), np.zeros(500)])
    ground = pl.Plane(np.array([0, 0, 1.0]), 0.0, inliers)
    pl.orient_bases([ground], np.array([0, 0, 1.0]))
    car = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(3, 5, 200), np.zeros(200)])
    region = Region("v", 0, np.zeros((200, 2), int), ground.to_plane_coords(car),
                    np.zeros(200, bool), np.full(200, 0.01))
    centres = np.array([[x, -2.0, 1.6] for x in (-4.0, 0.0, 4.0)])
    nearest = []
    for c in (None, centres):
        g = Group(0, [region])
        set_extents([g], [ground], centres=c)
        e = g.global_extent
        corners = np.array([[e[0], e[1]], [e[2], e[1]], [e[0], e[3]], [e[2], e[3]]])
        nearest.append(ground.from_plane_coords(corners)[:, 1].min())  # world y
    # without the cameras E_g ends at the target's near edge (the inliers start beyond it)
    assert nearest[0] == pytest.approx(car[:, 1].min(), abs=0.05)
    # with them it takes the margin on the cameras' side: half the target's size, and more
    assert nearest[1] < car[:, 1].min() - 0.9


def test_ground_added_where_the_proxy_has_none(room, tmp_path):
    """MVS leaves textureless ground unreconstructed (street31_rec: RANSAC found only
    facades): the ground plane is then added at the level of the proxy's lowest surface,
    normal up, so that what stands on it is filled with ground."""
    from mvframe import Proxy

    s = Scene.load(room)
    p = s.proxy
    tri = p.vertices[p.faces]
    floor = (p.face_normals @ [0, 0, 1] > 0.99) & (np.abs(tri[:, :, 2]).max(axis=1) < 1e-6)
    assert floor.any()
    work = s.derive(tmp_path / "staging")
    work.set_proxy(Proxy(p.vertices, p.faces[~floor]))
    work.save(tmp_path / "nofloor")
    planes = pl.estimate_planes(Scene.load(tmp_path / "nofloor"), samples=30000,
                                max_planes=8, seed=1)
    ground = [q for q in planes if q.is_ground]
    assert len(ground) == 1
    g = ground[0]
    assert g.normal @ [0, 0, 1] > 0.999 and abs(g.d) < 0.1  # the walls' foot, z = 0
    assert g.within_support(np.array([[0.0, 0.0, 0.0]]))[0]
    # with the floor there, it is RANSAC's (the same test as above, and no second one)
    full = pl.estimate_planes(s, samples=30000, max_planes=8, seed=1)
    assert sum(q.normal @ [0, 0, 1] > 0.5 for q in full) == 1


def test_ground_fit_is_robust_and_refuses_a_wall():
    """fit_ground: a rough road leaning 4 degrees from up (noise of 10 cm, a quarter of the
    points on a facade and a car) is recovered; a wall is not taken for a ground."""
    rng = np.random.default_rng(3)
    up = np.array([0.0, 0.0, 1.0])
    lean = np.radians(4.0)
    n_true = np.array([0.0, -np.sin(lean), np.cos(lean)])
    xy = rng.uniform(-20, 20, (3000, 2))
    road = np.c_[xy, (xy[:, 1] * np.sin(lean) + 0.5) / np.cos(lean)
                 + rng.normal(0, 0.1, 3000)]
    wall = np.c_[rng.uniform(-20, 20, 700), np.full(700, 8.0), rng.uniform(0, 10, 700)]
    car = rng.uniform([-2, -1, 0.5], [2, 1, 2.0], (300, 3))
    n, d = pl.fit_ground(np.concatenate([road, wall, car]), up)
    assert np.degrees(np.arccos(np.clip(n @ n_true, -1.0, 1.0))) < 0.5
    assert d == pytest.approx(0.5, abs=0.03)  # n_true . X on the road
    assert pl.fit_ground(wall, up) is None


def test_ransac_ground_is_refitted_to_its_support():
    """refine_ground: a ground as RANSAC may draw it, leaning 1.5 degrees and 4 cm above
    a road whose surface scatters by 3 cm, with a pavement 12 cm up in its support, is
    refitted to the road: level, within 2 cm of its height."""
    rng = np.random.default_rng(5)
    up = np.array([0.0, 0.0, 1.0])
    road = np.c_[rng.uniform(-10, 10, (5000, 2)), rng.normal(0.0, 0.03, 5000)]
    pavement = np.c_[rng.uniform(-10, 10, 1200), rng.uniform(4, 6, 1200),
                     rng.normal(0.12, 0.01, 1200)]
    lean = np.radians(1.5)
    plane = pl.Plane(normal=np.array([0.0, -np.sin(lean), np.cos(lean)]), d=0.04,
                     points=np.concatenate([road, pavement]))
    pl.refine_ground(plane, up)
    assert np.degrees(np.arccos(np.clip(plane.normal @ up, -1.0, 1.0))) < 0.3
    assert plane.d == pytest.approx(0.0, abs=0.02)  # from 0.04; the pavement pulls 1.3 cm


def test_unseen_ground_follows_the_surface_under_the_cameras(tmp_path):
    """Where RANSAC finds no ground but the cameras see surface below them, the ground is
    fitted to it: a street falling 5 degrees along the capture, walked down at eye
    height with the cameras' up vertical, gets a ground leaning 5 degrees, not the plane
    along up at the proxy's lowest surface (lund's was a metre above the car's foot)."""
    from mvframe import Camera, Proxy

    fall = np.radians(5.0)
    a = np.linspace(-20, 20, 41)
    xx, yy = np.meshgrid(a, a)
    V = np.stack([xx, yy, -np.tan(fall) * xx], -1).reshape(-1, 3)
    i = np.arange(41 * 41).reshape(41, 41)
    F = np.concatenate([np.stack([i[:-1, :-1], i[:-1, 1:], i[1:, 1:]], -1).reshape(-1, 3),
                        np.stack([i[:-1, :-1], i[1:, 1:], i[1:, :-1]], -1).reshape(-1, 3)])
    cams = []
    for k in range(8):
        x = -8.0 + 2.0 * k
        eye = np.array([x, 0.4 * (k % 2), -np.tan(fall) * x + 1.6])
        cams.append(Camera.look_at(f"v{k}", eye, eye + [4.0, 0.0, -1.5], (0, 0, 1), 64, 48,
                                   fov_x_degrees=70.0))
    staging = tmp_path / "s.staging"
    scene = Scene.new(staging, cams, [staging / "x.png"] * len(cams), up=(0, 0, 1))
    for c in cams:
        scene.set_image(c.id, np.full((48, 64, 3), 0.5, np.float32), "srgb16")
    scene.set_proxy(Proxy(V, F))
    scene.save(tmp_path / "s")
    scene = Scene.load(tmp_path / "s")
    pts = V[::7]
    g = pl.unseen_ground(pts, np.array([0.0, 0.0, 1.0]), 0.02, scene)
    n_true = np.array([np.sin(fall), 0.0, np.cos(fall)])
    assert np.degrees(np.arccos(np.clip(g.normal @ n_true, -1.0, 1.0))) < 0.2
    feet = np.array([c.center for c in cams]) - [0, 0, 1.6]
    np.testing.assert_allclose(feet @ g.normal - g.d, 0.0, atol=0.02)
