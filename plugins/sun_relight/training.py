"""The training loop of ``mvframe train sun_relight`` and ``mvframe train sun_shadows`` (see
train.py for the files and the budget): checkpoints (safetensors + JSON header, no pickle),
resume, SIGTERM handling. What is trained comes from the trainer as a :class:`Task`."""

from __future__ import annotations

import json
import os
import shlex
import signal
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from mvframe import InputError, MvframeError, RunContext

from .network import atomic_write, read_safetensors
from .train import _SceneTrainer, _TrainParams

CHECKPOINT_FORMAT = "mvframe.sun_relight.checkpoint"


@dataclass
class Task:
    """What the loop trains: ``model`` (an ``nn.Module`` whose ``config`` has ``to_dict``,
    ``from_dict`` and equality), ``losses(batch)`` -> dict of scalar tensors with the
    optimised ``total``, ``save(out, metadata)`` writing the weights file, and ``meta``,
    extra keys of that file's metadata."""

    model: nn.Module
    losses: Callable[[dict[str, torch.Tensor]], dict[str, torch.Tensor]]
    save: Callable[[Path, dict[str, Any]], None]
    meta: dict[str, Any] = field(default_factory=dict)


class _Stop(Exception):
    """Raised by the SIGTERM handler: checkpoint and leave."""


def checkpoint_path(out: Path) -> Path:
    return out.with_name(out.name.removesuffix(".safetensors") + ".ckpt.safetensors")


def log_path(out: Path) -> Path:
    return out.with_name(out.name.removesuffix(".safetensors") + ".log.jsonl")


def _optim_tensors(opt: torch.optim.Optimizer) -> tuple[dict[str, torch.Tensor], dict]:
    sd = opt.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    scalars: dict[str, dict[str, Any]] = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"optim.{pid}.{k}"] = v.detach().contiguous().clone()
            else:
                scalars.setdefault(str(pid), {})[k] = v
    return tensors, {"param_groups": sd["param_groups"], "scalars": scalars}


def _load_optim(opt: torch.optim.Optimizer, tensors: dict[str, torch.Tensor],
                info: dict) -> None:
    state: dict[int, dict[str, Any]] = {}
    for name, v in tensors.items():
        if name.startswith("optim."):
            _, pid, k = name.split(".", 2)
            state.setdefault(int(pid), {})[k] = v
    for pid, sc in info.get("scalars", {}).items():
        state.setdefault(int(pid), {}).update(sc)
    opt.load_state_dict({"state": state, "param_groups": info["param_groups"]})


def save_checkpoint(path: Path, model: nn.Module, opt: torch.optim.Optimizer,
                    rng: np.random.Generator, info: dict[str, Any]) -> None:
    """Model, optimizer, RNG states and ``info`` (step, elapsed, options, log) in one
    safetensors file, written atomically."""
    from safetensors.torch import save_file

    tensors = {f"model.{k}": v.detach().contiguous().clone()
               for k, v in model.state_dict().items()}
    otensors, oinfo = _optim_tensors(opt)
    tensors.update(otensors)
    tensors["rng.torch"] = torch.get_rng_state().clone()
    header = {"format": CHECKPOINT_FORMAT, "config": json.dumps(model.config.to_dict()),
              "optimizer": json.dumps(oinfo), "numpy_rng": json.dumps(rng.bit_generator.state),
              "info": json.dumps(info, default=str)}
    atomic_write(path, lambda tmp: save_file(tensors, str(tmp), metadata=header))


