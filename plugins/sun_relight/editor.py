"""The ``relight`` editor: move the sun in every view (thesis 4.5), with the captured
shadows removed and new ones cast consistently, by the geometry-aware network of 4.3."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator

import mvframe

from .buffers import relight_inputs
from .estimate import estimate_source_sun
from .sun import (
    az_el_from_direction,
    check_above_horizon,
    parse_az_el,
    parse_shadow_pair,
    sun_frame,
    sun_from_shadow_pair,
    sun_from_text,
)

#: the weights `mvframe train sun_relight` produced and the editor uses by default
SHIPPED_WEIGHTS = Path(__file__).resolve().parent / "weights" / "sun_relight.safetensors"


AutoCue = Literal["detector", "luminance"]
AUTO_CUE_HELP = ("what --source-sun auto compares the proxy's shadows with: the shipped "
                 "shadow detector's output, or the photos' log luminance (its first cue; "
                 "docs/relight.md)")


SUN_HELP = ("target sun: AZIMUTH,ELEVATION in degrees (scene frame: see docs/relight.md), "
            "or a time, HH:MM on the capture's day or an ISO time with its offset, for the "
            "sun then over the photos' GPS positions")


def check_sun_text(text: str) -> str:
    """Validate ``--sun``'s syntax (AZ,EL or a time) before the scene is read."""
    if not mvframe.geo.is_time_text(text):
        parse_az_el(text, "--sun")
    return text


def timed_sun(scene, text: str | None, option: str, placed=None):
    """The sun (:class:`mvframe.geo.CaptureSun`) at ``text`` when it is a time (HH:MM on
    the capture's day, or an ISO time), placed through the views' GPS positions
    (``placed``: :func:`mvframe.geo.register_scene`'s result, fitted here when None); None
    when ``text`` is not a time."""
    if text is None or not mvframe.geo.is_time_text(text):
        return None
    return mvframe.geo.sun_at(scene, mvframe.geo.parse_scene_time(scene, text, option),
                              option, placed)


def resolve_target(scene, text: str) -> tuple[np.ndarray, dict[str, Any]]:
    """``--sun``: AZ,EL in the scene's sun frame, or the sun at a time (:func:`timed_sun`);
    and what the relit scene records of where it came from (``target_sun_time``)."""
    timed = timed_sun(scene, text, "--sun")
    if timed is not None:
        return timed.direction, {"target_sun_time": timed.summary()}
    return sun_from_text(sun_frame(scene), text, "--sun"), {}


def target_sun_of(scene, text: str) -> np.ndarray:
    """The direction of :func:`resolve_target`."""
    return resolve_target(scene, text)[0]


class RelightParams(mvframe.Params):
    sun: str = Field(description=SUN_HELP)
    cloudiness: float = Field(0.0, ge=0, le=1, description="0 sunny ... 1 overcast (4.5.6.1)")
    view: str | None = Field(None, description="relight only this view (default: all)")
    source_sun: str | None = Field(None, description="the captured sun: AZ,EL; 'auto' to "
                                   "estimate it from the shadows the shipped shadow "
                                   "detector finds; 'capture' for the sun at the photos' "
                                   "capture time and GPS positions, or a time as for --sun "
                                   "(default: the scene's lighting.sun)")
    source_from_shadow: str | None = Field(None, description="the captured sun from a caster "
                                           "point and its shadow: X,Y,Z:X,Y,Z (proxy frame)")
    auto_cue: AutoCue = Field("detector", description=AUTO_CUE_HELP)
    weights: str | None = Field(None, description="network weights (.safetensors; default: "
                                "the shipped ones)")
    sun_path: str | None = Field(None, description="JSON list of [azimuth, elevation] or of "
                                 "times (HH:MM, ISO): also "
                                 "write a time-lapse of --view (frames and mp4) under the "
                                 "scene's files")

    @field_validator("sun")
    @classmethod
    def _sun(cls, v: str) -> str:
        return check_sun_text(v)


