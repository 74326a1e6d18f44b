"""PatchMatch MVS pieces on constructed cases: the geometric-consistency term of the second
pass and neighbour selection for a camera walking forward."""

from __future__ import annotations

import numpy as np

from mvframe import Camera
from mvframe.core.example import make_room_scene
from mvframe_datasets.reconstruct.consistency import consistent_views
from mvframe_datasets.reconstruct.mvs import grey_for_matching, select_neighbours
from mvframe_datasets.reconstruct.patchmatch import (
    PatchMatchSettings,
    _geometry,
    _reprojection_error,
    patchmatch_depth,
)


def _cam(center, width=80, height=60, f=70.0) -> Camera:
    """A camera at ``center`` looking along +z (identity rotation)."""
    c = np.asarray(center, float)
    return Camera(id=f"c{c[2]:g}", width=width, height=height, fx=f, fy=f, cx=width / 2,
                  cy=height / 2, R=np.eye(3).tolist(), t=(-c).tolist())


def test_reprojection_error_zero_on_the_surface_and_exact_off_it():
    ref, src = _cam([0, 0, 0]), _cam([0.5, 0, 0])
    # the source sees a fronto-parallel wall at z = 4: its depth map is 4 everywhere
    depth = np.full((src.height, src.width), 4.0, np.float32)
    geo = _geometry(ref, [src], [depth], weight=1.0, max_px=50.0)
    args = (geo[0], geo[1], geo[2], geo[3], geo[4], geo[5], 50.0)
    px, py = 30.5, 20.5
    ray = np.linalg.inv(ref.K) @ [px, py, 1.0]
    on = ray * 4.0
    assert _reprojection_error(px, py, *on, 0, *args) < 1e-6
    # a point at z = 2 on the same ray: the source's wall point seen from the reference
    # lands where the wall point along the source's ray through X's image projects
    off = ray * 2.0
    uv_s, _ = src.project(off[None])
    wall = src.unproject(uv_s, np.array([4.0]))
    uv_back, _ = ref.project(wall)
    expected = float(np.linalg.norm(uv_back[0] - [px, py]))
    assert expected > 3
    assert abs(_reprojection_error(px, py, *off, 0, *args) - expected) < 1e-4
    # outside the source image, or no depth there: the largest error
    assert _reprojection_error(px, py, *(ray * -1.0), 0, *args) == 50.0
    empty = _geometry(ref, [src], [np.zeros_like(depth)], weight=1.0, max_px=7.0)
    assert _reprojection_error(px, py, *on, 0, empty[0], empty[1], empty[2], empty[3],
                               empty[4], empty[5], 7.0) == 7.0


def test_geometric_pass_makes_neighbouring_depth_maps_agree(tmp_path):
    scene = make_room_scene(tmp_path / "room", views=10, width=160, height=120)
    views = list(scene.views)
    cams = [v.camera for v in views]
    greys = [grey_for_matching(v.image()) for v in views]
    nb = select_neighbours(cams, np.full(len(cams), 3.0), 3)
    rng = (0.5, 12.0)
    st = PatchMatchSettings(window=7, top_k=2, iterations=2, levels=2, seed=0)
    first = [patchmatch_depth(cams[i], greys[i], [cams[j] for j in nb[i]],
                              [greys[j] for j in nb[i]], rng, st) for i in range(len(views))]
    second = [patchmatch_depth(cams[i], greys[i], [cams[j] for j in nb[i]],
                               [greys[j] for j in nb[i]], rng, st,
                               init=(first[i]["plane_depth"], first[i]["normal"]),
                               src_depths=[first[j]["plane_depth"] for j in nb[i]])
              for i in range(len(views))]

    def scores(maps):
        agree, good = [], []
        for i in range(len(views)):
            cnt = consistent_views(cams[i], maps[i]["depth"], [cams[j] for j in nb[i]],
                                   [maps[j]["depth"] for j in nb[i]], max_reproj_px=1.0,
                                   max_rel_depth=0.01)
            agree.append((cnt >= 2).mean())
            gt = scene.proxy.render_depth(cams[i])
            d = maps[i]["depth"]
            m = (d > 0) & np.isfinite(gt)
            good.append((np.abs(d[m] - gt[m]) / gt[m] < 0.02).mean())
        return float(np.mean(agree)), float(np.mean(good))

    (a1, g1), (a2, g2) = scores(first), scores(second)
    # measured: pixels two neighbours agree with 0.195 -> 0.257, depth within 2 % of the
    # truth 0.553 -> 0.620
    assert a2 > a1 + 0.03, (a1, a2)
    assert g2 > g1 + 0.02, (g1, g2)


def test_forward_walk_neighbours_cover_near_and_far():
    # a camera walking along +z down a corridor of sparse points: near points at the image
    # borders need the previous views (similar scale), far ones in the middle farther views
    cams = [_cam([0, 0, 0.5 * k], width=160, height=120, f=100) for k in range(12)]
    rng = np.random.default_rng(0)
    z = rng.uniform(0.5, 30, 4000)
    side = rng.choice([-1.0, 1.0], 4000)
    pts = np.column_stack([side * 1.5 + rng.normal(0, 0.05, 4000), rng.uniform(-1, 1, 4000),
                           z])
    near_far = select_neighbours(cams, np.full(12, 5.0), 4, points=pts)
    nb = near_far[8]
    assert 7 in nb  # the previous view sees the near walls at about the same scale
    assert any(j <= 5 for j in nb)  # and some farther one gives the far middle parallax

