"""The ``mvframe`` command line. Exit status: 0 success, 2 bad input or usage (one message
on stderr naming what is wrong, no traceback), 1 internal error."""

from __future__ import annotations

import json
import shutil
import sys
import traceback
from pathlib import Path
from typing import Any

import click

from .core.chain import Step, check_requirements, run_chain
from .core.cliparams import params_options, parse_params
from .core.context import RunContext
from .core.errors import InputError, MvframeError
from .core.paths import atomic_directory, check_output_target
from .core.plugins import KINDS, PluginManager

_PLUGINS: PluginManager | None = None


def plugins() -> PluginManager:
    """The process-wide plugin manager (entry points loaded on first use)."""
    global _PLUGINS
    if _PLUGINS is None:
        _PLUGINS = PluginManager.load()
    return _PLUGINS


def _ctx(click_ctx: click.Context, **kw) -> RunContext:
    o = click_ctx.find_root().obj or {}
    return RunContext.create(executor=o.get("executor", "threads"), threads=o.get("threads"),
                             seed=o.get("seed", 0), cache_dir=o.get("cache_dir"),
                             quiet=o.get("quiet", False), plugins=plugins(), **kw)


def _extra_params(kind: str, name: str, args: list[str], what: str):
    """Parse the leftover command-line ``args`` against component ``name``'s Params."""
    cls = plugins().entry(kind, name).cls
    cmd = click.Command(name, params=params_options(cls.Params), add_help_option=False)
    try:
        sub = cmd.make_context(f"{what} ({name})", list(args), resilient_parsing=False)
    except click.UsageError as exc:
        raise InputError(f"{what} ({name}): {exc.format_message()}") from None
    return parse_params(cls.Params, sub.params, where=f"{what} ({name})")


def _options_epilog(kind: str, what: str) -> str:
    lines = []
    for e in plugins().available(kind):
        opts = params_options(e.cls.Params)
        lines.append(f"{what} {e.name}: {e.summary}")
        for o in opts:
            rec = o.get_help_record(click.Context(click.Command("x")))
            if rec:
                lines.append(f"    {rec[0]}  {rec[1]}")
    return "\n".join(lines)


# -- root --------------------------------------------------------------------------------------
@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--quiet", "-q", is_flag=True, help="No progress output.")
@click.option("--threads", type=click.IntRange(1), default=None,
              help="Worker threads (default: the CPUs available).")
@click.option("--executor", default="threads", show_default=True,
              help="Per-view work: serial, threads, processes, ray or ray:ADDRESS.")
@click.option("--seed", type=int, default=0, show_default=True, help="Random seed.")
@click.option("--cache-dir", type=click.Path(path_type=Path), default=None,
              help="Buffer cache folder (default: $MVFRAME_CACHE_DIR or ~/.cache/mvframe).")
@click.version_option(package_name="mvframe")
@click.pass_context
def cli(ctx, quiet, threads, executor, seed, cache_dir):
    """Edit and render multi-view photo captures."""
    ctx.obj = {"quiet": quiet, "threads": threads, "executor": executor, "seed": seed,
               "cache_dir": cache_dir}


# -- plugins / info ----------------------------------------------------------------------------
@cli.command("plugins")
@click.option("--json", "as_json", is_flag=True, help="Print a JSON list.")
def plugins_cmd(as_json):
    """What is installed, by kind (broken plugins included)."""
    entries = plugins().all()
    if as_json:
        click.echo(json.dumps([e.as_json() for e in entries], indent=1))
        return
    for kind in list(KINDS) + ["plugin"]:
        rows = [e for e in entries if e.kind == kind]
        if not rows:
            continue
        click.echo(f"{kind}s:" if kind != "plugin" else "broken plugins:")
        for e in rows:
            status = "" if e.status == "ok" else f"  [{e.status}: {e.error}]"
            click.echo(f"  {e.name:<18} {e.plugin} {e.version}  {e.summary}{status}")


