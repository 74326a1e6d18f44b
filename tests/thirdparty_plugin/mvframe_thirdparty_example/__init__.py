"""A minimal third-party mvframe plugin: the editor ``exposure`` scales every view's
image by 2**stops (it is also the plugin-author guide's example)."""

from __future__ import annotations

from pydantic import Field

import mvframe


class ExposureParams(mvframe.Params):
    stops: float = Field(1.0, ge=-10, le=10, description="exposure change in stops")
    view: str | None = Field(None, description="only this view (default: all)")


def _apply_one(job: tuple[mvframe.View, float]):
    view, gain = job
    return view.id, view.image() * gain


class Exposure(mvframe.Editor):
    """Change the exposure of the images by a number of stops."""

    name = "exposure"
    summary = "scale image exposure by 2**stops"
    Params = ExposureParams

    def check(self, scene: mvframe.Scene, params: ExposureParams) -> None:
        if params.view is not None:
            scene.view(params.view)  # raises InputError naming the existing views

    def apply(self, scene: mvframe.Scene, params: ExposureParams,
              ctx: mvframe.RunContext) -> mvframe.Scene:
        out = ctx.derive(scene, self.name)
        views = [v for v in scene.views if params.view in (None, v.id)]
        for view_id, image in ctx.map(_apply_one, [(v, 2.0**params.stops) for v in views],
                                      label="exposure"):
            out.set_image(view_id, image)
        return out




class ReliefParams(mvframe.Params):
    light: tuple[float, float, float] = Field((0.0, 0.0, 1.0),
                                              description="world direction towards the light")
    strength: float = Field(0.5, ge=0, le=1, description="how much the shading darkens")


class Relief(mvframe.Editor):
    """Shade every image by the proxy's normals (needs a proxy): a buffer-using editor."""

    name = "relief"
    summary = "shade images by proxy normals"
    requires = ("proxy",)
    Params = ReliefParams

    def apply(self, scene, params: ReliefParams, ctx):
        import numpy as np

        out = ctx.derive(scene, self.name)
        light = np.asarray(params.light) / np.linalg.norm(params.light)
        cache = ctx.buffers()
        for view in scene.views:
            normals = cache.get("normals", scene, view).data
            shade = 1 - params.strength + params.strength * np.clip(normals @ light, 0, 1)
            out.set_image(view.id, view.image() * shade[..., None].astype(np.float32))
        return out


@mvframe.hookimpl
def mvframe_editors():
    return [Exposure, Relief]