def load_checkpoint(path: Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Tensors and decoded header of a checkpoint; InputError when unreadable."""
    tensors, header = read_safetensors(path, "checkpoint")
    if header.get("format") != CHECKPOINT_FORMAT:
        raise InputError(f"{path}: not a sun_relight checkpoint")
    try:
        dec = {k: json.loads(header[k]) for k in ("config", "optimizer", "numpy_rng", "info")}
    except (KeyError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: damaged checkpoint header ({exc})") from None
    return tensors, dec


def _append_log(path: Path, line: dict[str, Any]) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(line) + "\n")


def run_training(trainer: _SceneTrainer, params: _TrainParams, ctx: RunContext
                 ) -> dict[str, Any]:
    """Train as ``trainer`` (its ``config``, ``prepare_data``, ``task`` and name) with
    ``params``: the budgeted, resumable loop described in train.py."""
    out = Path(params.out)
    if out.suffix != ".safetensors":
        raise InputError(f"--out {out}: the weights file must end in .safetensors")
    ckpt = checkpoint_path(out)
    logf = log_path(out)
    cache_root = Path(params.cache) if params.cache else ctx.cache_dir / "sun_relight"
    threads0 = torch.get_num_threads()
    torch.set_num_threads(max(1, ctx.threads))
    torch.set_flush_denormal(True)
    try:
        return _train(trainer, params, ctx, out, ckpt, logf, cache_root)
    finally:
        torch.set_num_threads(threads0)


def _train(trainer: _SceneTrainer, params: _TrainParams, ctx: RunContext, out: Path,
           ckpt: Path, logf: Path, cache_root: Path) -> dict[str, Any]:
    cfg = trainer.config(params)
    t0 = time.monotonic()
    td = trainer.prepare_data(params, cfg, cache_root, ctx)
    scenes = td.scenes
    folders = [s.folder for s in scenes]
    precompute_s = time.monotonic() - t0

    torch.manual_seed(params.seed)
    task = trainer.task(params, cfg)
    model = task.model
    opt = torch.optim.Adam(model.parameters(), lr=params.lr)
    rng = np.random.default_rng(params.seed)
    step, elapsed, log = 0, 0.0, []
    resumed_from = None
    if params.resume and ckpt.is_file():
        tensors, dec = load_checkpoint(ckpt)
        try:
            saved = type(cfg).from_dict(dec["config"])
        except (ValueError, TypeError):
            saved = dec["config"]
        if saved != cfg:
            raise InputError(f"{ckpt}: checkpoint of a different model ({saved}); use "
                             "--no-resume to start over")
        try:
            model.load_state_dict({k[6:]: v for k, v in tensors.items()
                                   if k.startswith("model.")}, strict=True)
            _load_optim(opt, tensors, dec["optimizer"])
        except (RuntimeError, ValueError, KeyError) as exc:
            raise InputError(f"{ckpt}: damaged checkpoint ({exc})") from None
        for g in opt.param_groups:
            g["lr"] = params.lr
        torch.set_rng_state(tensors["rng.torch"])
        rng.bit_generator.state = dec["numpy_rng"]
        info = dec["info"]
        step, elapsed, log = int(info["step"]), float(info["elapsed_s"]), info["log"]
        resumed_from = step
        ctx.logger.info("%s: resuming %s at step %d (%.1f min)", trainer.name, ckpt, step,
                        elapsed / 60)
    elif not params.resume:
        logf.unlink(missing_ok=True)

    budget = params.minutes * 60.0
    command = " ".join(shlex.quote(a) for a in sys.argv) if sys.argv else ""
    run_id = uuid.uuid4().hex[:8]

    def info() -> dict[str, Any]:
        return {"step": step, "elapsed_s": elapsed, "options": params.model_dump(),
                "log": log, "run": run_id}

    def checkpoint() -> None:
        save_checkpoint(ckpt, model, opt, rng, info())

    def on_term(signum, frame) -> None:
        raise _Stop()

    try:
        old = signal.signal(signal.SIGTERM, on_term)
    except ValueError:  # not the main thread
        old = None
    model.train()
    acc: dict[str, float] = {}
    n_acc = 0
    last_ckpt = time.monotonic()
    session0 = time.monotonic()
    elapsed0 = elapsed
    interrupted = False
    try:
        while elapsed < budget and (params.max_steps is None or step < params.max_steps):
            losses = task.losses(td.batch(rng, params.batch))
            opt.zero_grad(set_to_none=True)
            losses["total"].backward()
            opt.step()
            step += 1
            elapsed = elapsed0 + time.monotonic() - session0
            for k, v in losses.items():
                acc[k] = acc.get(k, 0.0) + float(v.detach())
            n_acc += 1
            if step % params.log_every == 0:
                line = {"step": step, "elapsed_s": round(elapsed, 1),
                        **{k: round(v / n_acc, 5) for k, v in acc.items()}}
                log.append(line)
                _append_log(logf, line)
                ctx.logger.info("%s step %d %.1f min loss %.4f", trainer.name, step,
                                elapsed / 60, line["total"])
                if ctx.progress.enabled:
                    terms = ", ".join(f"{k} {line[k]:.4f}" for k in losses if k != "total")
                    print(f"{trainer.name}: step {step} ({elapsed / 60:.1f} min) loss "
                          f"{line['total']:.4f} ({terms})", file=sys.stderr, flush=True)
                acc, n_acc = {}, 0
            if time.monotonic() - last_ckpt >= params.checkpoint_minutes * 60.0:
                checkpoint()
                last_ckpt = time.monotonic()
    except (KeyboardInterrupt, _Stop):
        interrupted = True
    finally:
        if step > 0:
            checkpoint()
        if old is not None:
            signal.signal(signal.SIGTERM, old)
    if interrupted:
        raise MvframeError(f"{trainer.name}: interrupted at step {step}; checkpoint {ckpt} "
                           "(run the same command again to continue)")

    final = log[-1] if log else {}
    meta = {"command": command, "trainer": trainer.name, **task.meta,
            "data": [str(f) for f in folders],
            "data_seeds": [s.meta.get("seed") for s in scenes],
            "data_names": [s.meta.get("name") for s in scenes],
            "steps": step, "duration_s": round(elapsed, 1),
            "precompute_s": round(precompute_s, 1), "crop": td.crop,
            "batch": params.batch, "lr": params.lr, "seed": params.seed,
            "final_losses": final, "resumed_from": resumed_from,
            "torch": torch.__version__, "threads": torch.get_num_threads(),
            "host_cpus": os.cpu_count()}
    task.save(out, meta)
    return {"out": str(out), "checkpoint": str(ckpt), "log": str(logf), **meta}
