"""The proxy cleaning of 3.4.3.3 (plugins/inpaint_planes/proxyfill.py): the thesis's rule
and the vote, on a box in a room whose masks miss it in one view (as where an MVS proxy
lacks the occluder that hides an object, or fattens it past its silhouette)."""

import numpy as np
import pytest
import trimesh
from inpaint_fixture import BOX

from mvframe import Camera, Proxy, RunContext, Scene
from mvframe.core.example import box_mesh, room_proxy
from mvframe_inpaint_planes.proxyfill import kept_faces

W, H = 160, 120


def _scene(tmp_path):
    room = room_proxy()
    bv, bf = box_mesh(*BOX)
    bv, bf = trimesh.remesh.subdivide_to_size(bv, bf, max_edge=0.1)
    full = Proxy(np.concatenate([room.vertices, bv]),
                 np.concatenate([room.faces, bf + len(room.vertices)]))
    cams = []
    for i in range(6):
        a = np.pi * (0.15 + 0.7 * i / 5)
        eye = np.array([3.2 * np.cos(a) + 0.5, 2.0 * np.sin(a), 1.5])
        cams.append(Camera.look_at(f"v{i:03d}", eye, [2.1, -2.8, 0.6], (0, 0, 1), W, H,
                                   fov_x_degrees=75.0))
    staging = tmp_path / "staging"
    scene = Scene.new(staging, cams, [staging / "x.png"] * len(cams), name="box",
                      up=(0, 0, 1), metric_scale=1.0)
    nf = len(room.faces)
    masks = {}
    for cam in cams:
        scene.set_image(cam.id, np.full((H, W, 3), 0.5, np.float32), "srgb16")
        o, d = cam.rays()
        masks[cam.id] = (full.intersect(o, d.reshape(-1, 3)).face >= nf).reshape(H, W)
    scene.set_proxy(full)
    scene.save(tmp_path / "scene")
    return Scene.load(tmp_path / "scene"), masks, nf


def test_the_vote_removes_an_object_one_view_fails_to_mask(tmp_path):
    scene, masks, nf = _scene(tmp_path)
    ctx = RunContext(cache_dir=tmp_path / "cache")
    assert masks["v002"].sum() > 100 and sum(m.any() for m in masks.values()) >= 4
    exact = {r: kept_faces(scene, masks, ctx, rule=r) for r in ("visible", "vote")}
    # exact masks: both rules keep the room and remove the box (but its sides no view
    # sees: nothing shows them in a target); the vote removes all the thesis's rule does
    assert exact["visible"][:nf].all() and exact["vote"][:nf].all()
    seen = ~exact["visible"]
    assert seen[nf:].mean() > 0.5
    assert not (exact["vote"] & seen).any()
    # v002 shows the box unmasked: the thesis's rule keeps what v002 sees of it, the
    # vote (seen in more targets than outside them) still removes it
    partial = dict(masks, v002=np.zeros((H, W), bool))
    visible = kept_faces(scene, partial, ctx, rule="visible")
    vote = kept_faces(scene, partial, ctx, rule="vote")
    assert visible[seen].mean() > 0.2  # measured 0.28: what v002 sees of the box
    assert vote[seen].mean() < 0.1  # measured 0.05
    assert visible[:nf].all() and vote[:nf].all()
    with pytest.raises(ValueError, match="cleaning rule"):
        kept_faces(scene, masks, ctx, rule="any")