@cli.command("info")
@click.argument("scene", type=click.Path(path_type=Path))
@click.option("--json", "as_json", is_flag=True, help="Print a JSON object.")
def info_cmd(scene, as_json):
    """Describe a scene: views, sizes, proxy, lighting, history."""
    from .core.scene import Scene

    s = Scene.load(scene)
    layers = sorted({k for v in s.views for k in v.mask_paths})
    data: dict[str, Any] = {
        "name": s.name, "views": len(s),
        "image_size": {v.id: [v.camera.width, v.camera.height] for v in s.views},
        "has_proxy": s.has_proxy, "up": s.up.tolist(), "metric_scale": s.metric_scale,
        "mask_layers": {k: sum(k in v.mask_paths for v in s.views) for k in layers},
        "lighting": s.lighting.model_dump(mode="json"), "files": sorted(s.files),
        "history": [r.model_dump(mode="json") for r in s.history],
        "capture": _capture_info(s),
    }
    if as_json:
        click.echo(json.dumps(data, indent=1))
        return
    sizes = sorted({tuple(x) for x in data["image_size"].values()})
    click.echo(f"scene {s.name or scene}: {len(s)} views, sizes "
               + ", ".join(f"{w}x{h}" for w, h in sizes))
    click.echo(f"  proxy: {'yes' if s.has_proxy else 'no'}; up {np_fmt(s.up)}; metric scale "
               f"{s.metric_scale if s.metric_scale else 'unknown'}")
    if layers:
        click.echo("  masks: " + ", ".join(f"{k} ({n} views)"
                                           for k, n in data["mask_layers"].items()))
    if s.lighting.sun is not None:
        click.echo(f"  sun direction: {np_fmt(s.lighting.sun.direction)}")
    cap = data["capture"]
    if cap["timed_views"] or cap["placed_views"]:
        line = (f"  capture: {cap['timed_views']} views timed"
                + (f" ({cap['first_utc']} to {cap['last_utc']})" if cap["timed_views"] else "")
                + f", {cap['placed_views']} with GPS")
        sun = cap.get("sun")
        if sun:
            line += (f"; sun then: compass azimuth {sun['compass_azimuth_deg']:.1f}, elevation "
                     f"{sun['elevation_deg']:.1f} (north from GPS, residual "
                     f"{sun['gps_residual_m']:.1f} m over {sun['gps_spread_m']:.1f} m)")
        elif cap.get("why"):
            line += f"; no sun: {cap['why']}"
        click.echo(line)
    click.echo(f"  history: {len(s.history)} step(s)")
    for r in s.history:
        click.echo(f"    {r.time} {r.editor} ({r.plugin} {r.plugin_version}) {r.params}")


def _capture_info(s) -> dict[str, Any]:
    """What the views record of their capture time and place, and the sun then
    (``mvframe.geo.capture_sun``) or why there is none."""
    from .core import geo
    from .core.errors import InputError

    times = geo.capture_times(s)
    placed = sum("latitude" in (v.metadata.get("capture") or {}) for v in s.views)
    out: dict[str, Any] = {"timed_views": len(times), "placed_views": placed}
    if times:
        out["first_utc"], out["last_utc"] = geo.iso_utc(times[0]), geo.iso_utc(times[-1])
    if times or placed:
        try:
            out["sun"] = geo.capture_sun(s, "capture").summary()
        except InputError as exc:
            out["why"] = str(exc)
    return out


def np_fmt(a) -> str:
    return "(" + ", ".join(f"{x:.3f}" for x in a) + ")"


# -- import / export -----------------------------------------------------------------------------
class _LazyEpilogCommand(click.Command):
    def __init__(self, *a, epilog_kind: str = "", epilog_what: str = "", **kw):
        super().__init__(*a, **kw)
        self._ek, self._ew = epilog_kind, epilog_what

    def format_epilog(self, ctx, formatter):
        text = _options_epilog(self._ek, self._ew)
        if text:
            formatter.write_paragraph()
            formatter.write_text("Options of each --format (given after the others):")
            with formatter.indentation():
                for line in text.splitlines():
                    formatter.write(" " * formatter.current_indent + line + "\n")


@cli.command("import", cls=_LazyEpilogCommand, epilog_kind="adapter", epilog_what="--format",
             context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="New scene folder.")
