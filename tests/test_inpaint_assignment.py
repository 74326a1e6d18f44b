"""Zone labelling on a two-plane corner (thesis 3.3.2)."""

import numpy as np

from mvframe import Camera, Proxy
from mvframe.core.example import box_mesh
from mvframe_inpaint_planes import assignment as asg
from mvframe_inpaint_planes import planes as pl


def corner_scene():
    """Ground z=0 and a wall y=6 meeting along the x axis line, a box in front."""
    ground = (np.array([[-20, -5, 0], [20, -5, 0], [20, 6, 0], [-20, 6, 0.0]]),
              np.array([[0, 1, 2], [0, 2, 3]]))
    wall = (np.array([[-20, 6, 0], [20, 6, 0], [20, 6, 8], [-20, 6, 8.0]]),
            np.array([[0, 2, 1], [0, 3, 2]]))
    box = box_mesh((-1, 3.5, 0), (1.5, 5.0, 1.6))
    parts = [ground, wall, box]
    v, f, off = [], [], 0
    for pv, pf in parts:
        v.append(pv)
        f.append(pf + off)
        off += len(pv)
    full = Proxy(np.concatenate(v), np.concatenate(f))
    background = Proxy(np.concatenate([ground[0], wall[0]]),
                       np.concatenate([ground[1], wall[1] + 4]))
    rng = np.random.default_rng(0)
    gp = np.column_stack([rng.uniform(-20, 20, 3000), rng.uniform(-5, 6, 3000), np.zeros(3000)])
    wp = np.column_stack([rng.uniform(-20, 20, 3000), np.full(3000, 6.0),
                          rng.uniform(0, 8, 3000)])
    planes = [pl.Plane(np.array([0, 0, 1.0]), 0.0, gp), pl.Plane(np.array([0, -1.0, 0]), -6.0, wp)]
    pl.orient_bases(planes, np.array([0, 0, 1.0]))
    return full, background, planes


def road_view(background):
    """A camera looking at the corner, its depth of the background, the road's pixels and
    the depth without them (the MVS found nothing on the ground)."""
    cam = Camera.look_at("c", [0.5, -4, 1.6], [0.3, 6, 0.8], [0, 0, 1], 160, 120, 70)
    depth = background.render_depth(cam)
    depth = np.where(np.isfinite(depth), depth, 0)
    o, d = cam.rays()
    X = o + d * (depth / (d @ cam.R[2]))[..., None]
    road = (depth > 0) & (np.abs(X[..., 2]) < 1e-3)
    return cam, depth, road, np.where(road, 0.0, depth)


def test_corner_zone_labelling():
    full, background, planes = corner_scene()
    cam = Camera.look_at("c", [0.5, -4, 1.6], [0.3, 6, 0.8], [0, 0, 1], 160, 120, 70)
    lines = asg.lines_and_bends(planes, near=0.5)[0]
    assert len(lines) == 1 and {lines[0].a, lines[0].b} == {0, 1}
    depth = full.render_depth(cam)
    depth = np.where(np.isfinite(depth), depth, 0)
    bg_depth = background.render_depth(cam)
    target = np.abs(depth - bg_depth) > 1e-3  # the box
    assert target.sum() > 500
    res = asg.assign_view(planes, lines, cam, depth, target, tolerance=0.05)
    # truth: which background plane each pixel sees once the box is gone
    o, d = cam.rays()
    X = o + d * (bg_depth / (d @ cam.R[2]))[..., None]
    truth = np.where(np.abs(X[..., 2]) < 1e-3, 0, 1)
    seen = np.isfinite(bg_depth)
    acc_all = (res.plane[seen] == truth[seen]).mean()
    acc_target = (res.plane[target & seen] == truth[target & seen]).mean()
    assert acc_all > 0.99 and acc_target > 0.99
    # the noisy per-pixel association alone cannot label the box's pixels at all
    assoc = asg.pixel_planes(planes, cam, depth, 0.05)
    assert (assoc[target] == -1).mean() > 0.9
    assert res.zones.max() == 1  # one line: two zones


