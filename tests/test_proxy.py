"""Proxy ray casting against analytic results."""

import numpy as np
import pytest

from mvframe import Camera, Proxy


def plane_proxy(z=5.0, half=50.0):
    v = np.array([[-half, -half, z], [half, -half, z], [half, half, z], [-half, half, z]])
    return Proxy(v, [[0, 1, 2], [0, 2, 3]])


def sphere_proxy(radius=1.0, centre=(0, 0, 0), subdivisions=6):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    return Proxy(m.vertices + np.asarray(centre), m.faces)


def test_plane_intersection_is_analytic():
    p = plane_proxy(z=5.0)
    rng = np.random.default_rng(1)
    d = rng.normal(size=(5000, 3))
    d[:, 2] = np.abs(d[:, 2]) + 0.2
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = rng.uniform(-1, 1, (5000, 3))
    hits = p.intersect(o, d)
    t_true = (5.0 - o[:, 2]) / d[:, 2]
    inside = np.all(np.abs(o[:, :2] + d[:, :2] * t_true[:, None]) < 50, axis=1)
    assert np.array_equal(hits.hit, inside)
    np.testing.assert_allclose(hits.t[inside], t_true[inside], rtol=1e-5, atol=1e-5)
    # normals face the ray origin
    np.testing.assert_allclose(hits.normal[inside], np.tile([0, 0, -1], (inside.sum(), 1)))
    # rays pointing away miss
    assert not p.intersect(o, -d).hit.any()


