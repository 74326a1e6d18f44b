"""The sun_relight trainers. ``mvframe train sun_relight``: joint training of the refiners
and the relighting net (4.3.4) on precomputed synthetic scenes, wall-clock budgeted,
resumable, checkpointed (safetensors + JSON, no pickle).

    mvframe train sun_relight --data DIR[,DIR...] --out WEIGHTS.safetensors --minutes 60 \\
        --crop 128 --batch 4 --lr 2e-4 --ablation none --seed 0

``mvframe train sun_shadows``: the shadow detector of ``--source-sun auto`` (detector.py),
on the same scenes, crops and augmentation, with the same files, budget and resume.

    mvframe train sun_shadows --data DIR[,DIR...] --out DETECTOR.safetensors --minutes 20

Files beside ``--out`` (``W.safetensors``):

- ``W.ckpt.safetensors``: the checkpoint: model and Adam state tensors, the torch RNG
  state; its JSON header holds the step, the elapsed training time, the numpy RNG state,
  the config, the options and the loss log. Written atomically every
  ``--checkpoint-minutes`` and on exit (also on Ctrl-C / SIGTERM). ``--resume`` (the
  default) continues from it when it exists and matches (same ablation and sizes);
  ``--no-resume`` starts over.
- ``W.log.jsonl``: one line per ``--log-every`` steps: step, seconds, mean losses over
  the interval (total, relight, cloudy, src, tgt).
- ``W.safetensors``: the final weights (see network.save_weights), written when the
  budget is spent, with metadata: command, data folders and seeds, ablation, duration,
  steps, final losses.

``--minutes`` is the total training time over all resumed runs (the precompute is not
counted): a run resumed after 25 of 60 minutes trains 35 more.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

from pydantic import Field

from mvframe import Params, RunContext, Trainer

if TYPE_CHECKING:  # torch is imported when training starts, not when the plugin registers
    from . import data as D
    from .detector import DetectorConfig
    from .network import NetConfig
    from .training import Task

Ablation = Literal["none", "no_refinement", "grey_shadows", "no_buffers", "no_augmentation"]


class _TrainParams(Params):
    """What both trainers share: the data, the budget, the loop."""

    data: list[str] = Field(description="training scenes: reconstructed synthetic scene "
                            "folders (or folders of them).")
    out: str = Field(description="final weights file (.safetensors).")
    minutes: float = Field(60.0, gt=0, le=60 * 24 * 14,
                           description="training budget in minutes, over all resumed runs.")
    crop: int = Field(128, ge=16, le=1024, description="random crop size in pixels.")
    batch: int = Field(4, ge=1, le=64, description="batch size (thesis: 4).")
    lr: float = Field(2e-4, gt=0, lt=1, description="Adam learning rate (thesis: 2e-4).")
    seed: int = Field(0, ge=0, description="seed of initialisation and sampling.")
    resume: bool = Field(True, description="continue from the checkpoint beside --out.")
    colour_suns: int = Field(3, ge=1, le=64, description="source suns whose RGB shadow "
                             "colours are precomputed (thesis: 5).")
    holdout: list[str] = Field(default_factory=list, description="scene names or synth seeds "
                               "never to train on (seeds 900-999 always are).")
    checkpoint_minutes: float = Field(3.0, gt=0, description="minutes between checkpoints.")
    log_every: int = Field(25, ge=1, description="steps between loss log lines.")
    max_steps: int | None = Field(None, ge=1, description="stop after this many steps "
                                  "(tests; default: the budget alone).")
    cache: str | None = Field(None, description="precompute cache folder (default: "
                              "CACHE_DIR/sun_relight).")


class SunRelightParams(_TrainParams):
    ablation: Ablation = Field("none", description="model ablation of Table 4.1.")
    relight_channels: int = Field(32, ge=4, le=128, description="relighting ResNet width.")
    relight_blocks: int = Field(4, ge=1, le=16, description="relighting ResNet residual blocks.")
    refine_channels: int = Field(8, ge=2, le=64, description="refiner ResNet width.")
    refine_blocks: int = Field(2, ge=1, le=16, description="refiner ResNet residual blocks.")
    gain_head: bool = Field(True, description="the relighting net's outputs as a gain on "
                            "the input image and an offset (network.py); --no-gain-head: an "
                            "offset alone, as the shipped weights.")


class ShadowDetectorParams(_TrainParams):
    batch: int = Field(8, ge=1, le=64, description="batch size.")
    lr: float = Field(1e-3, gt=0, lt=1, description="Adam learning rate.")
    channels: int = Field(16, ge=2, le=128, description="detector ResNet width.")
    blocks: int = Field(4, ge=1, le=16, description="detector ResNet residual blocks.")


def _scenes(params: _TrainParams, cache_root: Path, ctx: RunContext) -> list[D.SceneCache]:
    from . import data as D

    return [D.precompute_scene(f, cache_root, ctx, colour_suns=params.colour_suns,
                               holdout=tuple(params.holdout))
            for f in D.find_scenes(params.data)]


class _SceneTrainer(Trainer):
    """A trainer of this plugin: ``config(params)``, ``prepare_data(params, config,
    cache_root, ctx)`` and ``task(params, config)`` (training.Task) feed the shared loop."""

    def train(self, params: _TrainParams, ctx: RunContext) -> dict[str, Any]:
        from .training import run_training

        return run_training(self, params, ctx)


class SunRelightTrainer(_SceneTrainer):
    """Train the sun_relight networks (thesis 4.3.4) on synthetic scenes reconstructed with
    `mvframe reconstruct`; resumable, checkpointed, wall-clock budgeted."""

    name = "sun_relight"
    summary = "train the sun_relight networks on reconstructed synthetic scenes"
    Params = SunRelightParams

    def config(self, params: SunRelightParams) -> NetConfig:
        from . import data as D
        from .network import NetConfig

        return NetConfig.for_ablation(
            params.ablation, len(D.illumination_channels()), D.illumination_channels(),
            relight_channels=params.relight_channels, relight_blocks=params.relight_blocks,
            refine_channels=params.refine_channels, refine_blocks=params.refine_blocks,
            gain_head=params.gain_head)

    def prepare_data(self, params: SunRelightParams, cfg: NetConfig, cache_root: Path,
                     ctx: RunContext) -> D.TrainingData:
        """Find, check and precompute the training scenes; the sampler for ``cfg``."""
        from . import data as D

        rgb = not (cfg.grey_shadows or cfg.no_refinement)
        return D.TrainingData(_scenes(params, cache_root, ctx), crop=params.crop,
                              augment=params.ablation != "no_augmentation", rgb_shadows=rgb)

    def task(self, params: SunRelightParams, cfg: NetConfig) -> Task:
        """The relighting model (initialised from torch's current seed), its losses
        (eq. 4.2-4.5) and its weights file."""
        from .losses import relight_losses
        from .network import SunRelightNet, save_weights
        from .training import Task

        model = SunRelightNet(cfg)

        def losses(batch):
            res = model(batch["image"], batch["illumination"], batch["shadow_src"],
                        batch["shadow_tgt"], batch["rgb_shadow_src"], batch["rgb_shadow_tgt"])
            return relight_losses(res, batch, refinement=not cfg.no_refinement)

        return Task(model, losses, lambda out, meta: save_weights(model, out, meta),
                    {"ablation": params.ablation})


class ShadowDetectorTrainer(_SceneTrainer):
    """Train the shadow detector of `--source-sun auto` (detector.py) on the same scenes as
    the relighting networks: photo in, the true source shadow mask as target."""

    name = "sun_shadows"
    summary = "train the shadow detector that --source-sun auto scores suns with"
    Params = ShadowDetectorParams

    def config(self, params: ShadowDetectorParams) -> DetectorConfig:
        from .detector import DetectorConfig

        return DetectorConfig(channels=params.channels, blocks=params.blocks)

    def prepare_data(self, params: ShadowDetectorParams, cfg: DetectorConfig,
                     cache_root: Path, ctx: RunContext) -> D.TrainingData:
        from . import data as D

        return D.TrainingData(_scenes(params, cache_root, ctx), crop=params.crop,
                              augment=True, rgb_shadows=False, keys=("image", "gt_src"))

    def task(self, params: ShadowDetectorParams, cfg: DetectorConfig) -> Task:
        from .detector import ShadowDetector, detector_losses, save_detector
        from .training import Task

        model = ShadowDetector(cfg)
        return Task(model, lambda batch: detector_losses(model, batch),
                    lambda out, meta: save_detector(model, out, meta), {})


TRAINERS = [SunRelightTrainer, ShadowDetectorTrainer]