def test_greedy_search_respects_intersections():
    # three zones in a row, z0|z1 cut by line (0,1), z1|z2 by line (1,2)
    e_z = np.array([[0.0, 5, 5], [5, 5, 0], [5, 5, 0]])
    nb = {0: [(1, {0, 1})], 1: [(0, {0, 1}), (2, {1, 2})], 2: [(1, {1, 2})]}
    labels, energy = asg._greedy_search(e_z, nb, 1000)
    # z1 prefers plane 2 but must be in {0,1} & {1,2} = plane 1 next to z0 = 0 and z2 = 2
    assert labels.tolist() == [0, 1, 2] and energy == 5.0


def test_near_parallel_facades_keep_their_zones():
    """Two walls 10 degrees apart (parallel for eq. 3.4's 15 degrees: one facade that bends)
    meet the ground along two lines that cross in the image. With
    C(z_i, z_j) of eq. 3.5 the two planes of each line only, the zone above both lines
    could only be the ground: the walls would be labelled ground. ``bends`` finds that the
    two walls meet, and lets them stand in for each other."""
    k = np.tan(np.radians(10))
    ground = (np.array([[-20, -5, 0], [20, -5, 0], [20, 6 + 20 * k, 0], [-20, 6 + 20 * k, 0.0]]),
              np.array([[0, 1, 2], [0, 2, 3]]))
    wall_a = (np.array([[-20, 6, 0], [0, 6, 0], [0, 6, 8], [-20, 6, 8.0]]),
              np.array([[0, 2, 1], [0, 3, 2]]))
    wall_b = (np.array([[0, 6, 0], [20, 6 + 20 * k, 0], [20, 6 + 20 * k, 8], [0, 6, 8.0]]),
              np.array([[0, 2, 1], [0, 3, 2]]))
    v, f, off = [], [], 0
    for pv, pf in (ground, wall_a, wall_b):
        v.append(pv)
        f.append(pf + off)
        off += len(pv)
    proxy = Proxy(np.concatenate(v), np.concatenate(f))
    rng = np.random.default_rng(1)
    n = 3000
    gp = np.column_stack([rng.uniform(-20, 20, n), rng.uniform(-5, 6 + 20 * k, n), np.zeros(n)])
    gp = gp[gp[:, 1] < 6 + np.maximum(gp[:, 0], 0) * k]  # the ground ends at the walls
    ap = np.column_stack([rng.uniform(-20, 0, n), np.full(n, 6.0), rng.uniform(0, 8, n)])
    bx = rng.uniform(0, 20, n)
    bp = np.column_stack([bx, 6 + bx * k, rng.uniform(0, 8, n)])
    nb = np.array([np.sin(np.radians(10)), -np.cos(np.radians(10)), 0])
    planes = [pl.Plane(np.array([0, 0, 1.0]), 0.0, gp),
              pl.Plane(np.array([0, -1.0, 0]), -6.0, ap),
              pl.Plane(nb, float(nb @ [0, 6, 0]), bp)]
    pl.orient_bases(planes, np.array([0, 0, 1.0]))
    lines = asg.lines_and_bends(planes, near=0.5)[0]
    assert sorted((ln.a, ln.b) for ln in lines) == [(0, 1), (0, 2)]
    cam = Camera.look_at("c", [0.0, -4, 1.6], [0.0, 6, 1.0], [0, 0, 1], 160, 120, 90)
    depth = proxy.render_depth(cam)
    depth = np.where(np.isfinite(depth), depth, 0)
    same = asg.lines_and_bends(planes, near=0.5)[1]
    assert same.tolist() == [[True, False, False], [False, True, True], [False, True, True]]
    none = np.zeros(depth.shape, bool)
    res = asg.assign_view(planes, lines, cam, depth, none, 0.05, same=same)
    strict = asg.assign_view(planes, lines, cam, depth, none, 0.05)
    assert len(res.lines) == 2
    o, d = cam.rays()
    X = o + d * (depth / (d @ cam.R[2]))[..., None]
    seen = depth > 0
    wall = seen & (X[..., 2] > 0.05)
    floor = seen & (X[..., 2] < 1e-3)
    assert wall.sum() > 1000 and floor.sum() > 1000
    assert np.isin(res.plane[wall], [1, 2]).mean() > 0.95
    assert (res.plane[floor] == 0).mean() > 0.95
    assert np.isin(strict.plane[wall], [1, 2]).mean() < 0.05  # eq. 3.5 as written