def test_sphere_intersection_is_analytic():
    r = 1.0
    p = sphere_proxy(r, subdivisions=7)
    rng = np.random.default_rng(2)
    o = np.array([0.0, 0.0, -4.0])
    d = rng.normal(size=(20000, 3)) * [0.2, 0.2, 0] + [0, 0, 1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    # analytic ray-sphere: |o + t d|^2 = r^2
    b = d @ o
    disc = b**2 - (o @ o - r**2)
    hit_true = disc > 0
    t_true = -b - np.sqrt(np.maximum(disc, 0))
    hits = p.intersect(o, d)
    clear = np.abs(disc) > 0.01  # away from the silhouette, where tessellation decides
    assert np.array_equal(hits.hit[clear], hit_true[clear])
    both = hits.hit & hit_true & clear
    # icosphere level 7 deviates from the sphere by < 1e-4 r
    np.testing.assert_allclose(hits.t[both], t_true[both], atol=2e-4)


def test_depth_map_matches_analytic_depth():
    # camera looking along +z at a fronto-parallel plane: z-depth is constant
    cam = Camera.look_at("c", [0, 0, 0], [0, 0, 1], [0, -1, 0], 64, 48, 70)
    depth, normals = plane_proxy(z=5.0).render_depth(cam, with_normals=True)
    np.testing.assert_allclose(depth, 5.0, rtol=1e-5)
    np.testing.assert_allclose(normals[..., 2], -1.0)
    # tilted camera over a plane z = 0 seen from height 2: depth = 2 / (ray_z . -1) * cos
    cam2 = Camera.look_at("c", [0, 0, 2], [3, 0, 0], [0, 0, 1], 64, 48, 60)
    v = np.array([[-50, -50, 0], [50, -50, 0], [50, 50, 0], [-50, 50, 0.0]])
    ground = Proxy(v, [[0, 1, 2], [0, 2, 3]])
    depth = ground.render_depth(cam2)
    o, d = cam2.rays()
    with np.errstate(divide="ignore"):
        s = np.where(d[..., 2] < 0, -2.0 / d[..., 2], np.inf)
    z_true = s * (d @ cam2.R[2])
    finite = np.isfinite(z_true) & (z_true < 60)
    np.testing.assert_allclose(depth[finite], z_true[finite], rtol=1e-4)
    assert np.all(np.isinf(depth[d[..., 2] >= 0]))


def test_sphere_depth_map():
    cam = Camera.look_at("c", [0, 0, -3], [0, 0, 0], [0, -1, 0], 48, 48, 40)
    depth = sphere_proxy(1.0, subdivisions=7).render_depth(cam)
    o, d = cam.rays()
    b = d @ o
    disc = b**2 - (o @ o - 1.0)
    t = -b - np.sqrt(np.maximum(disc, 0))
    z_true = np.where(disc > 0, t * (d @ cam.R[2]), np.inf)
    clear = np.abs(disc) > 0.01
    np.testing.assert_allclose(depth[clear & (disc > 0)], z_true[clear & (disc > 0)], atol=3e-4)
    assert np.all(np.isinf(depth[clear & (disc <= 0)]))


def test_occlusion_and_visibility():
    p = plane_proxy(z=5.0, half=1.0)  # a small square blocking the view of z=10
    origins = np.array([[0, 0, 0], [5, 5, 0]], dtype=float)
    dirs = np.array([[0, 0, 1], [0, 0, 1]], dtype=float)
    assert p.occluded(origins, dirs).tolist() == [True, False]
    assert p.occluded(origins, dirs, t_max=4.0).tolist() == [False, False]
    cam = Camera.look_at("c", [0, 0, 0], [0, 0, 1], [0, -1, 0], 64, 48, 90)
    pts = np.array([[0, 0, 10.0], [0, 0, 4.0], [3, 0, 10.0], [0, 0, -1.0]])
    assert p.visible(cam, pts).tolist() == [False, True, True, False]


def test_threads_give_identical_results():
    p = sphere_proxy(1.0, subdivisions=5)
    rng = np.random.default_rng(3)
    d = rng.normal(size=(200_000, 3))
    o = np.zeros(3)
    p.threads = 1
    a = p.intersect(o, d)
    p.threads = 2
    b = p.intersect(o, d)
    assert np.array_equal(a.face, b.face) and np.array_equal(a.t, b.t)


def test_direct_embree_agrees_with_embreex():
    """The direct Embree 4 caster and embreex's own entry point (the fallback) give the same
    hits, distances and occlusion, t_min and t_max included."""
    from mvframe.core import _embree

    if _embree._library() is None:
        pytest.skip("the Embree 4 library shipped with embreex was not found")
    p = sphere_proxy(1.0, subdivisions=5)
    rng = np.random.default_rng(4)
    n = 30_000
    o = rng.uniform(-3, 3, (n, 3)).astype(np.float32)
    d = (rng.uniform(-1.3, 1.3, (n, 3)) - o).astype(np.float32)  # most towards the sphere
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    direct = _embree.make_scene(p.vertices, p.faces, backend="embree4")
    fallback = _embree.make_scene(p.vertices, p.faces, backend="embreex")
    assert (direct.backend, fallback.backend) == ("embree4", "embreex")
    order = _embree.ray_order(o, d, p.bounds()[0], p.bounds()[1])
    assert np.array_equal(np.sort(order), np.arange(n))
    none = np.zeros(0, np.int64)
    faces = {}
    for t_min, sel in ((0.0, none), (0.5, order)):
        res = []
        for sc in (direct, fallback):
            t = np.full(n, np.inf, np.float32)
            face = np.full(n, -1, np.int32)
            uv = np.zeros((n, 2), np.float32)
            half = n // 2  # two calls, as two threads make them
            sc.intersect(o, d, sel, 0, half, t_min, t, face, uv)
            sc.intersect(o, d, sel, half, n, t_min, t, face, uv)
            res.append((t, face, uv))
        (t0, f0, uv0), (t1, f1, uv1) = res
        faces[t_min] = f0
        assert (f0 >= 0).mean() > 0.2
        assert np.array_equal(f0, f1)
        hit = f0 >= 0
        assert np.all(t0[hit] >= t_min) and np.isinf(t0[~hit]).all()
        np.testing.assert_allclose(t0[hit], t1[hit], rtol=2e-5, atol=1e-5)
        # the fallback moves the origin by t_min (float32 rounding, ~1e-4 of a 0.06 edge)
        np.testing.assert_allclose(uv0[hit], uv1[hit], atol=1e-5 if t_min == 0 else 3e-3)
    t_max = rng.uniform(0.5, 4, n).astype(np.float32)
    occ = []
    for sc in (direct, fallback):
        out = np.zeros(n, bool)
        sc.occluded(o, d, order, 0, n, 0.1, t_max, out)
        occ.append(out)
    assert 0.05 < occ[0].mean() < 0.95
    assert (occ[0] == occ[1]).mean() > 0.999  # rays ending within float rounding of the surface
    # through the Proxy (scattered origins: traced in sorted order) the same again
    assert np.array_equal(p.intersect(o, d).face, faces[0.0])
    assert np.array_equal(p.intersect(o, d, t_min=0.5).face, faces[0.5])
    assert np.array_equal(p.occluded(o, d, 0.1, t_max), occ[0])


def test_save_load_with_attributes(tmp_path):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    conf = np.linspace(0, 1, len(m.vertices)).astype(np.float32)
    p = Proxy(m.vertices, m.faces, confidence=conf,
              vertex_colors=np.full((len(m.vertices), 3), 0.2, np.float32))
    p.save(tmp_path / "mesh.ply", tmp_path / "attrs.npz")
    q = Proxy.load(tmp_path / "mesh.ply", tmp_path / "attrs.npz")
    np.testing.assert_allclose(q.vertices, p.vertices)
    np.testing.assert_array_equal(q.faces, p.faces)
    np.testing.assert_allclose(q.confidence, conf)
    np.testing.assert_allclose(q.vertex_colors, 0.2, atol=0.01)


def test_bad_meshes():
    with pytest.raises(ValueError, match="out of range"):
        Proxy(np.zeros((3, 3)), [[0, 1, 3]])


def test_canonical_order_depends_on_the_surface_alone():
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=2)
    conf = np.linspace(0, 1, len(m.vertices)).astype(np.float32)
    p = Proxy(m.vertices, m.faces, confidence=conf)
    rng = np.random.default_rng(3)
    perm = rng.permutation(len(m.vertices))  # new index of each old vertex
    inverse = np.argsort(perm)
    faces = perm[m.faces][rng.permutation(len(m.faces))]
    faces = np.roll(faces, 1, axis=1)  # each face starts at another corner, same orientation
    q = Proxy(m.vertices[inverse], faces, confidence=conf[inverse])
    assert not np.array_equal(q.vertices, p.vertices)
    a, b = p.canonical(), q.canonical()
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    assert np.all(np.diff(a.vertices[:, 0]) >= 0)
    # the same surface, the same orientation: every face's normal is among the original's
    before = {tuple(r) for r in np.round(p.face_normals, 9)}
    assert {tuple(r) for r in np.round(a.face_normals, 9)} == before
    # and the same rays hit it at the same distances
    o = np.zeros((50, 3))
    d = rng.normal(size=(50, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    np.testing.assert_allclose(a.intersect(o, d).t, p.intersect(o, d).t, rtol=1e-6)
