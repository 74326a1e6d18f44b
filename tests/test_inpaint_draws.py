"""Choosing among the plane stage's draws by photo-consistency (inpaint_planes.draws)."""

import dataclasses

import numpy as np
from inpaint_fixture import make_box_room

from mvframe import RunContext
from mvframe_inpaint_planes import draws
from mvframe_inpaint_planes.assignment import lines_and_bends
from mvframe_inpaint_planes.planes import estimate_planes, orient_bases


def _draw(planes):
    return draws.Draw(planes, *lines_and_bends(planes, near=0.3))


def test_the_draw_whose_planes_lie_on_the_surface_scores_best(tmp_path):
    """The box room (a red box against the wall y = -3, exact proxy): its planes as found,
    against the same planes with that wall moved 10 or 25 cm towards the cameras. Carried
    through the moved wall, the wall pixels around the box land on other colours in the
    other views, and the more so the further it moved."""
    scene, _, masks = make_box_room(tmp_path / "scene", views=6, width=128, height=96)
    planes = estimate_planes(scene, max_planes=8, seed=1)
    wall = [i for i, p in enumerate(planes) if p.normal @ [0, 1, 0] > 0.99]
    assert len(wall) == 1 and abs(planes[wall[0]].d + 3.0) < 0.02

    def moved(by):
        out = [dataclasses.replace(p) for p in planes]
        out[wall[0]] = dataclasses.replace(out[wall[0]], d=out[wall[0]].d + by)
        orient_bases(out, scene.up)
        return out

    ctx = RunContext.create(executor="serial", quiet=True)
    scores = draws.photo_consistency(scene, masks, [_draw(moved(0.25)), _draw(planes),
                                                    _draw(moved(0.10))], 0.3, ctx)
    assert np.all(np.isfinite(scores))
    assert scores[1] < scores[2] < scores[0]
    # nothing selected: nothing to score
    empty = {vid: np.zeros_like(m) for vid, m in masks.items()}
    assert np.all(np.isinf(draws.photo_consistency(scene, empty, [_draw(planes)], 0.3, ctx)))