def test_ground_without_proxy_depth_is_sampled_within_support():
    """A view provides ground pixels that have no proxy depth (a road the MVS left empty)
    when the assignment gives them to the ground; the wall only inside its inliers' hull
    (sky above it stays out)."""
    from mvframe_inpaint_planes.extents import ViewData
    from mvframe_inpaint_planes.rectified import Settings, sample_sources
    from mvframe_inpaint_planes.rectify import RectifiedGrid

    full, background, planes = corner_scene()
    cam, depth, road, no_road = road_view(background)
    lines = asg.lines_and_bends(planes, near=0.5)[0]
    label = asg.assign_view(planes, lines, cam, no_road, np.zeros(road.shape, bool), 0.05).plane
    assert (label[road] == 0).mean() > 0.99  # the zone carries the road to the ground
    image = np.full((120, 160, 3), 0.3, np.float32)
    settings = Settings(alpha=0.3)
    ground = RectifiedGrid.covering(planes[0], np.array([-6.0, -1.0]), np.array([6.0, 5.0]), 0.1)
    views = {"c": ViewData(cam, no_road, np.zeros(road.shape, bool), label, _srgb=image)}
    colours, costs, _ = sample_sources(ground, views, settings, 0)
    assert len(colours) == 1 and np.isfinite(costs[0]).mean() > 0.3
    # with depth, the same pixels cost less (D_M ~ 0 instead of alpha)
    views["c"] = ViewData(cam, depth, np.zeros(road.shape, bool), label, _srgb=image)
    _, costs_d, _ = sample_sources(ground, views, settings, 0)
    both = np.isfinite(costs[0]) & np.isfinite(costs_d[0])
    assert both.mean() > 0.3 and np.all(costs_d[0][both] < costs[0][both])
    # the wall's support: its inliers span z in [0, 8]; above, no support
    wall = RectifiedGrid.covering(planes[1], np.array([-5.0, -2.0]), np.array([5.0, 12.0]), 0.5)
    sup = wall.plane.within_support(wall.world(wall.pixel_centres()))
    height = wall.world(wall.pixel_centres())[..., 2]
    assert sup[(height > 0.5) & (height < 7.5)].all() and not sup[height > 8.5].any()
    assert ground.plane.within_support(ground.world(ground.pixel_centres())).all()


def test_zone_without_evidence_goes_to_the_plane_its_rays_meet_first():
    """A zone where no pixel votes (textureless road without MVS depth) takes the plane
    its rays meet first, whatever the planes' order (eq. 3.4 alone ties: every label costs
    0, and the first plane won, here the wall)."""
    full, background, planes = corner_scene()
    planes = planes[::-1]  # the wall first
    cam, depth, road, no_road = road_view(background)
    lines = asg.lines_and_bends(planes, near=0.5)[0]
    label = asg.assign_view(planes, lines, cam, no_road, np.zeros(road.shape, bool), 0.05).plane
    assert (label[road] == 1).mean() > 0.99
    assert (label[(depth > 0) & ~road] == 0).mean() > 0.99
    shares = asg.first_hit_shares(planes, cam, np.zeros(depth.shape, np.int64), 1)
    assert 0.2 < shares[0, 1] < 0.8 and shares.sum() <= 1 + 1e-9


def test_target_coverage_is_where_targets_on_the_plane_land():
    """The ground pixels a view's target will read back: in front of the wall, below the
    box; none behind the wall (the box's pixels seen against the wall are the wall's)."""
    from mvframe_inpaint_planes.extents import ViewData
    from mvframe_inpaint_planes.rectified import target_coverage
    from mvframe_inpaint_planes.rectify import RectifiedGrid

    full, background, planes = corner_scene()
    cam = Camera.look_at("c", [0.5, -4, 1.6], [0.3, 6, 0.8], [0, 0, 1], 160, 120, 70)
    depth = full.render_depth(cam)
    depth = np.where(np.isfinite(depth), depth, 0)
    target = np.abs(depth - np.nan_to_num(background.render_depth(cam))) > 1e-3
    lines = asg.lines_and_bends(planes, near=0.5)[0]
    label = asg.assign_view(planes, lines, cam, depth, target, 0.05).plane
    image = np.full((120, 160, 3), 0.3, np.float32)
    views = {"c": ViewData(cam, depth, target, label, _srgb=image)}
    ground = RectifiedGrid.covering(planes[0], np.array([-6.0, -5.0]), np.array([6.0, 10.0]),
                                    0.05)
    needed, a_t = target_coverage(ground, views, 0)
    y = ground.world(ground.pixel_centres())[..., 1]
    assert needed.sum() > 50 and not needed[y > 6.05].any()
    assert np.isfinite(a_t[needed]).all()
    # the box's pixels above the wall's foot line land behind the wall on the ground plane
    # too: A_t counts them (any target), the coverage does not (not the ground's)
    assert np.isfinite(a_t[y > 6.05]).any()


def test_near_sources_keep_the_holes_surroundings():
    """PatchMatch's sources are the sampled pixels within the hole's half-thickness of it
    (E_g's margin kept around each hole of a group); a hole in a shadow joined by a thin
    strip to the sunlit part is still filled with the shadow's colour."""
    from mvframe_inpaint_planes import patchmatch
    from mvframe_inpaint_planes.rectified import near_sources

    rng = np.random.default_rng(0)
    h, w = 160, 480
    blue = np.array([0.25, 0.3, 0.4], np.float32)
    beige = np.array([0.7, 0.65, 0.55], np.float32)
    img = np.where((np.arange(w) < 140)[None, :, None], blue, beige) + rng.normal(
        0, 0.03, (h, w, 3)).astype(np.float32)
    hole = np.zeros((h, w), bool)
    hole[50:110, 30:100] = True  # with the strip below, 75 x 70: half-thickness 35
    hole[110:125, 30:460] = True
    src = near_sources(hole, ~hole)
    from scipy import ndimage

    gap = ndimage.distance_transform_edt(~hole)
    assert src[~hole & (gap <= 33)].all() and not src[gap >= 37].any()
    out = patchmatch.inpaint(img, hole, source=src, seed=0)
    assert np.abs(out[50:110, 30:100].mean((0, 1)) - blue).max() < 0.03
    assert np.abs(out[110:125, 200:460].mean((0, 1)) - beige).max() < 0.03



def test_parallel_planes_tie_broken_by_their_own_votes():
    """Eq. 3.4 counts the votes of parallel planes together, so a wall and a setback 0.4 m
    before it tie; the zone goes to the plane its pixels lie on (the wall), not to the one
    its rays meet first (the setback, in front). One zone: a view of the wall alone."""
    full, background, planes = corner_scene()
    rng = np.random.default_rng(2)
    sp = np.column_stack([rng.uniform(-20, 20, 300), np.full(300, 5.6), rng.uniform(0, 8, 300)])
    planes = planes + [pl.Plane(np.array([0, -1.0, 0]), -5.6, sp)]
    pl.orient_bases(planes, np.array([0, 0, 1.0]))
    cam = Camera.look_at("c", [0.5, -4, 4.0], [0.3, 6, 4.0], [0, 0, 1], 160, 120, 50)
    depth = background.render_depth(cam)
    assert np.isfinite(depth).all()  # the wall fills the view
    res = asg.assign_view(planes, [], cam, depth, np.zeros(depth.shape, bool), 0.05)
    assert (res.plane == 1).all(), np.unique(res.plane, return_counts=True)
    # where no pixel votes (no proxy depth), the plane the rays meet first still decides
    empty = asg.assign_view(planes, [], cam, np.zeros_like(depth), np.zeros(depth.shape, bool),
                            0.05)
    assert (empty.plane == 2).all()


