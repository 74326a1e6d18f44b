"""The plugin manager: discovery, broken plugins, conflicts; executors."""

import json
import os
import sys

import pytest

import mvframe
from conftest import run_cli
from mvframe.core.context import ProcessExecutor, ThreadExecutor, make_executor
from mvframe.core.plugins import PluginManager


class Good(mvframe.Editor):
    name = "good"

    def apply(self, scene, params, ctx):
        return ctx.derive(scene)


class Incomplete(mvframe.Editor):  # no apply
    name = "incomplete"


class GoodPlugin:
    @mvframe.hookimpl
    def mvframe_editors(self):
        return [Good, Incomplete]


class Raising:
    @mvframe.hookimpl
    def mvframe_editors(self):
        raise RuntimeError("boom")


class Duplicate:
    @mvframe.hookimpl
    def mvframe_editors(self):
        return [Good]


def test_broken_and_conflicting_components_are_reported_and_skipped():
    pm = PluginManager.load(entry_points=False)
    pm.register(GoodPlugin(), "goodplugin", "1.0")
    pm.register(Raising(), "raising", "0.1")
    pm.register(Duplicate(), "dupe", "2.0")
    assert pm.names("editor") == ["good"]
    assert pm.entry("editor", "good").plugin == "goodplugin"
    status = {(e.plugin, e.name): (e.status, e.error) for e in pm.all()}
    assert status[("raising", "raising")][0] == "broken"
    assert "boom" in status[("raising", "raising")][1]
    assert status[("goodplugin", "incomplete")][0] == "broken"
    assert "apply" in status[("goodplugin", "incomplete")][1]
    assert status[("dupe", "good")][0] == "conflict"
    with pytest.raises(mvframe.UnknownComponentError, match=r"available: good"):
        pm.get("editor", "incomplete")


def test_entry_point_that_fails_to_import(tmp_path, room):
    # a distribution whose plugin module does not exist
    dist = tmp_path / "site" / "broken_plugin-1.0.dist-info"
    dist.mkdir(parents=True)
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: broken-plugin\nVersion: 1.0\n")
    (dist / "entry_points.txt").write_text("[mvframe.plugins]\nbroken = no_such_module_xyz\n")
    env = {"PYTHONPATH": str(tmp_path / "site") + os.pathsep + os.environ.get("PYTHONPATH", "")}
    p = run_cli("plugins", "--json", env=env)
    assert p.returncode == 0, p.stderr
    entries = json.loads(p.stdout)
    broken = [e for e in entries if e["status"] == "broken"]
    assert broken and broken[0]["plugin"] == "broken-plugin:broken"
    assert "no_such_module_xyz" in broken[0]["error"]
    assert any(e["name"] == "ulr" and e["status"] == "ok" for e in entries)
    # the rest of the command line still works
    p = run_cli("-q", "render", room, "--view", "v000", "--out", tmp_path / "r", env=env)
    assert p.returncode == 0, p.stderr


def _square(x):
    return x * x


def test_executors_preserve_order():
    items = list(range(20))
    for ex in (make_executor("serial", 2), ThreadExecutor(2), ProcessExecutor(2)):
        try:
            assert list(ex.map(_square, items)) == [i * i for i in items]
        finally:
            ex.close()
    with pytest.raises(mvframe.InputError, match="unknown executor"):
        make_executor("gpu-farm", 2)


def test_ray_executor_runs_per_view_work(room):
    pytest.importorskip("ray")
    from mvframe.core.imageio import image_size

    paths = [v.image_path for v in mvframe.Scene.load(room).views]
    ex = make_executor("ray", 2)
    try:
        assert list(ex.map(image_size, paths)) == [(160, 120)] * len(paths)
    finally:
        import ray

        ray.shutdown()


def test_run_context_map_reports_progress(capsys):
    ctx = mvframe.RunContext.create(executor="threads", threads=2)
    try:
        assert ctx.map(_square, [1, 2, 3], label="squares") == [1, 4, 9]
    finally:
        ctx.close()
    err = capsys.readouterr().err
    assert "squares: 3/3" in err


def test_run_context_imap_holds_a_window_of_tasks_and_results(capsys):
    ctx = mvframe.RunContext.create(executor="threads", threads=2)
    built, held = [], []

    def tasks():  # a generator: each task is built only when its window is sent
        for i in range(11):
            built.append(i)
            yield i

    try:
        assert ctx.window == 4
        out = []
        for r in ctx.imap(_square, tasks(), "squares", total=11):
            # the tasks built so far: this result's window and none beyond it
            held.append(len(built) - len(out))
            out.append(r)
        assert out == [i * i for i in range(11)]
        assert max(held) <= ctx.window and built == list(range(11))
        assert list(ctx.imap(_square, [3])) == [9]
    finally:
        ctx.close()
    assert "squares: 11/11" in capsys.readouterr().err


def test_scratch_space_of_an_unclosed_context_goes_with_the_process(tmp_path):
    # a context its caller never closes (an API user, a test) leaves nothing in the
    # temporary folder once the process ends; one that is closed removes it at once
    import subprocess

    code = ("import os, mvframe\n"
            "a = mvframe.RunContext(); (a.scratch('kept') / 'f').write_text('x')\n"
            "b = mvframe.RunContext(); root = b.scratch('closed').parent; b.close()\n"
            "print(a.workdir, os.path.exists(root))\n")
    env = {**os.environ, "TMPDIR": str(tmp_path)}
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True,
                         text=True, check=True)
    kept, closed_left = out.stdout.split()
    assert kept.startswith(str(tmp_path)) and closed_left == "False"
    assert not list(tmp_path.glob("mvframe-*"))


def test_hook_names_are_declared_once():
    from mvframe.core import hookspecs

    hooks = [n for n in dir(hookspecs) if n.startswith("mvframe_")]
    assert set(hooks) == {
        "mvframe_editors", "mvframe_renderers", "mvframe_buffer_generators",
        "mvframe_dataset_adapters", "mvframe_exporters", "mvframe_trainers",
        "mvframe_benchmarks", "mvframe_synthesizers", "mvframe_reconstructors",
        "mvframe_detect_dataset"}
    assert sys.modules["mvframe.core.hookspecs"] is hookspecs


def test_registering_the_plugins_imports_no_heavy_library():
    """Every command starts by collecting every plugin's components: that must not import
    torch, open3d or mitsuba (about 1.5 s for torch alone); they load when a component runs."""
    import subprocess

    code = ("import sys; from mvframe.core.plugins import PluginManager; "
            "pm = PluginManager.load(); entries = pm.all(); "
            "bad = [e for e in entries if e.status != 'ok']; assert not bad, bad; "
            "print(len(entries), *sorted(m for m in ('torch', 'open3d', 'mitsuba', 'kornia') "
            "if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert int(out[0]) >= 10 and out[1:] == []
