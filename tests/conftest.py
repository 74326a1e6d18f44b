"""Shared fixtures: generated scenes and a helper that runs the command line."""

from __future__ import annotations

import hashlib
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
REAL_DATA = REPO.parent / "shared" / "data" / "real"
MVFRAME = str(Path(sys.executable).with_name("mvframe"))


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("cache")
    os.environ["MVFRAME_CACHE_DIR"] = str(d)
    return d


@pytest.fixture(scope="session")
def room(tmp_path_factory, cache_dir) -> Path:
    """The example room, 12 views at 160x120, with its exact proxy (read-only: copy it
    before changing anything)."""
    from mvframe.core.example import make_room_scene

    out = tmp_path_factory.mktemp("scenes") / "room"
    make_room_scene(out, views=12, width=160, height=120, seed=0)
    return out


def run_cli(*args: str, cwd: Path | None = None, env: dict | None = None):
    """Run ``mvframe ARGS`` in a subprocess; returns the CompletedProcess."""
    e = dict(os.environ)
    e.update(env or {})
    return subprocess.run([MVFRAME, *map(str, args)], capture_output=True, text=True, cwd=cwd,
                          env=e, timeout=600)


def tree_hash(folder: Path) -> str:
    """Digest of every file (names and bytes) under a folder: proves inputs unchanged."""
    h = hashlib.sha256()
    for p in sorted(folder.rglob("*")):
        if p.is_file():
            h.update(str(p.relative_to(folder)).encode())
            h.update(p.read_bytes())
    return h.hexdigest()


@pytest.fixture(scope="session")
def thirdparty_installed() -> bool:
    """The test plugin distribution under tests/thirdparty_plugin, installed into the
    environment (``make test`` installs it; this does it when run by bare pytest)."""
    import importlib.metadata as md

    names = {ep.name for ep in md.entry_points(group="mvframe.plugins")}
    if "thirdparty" not in names:
        subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--no-deps",
                        "--no-build-isolation", "-e", str(REPO / "tests" / "thirdparty_plugin")],
                       check=True)
    return True
