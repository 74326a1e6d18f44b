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


def test_corner_zone_labelling():
    full, background, planes = corner_scene()
    cam = Camera.look_at("c", [0.5, -4, 1.6], [0.3, 6, 0.8], [0, 0, 1], 160, 120, 70)
    lines = asg.intersection_lines(planes, near=0.5)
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
