"""The chain runner: applies editors one after another, each on the previous step's scene,
records every step in the history and writes the result whole or not at all."""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from .components import Component, Params
from .context import RunContext
from .errors import RequirementError
from .paths import atomic_directory, check_output_target
from .plugins import PluginManager
from .scene import Scene, edit_record


@dataclass
class Step:
    """One editor application: its name and validated parameters."""

    editor: str
    params: Params


def check_requirements(component: Component, scene: Scene, kind: str = "editor") -> None:
    """Raise :class:`RequirementError` naming what ``scene`` lacks for ``component``."""
    where = scene.root or "the previous step's output"
    if scene.metadata.get("needs_poses"):
        raise RequirementError(
            f"{kind} {component.name!r}: the scene at {where} has no camera poses yet (imported "
            "without them): run `mvframe reconstruct SCENE --out NEW` first")
    for req in getattr(component, "requires", ()):
        if req == "proxy":
            if not scene.has_proxy:
                raise RequirementError(
                    f"{kind} {component.name!r} needs a proxy (scene geometry) and the scene "
                    f"at {where} has none: run `mvframe reconstruct SCENE --out NEW` first")
        elif req == "lighting.sun":
            if scene.lighting.sun is None:
                raise RequirementError(
                    f"{kind} {component.name!r} needs the scene's sun direction "
                    f"(lighting.sun in scene.json at {where}); give it as an option")
        elif req.startswith("mask:"):
            layer = req[5:]
            if not any(layer in v.mask_paths for v in scene.views):
                raise RequirementError(
                    f"{kind} {component.name!r} needs the mask layer {layer!r}, which no "
                    f"view of the scene at {where} has")
        else:
            raise ValueError(f"{component.name}: unknown requirement {req!r}")


def apply_step(scene: Scene, step: Step, plugins: PluginManager, ctx: RunContext) -> Scene:
    """Run one editor on ``scene`` and return the new scene with its history record."""
    entry = plugins.entry("editor", step.editor)
    assert entry.cls is not None
    editor = entry.cls()
    check_requirements(editor, scene)
    editor.check(scene, step.params)
    digest = scene.digest()
    t0 = time.perf_counter()
    out = editor.apply(scene, step.params, ctx)
    if out is scene or not isinstance(out, Scene) or out.staging is None:
        raise RuntimeError(f"editor {step.editor!r} must return a new scene from ctx.derive()")
    out.add_history(edit_record(step.editor, entry.plugin, entry.version,
                                step.params.model_dump(mode="json"), digest,
                                seconds=round(time.perf_counter() - t0, 3)))
    return out


def run_chain(scene_path: Path, steps: list[Step], out: Path, plugins: PluginManager,
              ctx: RunContext, keep_intermediate: bool = False,
              overwrite: bool = False) -> Scene:
    """Load ``scene_path``, apply ``steps`` in order and write the result to ``out``.

    Intermediate scenes are written to ``out/steps/NN-EDITOR`` with ``keep_intermediate``.
    The input folder is never written to; on failure ``out`` does not appear.
    """
    scene = Scene.load(scene_path)
    for s in steps:  # unknown editors fail before any work
        plugins.entry("editor", s.editor)
    if steps:
        check_requirements(plugins.get("editor", steps[0].editor), scene)
    check_output_target(out, overwrite, inputs=(Path(scene_path),))
    with atomic_directory(out, overwrite=overwrite) as tmp:
        work = tmp / ".work"
        ctx.workdir = work
        for i, step in enumerate(steps, 1):
            ctx.logger.info("step %d/%d: %s", i, len(steps), step.editor)
            scene = apply_step(scene, step, plugins, ctx)
            if keep_intermediate:
                inter = tmp / "steps" / f"{i:02d}-{step.editor}"
                inter.mkdir(parents=True)
                scene.write_into(inter)
        if not steps:
            scene = scene.derive(work / "copy")
        scene.write_into(tmp, move_from=work)
        shutil.rmtree(work, ignore_errors=True)
        ctx.workdir = None
    return Scene.load(out)