def resolve_source(scene, params, ctx) -> tuple[np.ndarray, dict[str, Any]]:
    """The captured sun (unit world vector) from ``params``' source options (editor or
    renderer params), in the order of docs/relight.md; and what the relit scene records
    of where it came from (``source_sun_capture`` or ``source_sun_time``). InputError for
    two options at once, a malformed AZ,EL, time or shadow pair, or a missing detector
    file (:func:`check_auto_cue`); RequirementError when ``capture`` or a time lacks the
    capture metadata, or the scene records no sun and no option gives one."""
    _check_source_options(params)
    frame = sun_frame(scene)
    if params.source_from_shadow is not None:
        caster, shadow = parse_shadow_pair(params.source_from_shadow)
        return sun_from_shadow_pair(caster, shadow, frame), {}
    if params.source_sun == "auto":
        return estimate_source_sun(scene, ctx, cue=params.auto_cue).direction, {}
    if params.source_sun == "capture":
        cs = mvframe.geo.capture_sun(scene)
        return cs.direction, {"source_sun_capture": cs.summary()}
    if (timed := timed_sun(scene, params.source_sun, "--source-sun")) is not None:
        return timed.direction, {"source_sun_time": timed.summary()}
    if params.source_sun is not None:
        return sun_from_text(frame, params.source_sun, "--source-sun"), {}
    if scene.lighting.sun is None:
        raise mvframe.RequirementError(
            "relight: the scene records no sun direction: give --source-sun AZ,EL, "
            "--source-sun auto, --source-sun capture or --source-from-shadow X,Y,Z:X,Y,Z")
    return check_above_horizon(frame, np.asarray(scene.lighting.sun.direction),
                               "the scene's sun"), {}


def source_sun_of(scene, params, ctx) -> np.ndarray:
    """The direction of :func:`resolve_source`."""
    return resolve_source(scene, params, ctx)[0]


def check_source(scene, params) -> None:
    """The source-sun options of ``params`` (editor or renderer) before any work:
    :func:`resolve_source` for every option but ``auto``, whose estimate is the work
    itself (its options alone are checked)."""
    if params.source_sun == "auto":
        _check_source_options(params)
    else:
        resolve_source(scene, params, None)


def _check_source_options(params) -> None:
    """What needs no scene: one source option at most, the detector's weights for auto."""
    if params.source_sun is not None and params.source_from_shadow is not None:
        raise mvframe.InputError("give --source-sun or --source-from-shadow, not both")
    check_auto_cue(params)


def check_auto_cue(params) -> None:
    """``--source-sun auto`` with the detector cue needs the shipped detector's weights
    (editor or renderer params): InputError naming the file when it is missing."""
    if params.source_sun != "auto" or params.auto_cue != "detector":
        return
    from . import detector  # torch: the relighting that follows needs it too

    if not detector.SHIPPED_DETECTOR.is_file():
        raise mvframe.InputError(
            f"--source-sun auto: shadow detector weights {detector.SHIPPED_DETECTOR} not "
            "found (train them with `mvframe train sun_shadows`, or give --auto-cue "
            "luminance)")


def weights_file(params) -> Path:
    """``params.weights`` or the shipped weights; InputError when the file is missing."""
    p = Path(params.weights) if params.weights else SHIPPED_WEIGHTS
    if not p.is_file():
        raise mvframe.InputError(f"relight: weights file {p} not found (train them with "
                                 "`mvframe train sun_relight` or pass --weights)")
    return p


@dataclass(frozen=True)
class _ViewTask:
    """One view to relight, for the executor: the scene (its proxy and images are read
    where the task runs), the suns, and the weights file (loaded once per process)."""

    scene: mvframe.Scene
    view_id: str
    source: tuple[float, float, float]
    target: tuple[float, float, float]
    cloudiness: float
    weights: Path
    ctx: mvframe.RunContext


@functools.lru_cache(maxsize=2)
def _model(weights: Path):
    from .network import load_weights

    return load_weights(weights)[0]


def _relight_task(task: _ViewTask) -> np.ndarray:
    view = task.scene.view(task.view_id)
    return relight_view(task.scene, view, np.asarray(task.source), np.asarray(task.target),
                        task.cloudiness, _model(task.weights), task.ctx)


def relight_view(scene, view, source, target, cloudiness, model, ctx, image=None):
    """The relit linear image (H, W, 3) of one view (or of ``image`` seen from it)."""
    from .network import predict

    inputs = relight_inputs(scene, view, source, target, ctx, image=image,
                            grey_shadows=model.config.grey_shadows)
    return predict(model, inputs, cloudiness=cloudiness)["output"]


