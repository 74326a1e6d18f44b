"""Filesystem helpers: scene-relative paths, content digests, outputs that appear whole."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import uuid
from collections.abc import Iterator
from pathlib import Path, PurePosixPath

from .errors import InputError, SceneFormatError


def check_relative(path: str) -> str:
    """Validate a path stored in ``scene.json``: relative, POSIX, staying inside the folder."""
    if not path or path.strip() != path:
        raise ValueError("path must be a non-empty string without surrounding spaces")
    p = PurePosixPath(path)
    if p.is_absolute() or "\\" in path or (len(path) > 1 and path[1] == ":"):
        raise ValueError(f"path {path!r} must be relative to the scene folder")
    depth = 0
    for part in p.parts:
        depth += -1 if part == ".." else (0 if part == "." else 1)
        if depth < 0:
            raise ValueError(f"path {path!r} escapes the scene folder")
    return path


def resolve_inside(root: Path, rel: str, what: str) -> Path:
    """``root / rel`` after following symlinks; refuses anything outside ``root``."""
    root_r = root.resolve()
    p = (root / rel).resolve()
    if p != root_r and root_r not in p.parents:
        raise SceneFormatError(f"{root / 'scene.json'}: {what}: path {rel!r} escapes the scene "
                               "folder")
    return p


_digest_memo: dict[tuple[str, int, int], str] = {}


def file_digest(path: Path) -> str:
    """sha256 of a file's bytes (memoised on path, size and modification time)."""
    st = path.stat()
    key = (str(path), st.st_size, st.st_mtime_ns)
    d = _digest_memo.get(key)
    if d is None:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        d = h.hexdigest()
        _digest_memo[key] = d
    return d


def tree_digest(path: Path) -> str:
    """Digest of a file, or of every file under a folder (names and contents)."""
    if path.is_file():
        return file_digest(path)
    h = hashlib.sha256()
    for p in sorted(q for q in path.rglob("*") if q.is_file()):
        h.update(str(p.relative_to(path)).encode())
        h.update(file_digest(p).encode())
    return h.hexdigest()


def check_output_target(target: Path, overwrite: bool, inputs: tuple[Path, ...] = ()) -> None:
    """Refuse an output that exists (unless overwrite), or that lies inside or over an input."""
    t = target.resolve()
    for inp in inputs:
        i = inp.resolve()
        if t == i or i in t.parents or t in i.parents:
            raise InputError(f"--out {target}: must not be, contain or lie inside the input {inp}")
    if target.exists() and not overwrite:
        raise InputError(f"--out {target}: already exists (choose another folder or pass "
                         "--overwrite)")


@contextlib.contextmanager
def atomic_directory(target: str | Path, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder beside ``target``; rename it into place on success.

    On any exception (or interrupt) the temporary folder is removed and ``target`` is left
    as it was, so an output appears whole or not at all.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    if target.exists() and not overwrite:
        raise InputError(f"{target}: already exists (choose another folder or pass --overwrite)")
    try:
        parent.mkdir(parents=True, exist_ok=True)
        tmp = parent / f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        tmp.mkdir()
    except OSError as exc:
        raise InputError(f"{target}: cannot write the output there ({exc.strerror})") from None
    try:
        yield tmp
        if target.exists():
            old = parent / f".{target.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(target, old)
            os.replace(tmp, target)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, target)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


@contextlib.contextmanager
def atomic_file(target: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``target``; rename it over ``target`` on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.parent / f".{target.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        yield tmp
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise
