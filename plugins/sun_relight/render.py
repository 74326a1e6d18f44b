"""The ``relight`` renderer: relit novel views (thesis 4.5.6.3).

    mvframe render SCENE --renderer relight --camera cams.json --sun 135,30 --out frames/

A novel view is first rendered by an image-based renderer from the captured views
(``--base``, default ``ulr``); the relighting network is then applied to that image with
buffers computed at the novel camera: shadow masks for both suns cast on the proxy, RGB
shadow images reprojected from the captured views, illumination buffers. Relighting the
rendered view (rather than rendering relit inputs) keeps the new shadows where the proxy
puts them for this viewpoint, and costs one network pass per frame.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import Field, field_validator

import mvframe

from .editor import (
    AUTO_CUE_HELP,
    SUN_HELP,
    AutoCue,
    check_sun_text,
    relight_view,
    source_sun_of,
    target_sun_of,
    weights_file,
)


class RelightRenderParams(mvframe.Params):
    sun: str = Field(description=SUN_HELP)
    cloudiness: float = Field(0.0, ge=0, le=1, description="0 sunny ... 1 overcast")
    source_sun: str | None = Field(None, description="the captured sun: AZ,EL, 'auto', "
                                   "'capture' or a time as for --sun (default: the scene's "
                                   "lighting.sun)")
    source_from_shadow: str | None = Field(None, description="the captured sun from a caster "
                                           "point and its shadow: X,Y,Z:X,Y,Z")
    auto_cue: AutoCue = Field("detector", description=AUTO_CUE_HELP)
    weights: str | None = Field(None, description="network weights (default: the shipped)")
    base: str = Field("ulr", description="renderer of the novel view before relighting")

    @field_validator("sun")
    @classmethod
    def _sun(cls, v: str) -> str:
        return check_sun_text(v)


class RelightRenderer(mvframe.Renderer):
    """Render a novel view with ``--base`` (ULR), then relight it for ``--sun`` with
    buffers of the novel camera (4.5.6.3)."""

    name = "relight"
    summary = "relit novel views: IBR (ulr) then the relighting network at the new camera"
    requires = ("proxy",)
    Params = RelightRenderParams

    def __init__(self) -> None:
        self._memo: dict[tuple, Any] = {}  # per scene: suns, model (a path renders many)

    def _setup(self, scene: mvframe.Scene, params: RelightRenderParams,
               ctx: mvframe.RunContext):
        key = (str(scene.root), params.model_dump_json())
        if key not in self._memo:
            from .network import load_weights  # torch: on use

            target = target_sun_of(scene, params.sun)
            source = source_sun_of(scene, params, ctx)  # its option checks included
            model, _ = load_weights(weights_file(params))
            if ctx.plugins is None:
                raise mvframe.RequirementError("render relight: needs the plugin manager to "
                                               f"find the base renderer {params.base!r}")
            if params.base == self.name:
                raise mvframe.InputError("render relight: --base cannot be relight itself")
            base = ctx.plugins.get("renderer", params.base)
            self._memo[key] = (source, target, model, base)
        return self._memo[key]

    def render(self, scene: mvframe.Scene, camera: mvframe.Camera,
               params: RelightRenderParams, ctx: mvframe.RunContext,
               exclude: tuple[str, ...] = ()) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        source, target, model, base = self._setup(scene, params, ctx)
        img, aux = base.render(scene, camera, base.Params(), ctx, exclude=exclude)
        # the novel camera as a view: its buffers depend on the camera and proxy only
        view = mvframe.View(id=camera.id, camera=camera, image_path=Path(os.devnull))
        relit = relight_view(scene, view, source, target, params.cloudiness, model, ctx,
                             image=img)
        return relit, aux
