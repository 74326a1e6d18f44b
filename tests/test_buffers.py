"""The buffer cache: keys follow content; results are reused."""

import numpy as np

from mvframe import RunContext, Scene
from mvframe.core.ulr import DepthBuffer


def test_cache_hits_and_keys(room, tmp_path):
    ctx = RunContext(cache_dir=tmp_path / "cache")
    s = Scene.load(room)
    bc = ctx.buffers()
    v = s.views[0]
    a = bc.get(DepthBuffer, s, v)
    b = bc.get("depth", s, v)
    assert bc.misses == 1 and bc.hits == 1
    np.testing.assert_array_equal(a.data, b.data)
    assert a.channels == ("depth",) and a.data.shape == (120, 160, 1)
    # the depth of a view's centre pixel equals a direct proxy ray cast
    direct = s.proxy.render_depth(v.camera)
    np.testing.assert_allclose(a.channel("depth"), np.where(np.isfinite(direct), direct, 0))
    # another view, another key; a changed proxy, another key
    assert bc.key(DepthBuffer(), s, s.views[1], DepthBuffer.Params()) != a.key
    d = s.derive(tmp_path / "work")
    from mvframe import Proxy

    p = s.proxy
    d.set_proxy(Proxy(p.vertices * 1.01, p.faces))
    assert bc.get(DepthBuffer, d, d.views[0]).key != a.key
