"""The native adapter: mvframe's own scene folders (``scene.json``), loaded and derived into
the staging folder so the import yields an editable copy."""

from __future__ import annotations

from pathlib import Path

from mvframe import DatasetAdapter, NoParams, Params, RunContext, Scene

SCENE_FORMAT = "mvframe.scene"


class NativeAdapter(DatasetAdapter):
    name = "mvframe"
    summary = "an mvframe scene folder (scene.json)"
    looks_for = "mvframe: a scene folder with scene.json (format mvframe.scene)"
    Params = NoParams

    def detect(self, path: Path) -> float:
        sj = Path(path) / "scene.json"
        if not sj.is_file():
            return 0.0
        try:
            with open(sj, "rb") as f:
                head = f.read(4096).decode("utf-8", errors="replace")
        except OSError:
            return 0.0
        return 1.0 if f'"{SCENE_FORMAT}"' in head or "mvframe.scene" in head else 0.0

    def load(self, path: Path, params: Params, staging: Path, ctx: RunContext) -> Scene:
        return Scene.load(Path(path)).derive(staging)