@click.option("--format", "fmt", default=None, help="Adapter to use (default: detected).")
@click.option("--overwrite", is_flag=True, help="Replace --out if it exists.")
@click.pass_context
def import_cmd(ctx, path, out, fmt, overwrite):
    """Import a capture (COLMAP, transforms.json, SIBR bundle, RAW folder) as a scene."""
    if not path.exists():
        raise InputError(f"{path}: not found")
    pm = plugins()
    fmt = fmt or pm.detect_dataset(path)
    params = _extra_params("adapter", fmt, ctx.args, "import")
    adapter = pm.get("adapter", fmt)
    scene = _write_new_scene(ctx, path, out, overwrite,
                             lambda staging, rc: adapter.load(path, params, staging, rc))
    click.echo(f"imported {len(scene)} views from {path} ({fmt}) into {out}", err=True)


def _write_new_scene(ctx, path: Path, out: Path, overwrite: bool, make):
    """Build a scene with ``make(staging, run_context)`` inside a temporary folder beside
    ``out`` and move it into place whole (import and reconstruct)."""
    check_output_target(out, overwrite, inputs=(path,))
    rc = _ctx(ctx)
    try:
        with atomic_directory(out, overwrite=overwrite) as tmp:
            rc.workdir = tmp / ".work"
            scene = make(tmp / ".staging", rc)
            scene.write_into(tmp, move_from=tmp)
            shutil.rmtree(tmp / ".staging", ignore_errors=True)
            shutil.rmtree(tmp / ".work", ignore_errors=True)
    finally:
        rc.close()
    return scene