def test_a_line_counts_only_where_it_is_seen():
    """Eq. 3.5 holds where a pixel on a line's image sees the intersection: the corner of
    two walls (x = 6 and y = 6, with the ground z = 0) is seen above the ground, not below
    it, where its image runs on through the ground in front of the corner (court32_rec's
    car footprint went to the walls), and not beyond its vanishing point."""
    rng = np.random.default_rng(1)
    ground = pl.Plane(np.array([0, 0, 1.0]), 0.0,
                      np.column_stack([rng.uniform(-9, 6, (500, 2)), np.zeros(500)]))
    wall_x = pl.Plane(np.array([-1.0, 0, 0]), -6.0,
                      np.column_stack([np.full(500, 6.0), rng.uniform(-9, 6, 500),
                                       rng.uniform(0, 5, 500)]))
    wall_y = pl.Plane(np.array([0, -1.0, 0]), -6.0,
                      np.column_stack([rng.uniform(-9, 6, 500), np.full(500, 6.0),
                                       rng.uniform(0, 5, 500)]))
    planes = [ground, wall_x, wall_y]
    pl.orient_bases(planes, np.array([0, 0, 1.0]))
    corner = asg.Line3D(1, 2, np.array([6.0, 6.0, 0.0]), np.array([0, 0, 1.0]))
    cam = Camera.look_at("c", [0.0, 0.0, 1.6], [6.0, 6.0, 1.0], [0, 0, 1], 160, 120, 70)
    above = [6.0, 6.0, 2.5]
    below = [6.0, 6.0, -1.5]  # under the ground: the ray meets the ground first
    uv, _ = cam.project(np.array([above, below]))
    assert cam.in_image(uv).all()
    np.testing.assert_array_equal(asg.line_seen(cam, corner, uv, planes), [True, False])
    # a bend of the same wall 20 cm before it (lines_and_bends' ``same``) hides the corner
    # unless it counts as the line's own
    bend = pl.Plane(np.array([-1.0, 0, 0]), -5.8,
                    np.column_stack([np.full(200, 5.8), rng.uniform(4, 6, 200),
                                     rng.uniform(0, 5, 200)]))
    with_bend = [*planes, bend]
    pl.orient_bases(with_bend, np.array([0, 0, 1.0]))
    assert not asg.line_seen(cam, corner, uv[:1], with_bend)[0]
    assert asg.line_seen(cam, corner, uv[:1], with_bend, skip={1, 2, 3})[0]
    # the ground's line with a wall, beyond its vanishing point: behind the camera
    edge = asg.Line3D(0, 2, np.array([0.0, 6.0, 0.0]), np.array([1.0, 0, 0]))
    back = Camera.look_at("b", [0.0, 0.0, 1.6], [-6.0, 6.0, 1.0], [0, 0, 1], 160, 120, 100)
    ahead, _ = back.project(np.array([[-3.0, 6.0, 0.0]]))
    vanish = back.project(np.array([[-1e6, 6.0, 0.0]]))[0][0]
    beyond = vanish + 3 * (vanish - ahead[0])  # further on along the image of the line
    seen = asg.line_seen(back, edge, np.array([ahead[0], beyond]), planes)
    np.testing.assert_array_equal(seen, [True, False])
