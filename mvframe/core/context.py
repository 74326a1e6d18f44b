"""The RunContext: what a run hands every component (executor for per-view work, progress,
cache folder, seed, thread count, logger, scratch space)."""

from __future__ import annotations

import atexit
import logging
import os
import shutil
import sys
import tempfile
import time
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

import numba

from .errors import InputError

# numba tries TBB first, and finds the libtbb open3d loads (older than numba asks for):
# every run that reached a parallel kernel after open3d was imported printed a
# NumbaWarning before numba took OpenMP. OpenMP first, then TBB, then numba's workqueue.
numba.config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]  # type: ignore[attr-defined]

T = TypeVar("T")
R = TypeVar("R")

log = logging.getLogger("mvframe")

#: scratch folders that contexts of this process made for themselves and have not yet
#: removed (:meth:`RunContext.close`); what is left of them goes when the process exits, so
#: a context its caller never closed leaves nothing in the temporary folder
_SCRATCH_ROOTS: set[Path] = set()


@atexit.register
def _remove_scratch_roots() -> None:
    for p in list(_SCRATCH_ROOTS):
        shutil.rmtree(p, ignore_errors=True)
    _SCRATCH_ROOTS.clear()


class Progress:
    """Progress lines on stderr (``label: k/n``), at most one a second, plus the last."""

    def __init__(self, enabled: bool = True, stream=None):
        self.enabled = enabled
        self._stream = stream  # None: sys.stderr when printing (and picklable)

    @property
    def stream(self):
        return self._stream or sys.stderr

    def track(self, label: str, total: int):
        return _Tracker(self, label, total)


class _Tracker:
    def __init__(self, progress: Progress, label: str, total: int):
        self.p, self.label, self.total, self.done = progress, label, total, 0
        self.last = 0.0
        self.t0 = time.monotonic()

    def advance(self, k: int = 1) -> None:
        self.done += k
        now = time.monotonic()
        if self.p.enabled and (now - self.last >= 1.0 or self.done >= self.total):
            self.last = now
            print(f"{self.label}: {self.done}/{self.total} ({now - self.t0:.1f} s)",
                  file=self.p.stream, flush=True)


class Executor:
    """Maps a function over items (per-view work), preserving order.

    ``fn`` and the items must be picklable for the process and Ray executors: use a
    module-level function and pass paths and small objects, not images.
    """

    kind = "serial"

    def map(self, fn: Callable[[T], R], items: Sequence[T]) -> Iterable[R]:
        return map(fn, items)

    def close(self) -> None:
        pass


class ThreadExecutor(Executor):
    kind = "threads"

    def __init__(self, workers: int):
        self.workers = workers
        self._pool = ThreadPoolExecutor(workers) if workers > 1 else None

    def map(self, fn, items):
        if self._pool is None or len(items) <= 1:
            return map(fn, items)
        return self._pool.map(fn, items)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()


class ProcessExecutor(Executor):
    kind = "processes"

    def __init__(self, workers: int):
        self.workers = workers
        # spawned, not forked: a child forked after torch or numba started their OpenMP
        # thread pools deadlocks in its first parallel region (the relight editor did)
        import multiprocessing

        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))

    def map(self, fn, items):
        return self._pool.map(fn, items)

    def close(self) -> None:
        self._pool.shutdown()


class RayExecutor(Executor):
    """Spreads per-view work over a Ray cluster (``--executor ray`` or ``ray:ADDRESS``)."""

    kind = "ray"

    def __init__(self, address: str | None = None, threads: int | None = None):
        try:
            import ray
        except ImportError:
            raise InputError("--executor ray: Ray is not installed (pip install "
                             "'mvframe[ray]')") from None
        self._ray = ray
        # a local cluster runs one task per CPU it was given; a remote one, unknown here
        self.workers = threads if (threads and not address) else 1
        if not ray.is_initialized():
            kw: dict[str, Any] = {"ignore_reinit_error": True, "log_to_driver": False}
            if address:
                kw["address"] = address
            elif threads:
                kw["num_cpus"] = threads
            ray.init(**kw)
        self._remote: dict[Callable[..., Any], Any] = {}

    def map(self, fn, items):
        ray = self._ray
        rf = self._remote.get(fn)
        if rf is None:
            rf = self._remote[fn] = ray.remote(fn)
        refs = [rf.remote(it) for it in items]
        for r in refs:
            yield ray.get(r)


def make_executor(spec: str, threads: int) -> Executor:
    """``serial``, ``threads`` (default), ``processes``, ``ray`` or ``ray:ADDRESS``."""
    kind, _, addr = spec.partition(":")
    if kind == "serial":
        return Executor()
    if kind in ("threads", "local"):
        return ThreadExecutor(threads)
    if kind == "processes":
        return ProcessExecutor(threads)
    if kind == "ray":
        return RayExecutor(addr or None, threads)
    raise InputError(f"--executor {spec}: unknown executor (serial, threads, processes, ray, "
                     "ray:ADDRESS)")