@cli.command("export", cls=_LazyEpilogCommand, epilog_kind="exporter", epilog_what="--format",
             context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("scene", type=click.Path(path_type=Path))
@click.option("--format", "fmt", required=True, help="Exporter (colmap, transforms, ...).")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--overwrite", is_flag=True, help="Replace --out if it exists.")
@click.pass_context
def export_cmd(ctx, scene, fmt, out, overwrite):
    """Export a scene to a foreign format (COLMAP text, nerfstudio transforms.json)."""
    from .core.scene import Scene

    s = Scene.load(scene)
    params = _extra_params("exporter", fmt, ctx.args, "export")
    exporter = plugins().get("exporter", fmt)
    check_output_target(out, overwrite, inputs=(scene,))
    rc = _ctx(ctx)
    with atomic_directory(out, overwrite=overwrite) as tmp:
        exporter.export(s, tmp, params, rc)
    click.echo(f"exported {len(s)} views to {out} ({fmt})", err=True)


@cli.command("reconstruct", cls=_LazyEpilogCommand, epilog_kind="reconstructor",
             epilog_what="--method",
             context_settings={"ignore_unknown_options": True, "allow_extra_args": True})
@click.argument("path", type=click.Path(path_type=Path))
@click.option("--out", required=True, type=click.Path(path_type=Path), help="New scene folder.")
@click.option("--method", default="cpu", show_default=True, help="Reconstructor to use.")
@click.option("--overwrite", is_flag=True, help="Replace --out if it exists.")
@click.pass_context
def reconstruct_cmd(ctx, path, out, method, overwrite):
    """Build the proxy of a scene or an image folder: SfM (when there are no poses), our
    multi-view stereo and depth fusion, on the CPU. Reconstructor options follow."""
    if not path.exists():
        raise InputError(f"{path}: not found")
    params = _extra_params("reconstructor", method, ctx.args, "reconstruct")
    rec = plugins().get("reconstructor", method)
    scene = _write_new_scene(ctx, path, out, overwrite,
                             lambda staging, rc: rec.reconstruct(path, params, staging, rc))
    click.echo(f"reconstructed {len(scene)} views into {out}", err=True)


# -- dynamic groups: one subcommand per component of a kind -----------------------------------
class ComponentGroup(click.Group):
    """A group whose subcommands are the installed components of one kind."""

    def __init__(self, *a, kind: str, make, **kw):
        super().__init__(*a, **kw)
        self.kind = kind
        self.make = make

    def list_commands(self, ctx):
        return plugins().names(self.kind)

    def get_command(self, ctx, name):
        for e in plugins().available(self.kind):
            if e.name == name:
                return self.make(e)
        return None

    def parse_args(self, ctx, args):
        if self.chain:
            args = self._options_first(ctx, list(args))
        return super().parse_args(ctx, args)

    def _options_first(self, ctx, args):
        """Let the group's own options sit after its SCENE argument (``chain SCENE --out O
        STEP ...``): click wants them before it, so move them there."""
        names = set(self.list_commands(ctx))
        takes_value = {o for p in self.params if isinstance(p, click.Option) and not p.is_flag
                       for o in p.opts}
        head, i = [], 0
        while i < len(args) and args[i] not in names:
            head.append(args[i])
            i += 1
        opts, pos, j = [], [], 0
        while j < len(head):
            a = head[j]
            if a.startswith("-"):
                opts.append(a)
                if a in takes_value and j + 1 < len(head):
                    opts.append(head[j + 1])
                    j += 1
            else:
                pos.append(a)
            j += 1
        return opts + pos + args[i:]

    def resolve_command(self, ctx, args):
        name = args[0] if args else ""
        if self.get_command(ctx, name) is None and not name.startswith("-"):
            names = ", ".join(self.list_commands(ctx)) or "none installed"
            raise InputError(f"unknown {self.kind} {name!r} (available: {names})")
        return super().resolve_command(ctx, args)


def _step_command(entry) -> click.Command:
    cls = entry.cls
    hidden = [click.Option(["--out", "_out"], type=click.Path(path_type=Path), hidden=True),
              click.Option(["--keep-intermediate", "_keep"], is_flag=True, default=None,
                           hidden=True),
              click.Option(["--overwrite", "_overwrite"], is_flag=True, default=None,
                           hidden=True)]

    def callback(_out=None, _keep=None, _overwrite=None, **values):
        return (entry.name, values, {"out": _out, "keep": _keep, "overwrite": _overwrite})

    doc = (cls.__doc__ or cls.summary or "").strip()
    req = f"\n\nRequires: {', '.join(cls.requires)}." if cls.requires else ""
    return click.Command(entry.name, params=params_options(cls.Params) + hidden,
                         callback=callback, help=doc + req, short_help=cls.summary)


@cli.group("chain", cls=ComponentGroup, kind="editor", make=_step_command, chain=True,
           subcommand_metavar="STEP [OPTIONS] [STEP [OPTIONS]]...")
@click.argument("scene", type=click.Path(path_type=Path))
@click.option("--out", type=click.Path(path_type=Path), default=None,
              help="Output scene folder (may also be given last, after the steps).")
@click.option("--keep-intermediate", is_flag=True, help="Keep each step's scene in OUT/steps/.")
@click.option("--overwrite", is_flag=True, help="Replace --out if it exists.")
def chain_cmd(scene, out, keep_intermediate, overwrite):
    """Apply editors in order: each STEP gets the previous step's scene.

    \b
    mvframe chain street/ inpaint --select-box ... relight --sun 135,30 --out edited/
    mvframe chain SCENE STEP --help   shows a step's options.
    """


@chain_cmd.result_callback()
@click.pass_context
def _run_chain(ctx, results, scene, out, keep_intermediate, overwrite):
    pm = plugins()
    steps = []
    for name, values, extra in results:
        cls = pm.entry("editor", name).cls
        steps.append(Step(name, parse_params(cls.Params, values, where=f"chain step {name}")))
        if extra["out"] is not None:
            if out is not None and Path(extra["out"]) != Path(out):
                raise InputError(f"--out given twice ({out} and {extra['out']})")
            out = extra["out"]
        keep_intermediate = keep_intermediate or bool(extra["keep"])
        overwrite = overwrite or bool(extra["overwrite"])
    if out is None:
        raise InputError("chain: --out OUT is required (before or after the steps)")
    if not steps:
        raise InputError("chain: give at least one STEP (see mvframe chain --help)")
    rc = _ctx(ctx)
    try:
        result = run_chain(scene, steps, out, pm, rc, keep_intermediate, overwrite)
    finally:
        rc.close()
    click.echo(f"wrote {out}: {len(result)} views, {len(result.history)} history step(s)",
               err=True)


# -- render ------------------------------------------------------------------------------------
def _read_cameras(path: Path, what: str):
    from pydantic import ValidationError

    from .core.camera import Camera

    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise InputError(f"{what} {path}: file not found") from None
    except json.JSONDecodeError as exc:
        raise InputError(f"{what} {path}: not valid JSON ({exc})") from None
    if isinstance(data, dict) and "cameras" in data:
        data = data["cameras"]
    items = data if isinstance(data, list) else [data]
    cams = []
    for i, item in enumerate(items):
        if isinstance(item, dict) and "id" not in item:
            item = {**item, "id": f"frame_{i:04d}"}
        try:
            cams.append(Camera.model_validate(item))
        except ValidationError as err:
            e = err.errors()[0]
            loc = ".".join(str(x) for x in e["loc"])
            raise InputError(f"{what} {path}: camera {i}: {loc}: {e['msg']}") from None
    if not cams:
        raise InputError(f"{what} {path}: no camera in the file")
    return cams


@cli.command("render", context_settings={"ignore_unknown_options": True,
                                         "allow_extra_args": True})
@click.argument("scene", type=click.Path(path_type=Path))
@click.option("--renderer", default="ulr", show_default=True, help="Renderer name.")
@click.option("--view", "view_id", default=None, help="Render this input view's camera.")
@click.option("--exclude-input", is_flag=True,
              help="With --view: do not use that view's own image (leave-one-out).")
@click.option("--camera", "camera_file", type=click.Path(path_type=Path), default=None,
              help="JSON file with one camera (mvframe Camera fields).")
@click.option("--path", "path_file", type=click.Path(path_type=Path), default=None,
              help="JSON file with a list of cameras: a sequence of frames.")
@click.option("--out", required=True, type=click.Path(path_type=Path), help="Output folder.")
@click.option("--linear", is_flag=True, help="Also write linear EXR images.")
@click.option("--overwrite", is_flag=True, help="Replace --out if it exists.")
@click.pass_context
def render_cmd(ctx, scene, renderer, view_id, exclude_input, camera_file, path_file, out,
               linear, overwrite):
    """Render new viewpoints of a scene (renderer options follow the others)."""
    from .core import imageio
    from .core.scene import Scene

    s = Scene.load(scene)
    pm = plugins()
    r = pm.get("renderer", renderer)
    params = _extra_params("renderer", renderer, ctx.args, "render")
    given = [x is not None for x in (view_id, camera_file, path_file)]
    if sum(given) != 1:
        raise InputError("render: give exactly one of --view, --camera, --path")
    if exclude_input and view_id is None:
        raise InputError("render: --exclude-input needs --view")
    exclude: tuple[str, ...] = ()
    if view_id is not None:
        cams = [s.view(view_id).camera]
        exclude = (view_id,) if exclude_input else ()
    elif camera_file is not None:
        cams = _read_cameras(camera_file, "--camera")[:1]
    else:
        cams = _read_cameras(path_file, "--path")
    check_requirements(r, s, kind="renderer")
    check_output_target(out, overwrite, inputs=(scene,))
    rc = _ctx(ctx)
    tr = rc.progress.track(f"render {renderer}", len(cams))
    with atomic_directory(out, overwrite=overwrite) as tmp:
        for cam in cams:
            img, aux = r.render(s, cam, params, rc, exclude=exclude)
            imageio.write_image(tmp / f"{cam.id}.png", img, "srgb8")
            if linear:
                imageio.write_image(tmp / f"{cam.id}.exr", img, "linear_exr")
            if "coverage" in aux:
                imageio.write_mask(tmp / f"{cam.id}.coverage.png", aux["coverage"] > 0)
            tr.advance()
        (tmp / "cameras.json").write_text(json.dumps(
            [c.model_dump(mode="json") for c in cams], indent=1))
    click.echo(f"rendered {len(cams)} frame(s) with {renderer} into {out}", err=True)


# -- synth / train / bench -----------------------------------------------------------------------
def _synth_command(entry) -> click.Command:
    cls = entry.cls

    @click.pass_context
    def callback(ctx, out, overwrite, **values):
        params = parse_params(cls.Params, values, where=f"synth {entry.name}")
        check_output_target(out, overwrite)
        rc = _ctx(ctx)
        with atomic_directory(out, overwrite=overwrite) as tmp:
            cls().generate(params, tmp, rc)
        click.echo(f"wrote {out}", err=True)

    return click.Command(entry.name, callback=callback, help=cls.__doc__, short_help=cls.summary,
                         params=params_options(cls.Params) + [
                             click.Option(["--out"], required=True,
                                          type=click.Path(path_type=Path)),
                             click.Option(["--overwrite"], is_flag=True)])


cli.add_command(ComponentGroup("synth", kind="synthesizer", make=_synth_command,
                               help="Generate ground-truth scenes (outdoor, indoor, ...)."))


def _train_command(entry) -> click.Command:
    cls = entry.cls

    @click.pass_context
    def callback(ctx, **values):
        params = parse_params(cls.Params, values, where=f"train {entry.name}")
        rc = _ctx(ctx)
        summary = cls().train(params, rc)
        click.echo(json.dumps(summary, indent=1, default=str))

    return click.Command(entry.name, callback=callback, help=cls.__doc__, short_help=cls.summary,
                         params=params_options(cls.Params))


cli.add_command(ComponentGroup("train", kind="trainer", make=_train_command,
                               help="Train a plugin's network (resumable, checkpointed)."))


def _bench_command(entry) -> click.Command:
    cls = entry.cls

    @click.pass_context
    def callback(ctx, scene, json_file, **values):
        from .core.benchmarks import machine_info, print_results

        params = parse_params(cls.Params, values, where=f"bench {entry.name}")
        if cls.needs_scene and scene is None:
            raise InputError(f"bench {entry.name}: --scene DIR is required")
        if scene is not None and not Path(scene).exists():
            raise InputError(f"--scene {scene}: not found")
        rc = _ctx(ctx)
        result = cls().run(Path(scene) if scene else None, params, rc)
        result = {"benchmark": entry.name, **result, "machine": machine_info()}
        print_results(result)
        if json_file:
            from .core.paths import atomic_file

            with atomic_file(json_file) as tmp:
                Path(tmp).write_text(json.dumps(result, indent=1, default=float))

    return click.Command(entry.name, callback=callback, help=cls.__doc__, short_help=cls.summary,
                         params=params_options(cls.Params) + [
                             click.Option(["--scene"], type=click.Path(path_type=Path),
                                          default=None, help="Scene folder to measure on."),
                             click.Option(["--json", "json_file"],
                                          type=click.Path(path_type=Path), default=None,
                                          help="Also write the results as JSON here.")])


cli.add_command(ComponentGroup("bench", kind="benchmark", make=_bench_command,
                               help="Measure methods against ground truth and baselines."))


@cli.command("demo")
@click.option("--out", type=click.Path(path_type=Path), default=Path("demo-output"),
              show_default=True, help="Folder for the contact sheet and the HTML page.")
@click.pass_context
def demo_cmd(ctx, out):
    """The main job on the built-in example: make a scene, run the installed editors and
    the reference renderer, write a before/after contact sheet and an HTML page."""
    from .demo import run_demo

    rc = _ctx(ctx)
    page = run_demo(out, rc, plugins())
    click.echo(f"demo written: {page}", err=True)


# -- entry point -------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    """Run the command line; returns (and exits with) the status."""
    args = sys.argv[1:] if argv is None else list(argv)
    prog = "mvframe"
    try:
        rv = cli.main(args=args, prog_name=prog, standalone_mode=False)
        code = rv if isinstance(rv, int) else 0
    except click.exceptions.Exit as e:
        code = e.exit_code
    except click.exceptions.Abort:
        click.echo(f"{prog}: aborted", err=True)
        code = 130
    except click.ClickException as e:
        where = e.ctx.command_path if getattr(e, "ctx", None) else prog
        hint = f" (see {where} --help)" if isinstance(e, click.UsageError) else ""
        click.echo(f"{where}: error: {e.format_message()}{hint}", err=True)
        code = 2
    except MvframeError as e:
        click.echo(f"{prog}: error: {e}", err=True)
        code = e.exit_code
    except KeyboardInterrupt:
        click.echo(f"{prog}: interrupted", err=True)
        code = 130
    except Exception:  # noqa: BLE001 - internal error: show the traceback
        click.echo(f"{prog}: internal error (please report it):", err=True)
        traceback.print_exc()
        code = 1
    if argv is None:
        sys.exit(code)
    return code
