"""The procedural layout, parameters and sun convention of `mvframe synth outdoor` (no
rendering)."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from mvframe_datasets.plugin import mvframe_synthesizers
from mvframe_datasets.synth import OutdoorParams, OutdoorSynthesizer, layout, truth


def test_registered_through_the_plugin_hook():
    syn = mvframe_synthesizers()
    assert OutdoorSynthesizer in syn and OutdoorSynthesizer.name == "outdoor"
    assert OutdoorSynthesizer.Params is OutdoorParams and OutdoorSynthesizer.summary


@pytest.mark.parametrize(("field", "value", "words"), [
    ("size", "0x0", "at least 16"),
    ("size", "640", "WIDTHxHEIGHT"),
    ("views", 1, "at least 2 views"),
    ("suns", 0, "greater than or equal to 1"),
    ("spp", 0, "greater than or equal to 1"),
])
def test_bad_params_name_the_option(field, value, words):
    with pytest.raises(ValidationError) as e:
        OutdoorParams(**{field: value})
    err = e.value.errors()[0]
    assert err["loc"] == (field,) and words in err["msg"]


def test_eval_suns_cannot_exceed_suns():
    with pytest.raises(ValidationError, match="eval_suns"):
        OutdoorParams(suns=2, eval_suns=3)
    assert OutdoorParams(size=" 320X240 ").width_height == (320, 240)


def test_sun_convention_round_trips():
    for az, el in [(0, 0), (90, 30), (200, 60), (359, 5)]:
        d = truth.sun_vector(az, el)
        assert np.isclose(np.linalg.norm(d), 1)
        assert np.allclose(truth.sun_angles(d), (az, el))
    assert np.allclose(truth.sun_vector(90, 0), [0, 1, 0], atol=1e-12)
    assert np.allclose(truth.sun_vector(0, 90), [0, 0, 1], atol=1e-12)


def test_sun_positions_spread():
    pos = truth.sun_positions(np.random.default_rng(1), 8)
    az = np.sort([a for a, _ in pos])
    gaps = np.diff(np.concatenate([az, [az[0] + 360]]))
    assert gaps.min() > 15 and gaps.max() < 90
    el = [e for _, e in pos]
    assert min(el) >= 12 and max(el) <= 70 and np.ptp(el) > 30 and 30 <= el[0] <= 55


@pytest.mark.parametrize("variant", ["street", "courtyard"])
def test_layout_is_deterministic_and_complete(variant):
    a = layout.build(4, 5, (64, 48), variant)
    b = layout.build(4, 5, (64, 48), variant)
    c = layout.build(5, 5, (64, 48), variant)
    assert [p.name for p in a.parts] == [p.name for p in b.parts]
    assert all(np.array_equal(p.vertices, q.vertices) for p, q in zip(a.parts, b.parts,
                                                                       strict=True))
    assert all(np.array_equal(a.materials[k].texture, b.materials[k].texture)
               for k in a.materials if a.materials[k].texture is not None)
    assert a.cameras == b.cameras and a.cameras != c.cameras
    kinds = {p.kind for p in a.parts}
    assert {"ground", "facade", "tree", "pergola", "car", "person"} <= kinds
    assert {p.kind for p in a.parts if p.removable} == {"car", "person"}
    for p in a.parts:
        assert p.faces.max() < len(p.vertices) and p.uv.shape == (len(p.vertices), 2)
    # eye height with jitter, strong overlap: neighbours close and looking alike
    centres = np.array([cam.center for cam in a.cameras])
    assert np.all(np.abs(centres[:, 2] - 1.6) < 0.2)
    steps = np.linalg.norm(np.diff(centres, axis=0), axis=1)
    assert steps.max() < 3.0
    fwd = np.array([cam.forward for cam in a.cameras])
    assert np.einsum("ij,ij->i", fwd[1:], fwd[:-1]).min() > np.cos(np.radians(30))


def test_cameras_keep_clear_of_the_geometry():
    # seed 32's courtyard drew a tree trunk where its camera v005 stood (a black image)
    from mvframe import Proxy
    from mvframe_datasets.synth.meshes import merge

    lay = layout.build(32, 8, (64, 48), "courtyard")
    mesh = Proxy(*merge([(p.vertices, p.faces) for p in lay.parts]))
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for cam in lay.cameras:
        t = mesh.intersect(np.broadcast_to(cam.center, d.shape).copy(), d).t
        assert t.min() > 0.3, cam.id
    # a camera that was clear is left where it was drawn
    assert layout._clear_cameras(lay.parts, lay.cameras) == lay.cameras