class Relight(mvframe.Editor):
    """Relight every view for a new sun direction (thesis chapter 4): shadows of the
    captured sun removed, the new sun's cast consistently, through the proxy."""

    name = "relight"
    summary = "move the sun: multi-view relighting with a geometry-aware network (ch. 4)"
    requires = ("proxy",)
    Params = RelightParams
    demo_params = {"sun": "250,25"}

    def check(self, scene, params: RelightParams) -> None:
        target_sun_of(scene, params.sun)  # below the horizon -> InputError
        weights_file(params)
        if params.view is not None:
            scene.view(params.view)
        check_source(scene, params)
        if params.sun_path is not None:
            _read_path(params.sun_path, scene)

    def apply(self, scene, params: RelightParams, ctx) -> mvframe.Scene:
        frame = sun_frame(scene)
        target, target_record = resolve_target(scene, params.sun)
        source, source_record = resolve_source(scene, params, ctx)
        from .network import load_weights  # torch: imported on use, not at registration

        wfile = weights_file(params)
        model, meta = load_weights(wfile)
        out = ctx.derive(scene, self.name)
        views = [v for v in scene.views if params.view in (None, v.id)]
        worker = ctx.worker()
        tasks = (_ViewTask(scene, v.id, tuple(source), tuple(target), params.cloudiness,
                           wfile, worker) for v in views)
        # a window of views at a time: each relit image is written before the next window
        for vid, image in zip([v.id for v in views], ctx.imap(
                _relight_task, tasks, "relight", total=len(views)), strict=True):
            out.set_image(vid, image)
        out.lighting = mvframe.Lighting(sun=mvframe.Sun(direction=target),
                                        sky=scene.lighting.sky,
                                        indoor_lights=scene.lighting.indoor_lights)
        az, el = az_el_from_direction(frame, source)
        out.metadata["relight"] = {"source_sun_az_el": [az, el],
                                   "target_sun_az_el": self._az_el(frame, params.sun,
                                                                   target),
                                   "cloudiness": params.cloudiness,
                                   "weights": meta.get("name", wfile.name),
                                   **target_record, **source_record}
        if params.sun_path is not None:
            self._timelapse(scene, out, params, source, model, ctx)
        return out

    @staticmethod
    def _az_el(frame, text: str, target: np.ndarray) -> list[float]:
        """The target's AZ,EL as given, or in the sun frame when ``--sun`` was a time."""
        if mvframe.geo.is_time_text(text):
            return list(az_el_from_direction(frame, target))
        return list(parse_az_el(text))

    def _timelapse(self, scene, out, params, source, model, ctx) -> None:
        """Frames and an mp4 of one view under the suns of --sun-path (4.5.6.2)."""
        import cv2

        suns = _read_path(params.sun_path, scene)
        view = scene.view(params.view) if params.view else scene.views[0]
        folder = ctx.scratch("timelapse")
        h, w = view.camera.height, view.camera.width
        vw = cv2.VideoWriter(str(folder / "timelapse.mp4"), cv2.VideoWriter_fourcc(*"mp4v"),
                             12.0, (w, h))
        try:  # each frame written as it is made: a long path holds one frame, not all
            for i, s in enumerate(suns):
                img = relight_view(scene, view, source, s, params.cloudiness, model, ctx)
                mvframe.imageio.write_image(folder / f"frame_{i:04d}.png", img, "srgb8")
                vw.write(np.ascontiguousarray(mvframe.imageio.to_uint8(img)[..., ::-1]))
        finally:
            vw.release()
        out.add_file("timelapse", folder)


def _read_path(path: str, scene) -> list[np.ndarray]:
    """The suns of a ``--sun-path`` file: a JSON list whose entries are ``[azimuth,
    elevation]`` or times as ``--sun`` takes them (``"HH:MM"``, ISO)."""
    frame = sun_frame(scene)
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise mvframe.InputError(f"--sun-path {path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise mvframe.InputError(f"--sun-path {path}: not valid JSON ({exc})") from None
    if not isinstance(data, list) or not data:
        raise mvframe.InputError(f"--sun-path {path}: expected a list of [azimuth, elevation] "
                                 "or of times")
    out, placed = [], None
    for i, item in enumerate(data):
        if isinstance(item, str) and mvframe.geo.is_time_text(item):
            what = f"--sun-path {path} entry {i}"
            placed = placed or mvframe.geo.register_scene(scene, what)  # north fitted once
            out.append(timed_sun(scene, item, what, placed).direction)
            continue
        try:
            az, el = (float(x) for x in item)
        except (TypeError, ValueError):
            raise mvframe.InputError(f"--sun-path {path}: entry {i} is not [azimuth, "
                                     "elevation] or a time (HH:MM, ISO)") from None
        out.append(sun_from_text(frame, f"{az},{el}", f"--sun-path entry {i}"))
    return out