def default_cache_dir() -> Path:
    env = os.environ.get("MVFRAME_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "mvframe"


def default_threads() -> int:
    env = os.environ.get("MVFRAME_THREADS")
    if env:
        return max(1, int(env))
    return max(1, len(os.sched_getaffinity(0)))


@dataclass
class RunContext:
    """Everything a component may need from the run that invokes it."""

    executor: Executor = field(default_factory=Executor)
    progress: Progress = field(default_factory=lambda: Progress(enabled=False))
    cache_dir: Path = field(default_factory=default_cache_dir)
    seed: int = 0
    threads: int = field(default_factory=default_threads)
    logger: logging.Logger = log
    workdir: Path | None = None
    plugins: Any = None  # the PluginManager, for components that need another by name
    _own_workdir: bool = False

    @classmethod
    def create(cls, executor: str = "threads", threads: int | None = None, seed: int = 0,
               cache_dir: Path | None = None, quiet: bool = False, workdir: Path | None = None,
               plugins: Any = None) -> RunContext:
        threads = threads or default_threads()
        return cls(executor=make_executor(executor, threads), progress=Progress(not quiet),
                   cache_dir=Path(cache_dir) if cache_dir else default_cache_dir(),
                   seed=seed, threads=threads, workdir=workdir, plugins=plugins)

    def map(self, fn: Callable[[T], R], items: Sequence[T], label: str = "",
            tracker: Any = None) -> list[R]:
        """Run ``fn`` on every item through the executor, with progress; ordered results.
        ``tracker``: a ``progress.track(...)`` to advance instead of a new one (work mapped
        in batches, each batch's results written before the next is computed)."""
        items = list(items)
        tr = tracker or self.progress.track(label or getattr(fn, "__name__", "work"),
                                            len(items))
        out = []
        for r in self.executor.map(fn, items):
            out.append(r)
            tr.advance()
        return out

    @property
    def window(self) -> int:
        """Items :meth:`imap` hands the executor at a time: two per worker, so that the
        workers stay busy while only that many tasks and results are held."""
        return 2 * self.workers

    def imap(self, fn: Callable[[T], R], items: Iterable[T], label: str = "",
             total: int | None = None) -> Iterator[R]:
        """:meth:`map` a :attr:`window` at a time, the ordered results yielded as each
        window finishes. For per-view work whose results are whole images (or whose tasks
        carry them): the caller writes each result before the next window is computed, so
        a run holds a window of them however many views the scene has. ``items`` may be a
        generator, so that its tasks are built a window at a time too; ``total``: their
        number, for the progress line, where ``items`` has no ``len``."""
        n = total if total is not None else len(items)  # type: ignore[arg-type]
        tr = self.progress.track(label or getattr(fn, "__name__", "work"), n)
        batch: list[T] = []
        for item in items:
            batch.append(item)
            if len(batch) >= self.window:
                yield from self.map(fn, batch, tracker=tr)
                batch = []
        if batch:
            yield from self.map(fn, batch, tracker=tr)

    def worker(self) -> RunContext:
        """The context that work run through :meth:`map` uses: the same cache folder, seed,
        scratch space and logger, a serial executor, no progress lines, and this run's
        threads shared among the executor's workers. Picklable, so an item may carry it
        to a process or a Ray worker; the plugin manager is reloaded there on first need
        (buffer generators looked up by name)."""
        if self.workdir is None:
            self.scratch("worker").rmdir()  # fix the scratch root now: workers share it
        return RunContext(executor=Executor(), progress=Progress(enabled=False),
                          cache_dir=self.cache_dir, seed=self.seed,
                          threads=max(1, self.threads // self.workers), logger=self.logger,
                          workdir=self.workdir)

    @property
    def workers(self) -> int:
        """How many items the executor runs at once (1 for the serial one)."""
        return max(1, int(getattr(self.executor, "workers", 1) or 1))

    def scratch(self, name: str = "step") -> Path:
        """A new empty folder for intermediate files of this run."""
        if self.workdir is None:
            self.workdir = Path(tempfile.mkdtemp(prefix="mvframe-"))
            self._own_workdir = True
            _SCRATCH_ROOTS.add(self.workdir)
        p = self.workdir / f"{name}-{uuid.uuid4().hex[:6]}"
        p.mkdir(parents=True)
        return p

    def derive(self, scene, name: str = "edit"):
        """An editable copy of ``scene`` staged in a new scratch folder (what editors return)."""
        return scene.derive(self.scratch(name))

    def buffers(self):
        """The on-disk buffer cache of this run (see :mod:`mvframe.core.buffers`)."""
        from .buffers import BufferCache

        return BufferCache(self.cache_dir / "buffers", self)

    def close(self) -> None:
        """Stop the executor and remove scratch space this context created itself."""
        self.executor.close()
        if self._own_workdir and self.workdir is not None:
            shutil.rmtree(self.workdir, ignore_errors=True)
            _SCRATCH_ROOTS.discard(self.workdir)
            self.workdir = None
            self._own_workdir = False
