"""The sun_relight networks (thesis 4.3.1): two shadow-refinement ResNets and the relighting
ResNet, their weights file (safetensors + JSON config) and a numpy inference helper.

Architecture (Johnson et al. 2016 generator, as [211] in the thesis): a 5x5 stem conv,
two 3x3 stride-2 convs down (channels c, 2c, 4c), ``blocks`` residual blocks at 1/4
resolution, two nearest-upsample + 3x3 convs up (no checkerboard), a 3x3 output conv.
LeakyReLU(0.2) activations, He (Kaiming-normal, fan-in, leaky gain) initialisation, zero
biases, **no output activation** (A.2): the relit image may exceed [0, 1] (training
targets are clipped to 2).
The last conv of each residual branch and the output conv are He-initialised then scaled
by 0.1, so the shortcuts dominate at the start.

Five choices beyond the thesis, for training on a CPU in an hour:

- LeakyReLU instead of ReLU: with plain ReLU the 8-channel last layer of the target
  refiner died within 1 200 steps (0 % active units, gradient 350x smaller than the
  source refiner's). LeakyReLU keeps the gradient alive, though on the small test data
  (8-view low-quality proxy, 37 % coverage) the target refiner still settles near the
  proxy mask after 480 steps. ``negative_slope`` is in the config (0 gives ReLU; files
  without it load as ReLU);
- no normalisation layers: instance norm (used by [211]) discards each feature map's mean,
  i.e. the global light level the relighting must change, and batch norm is noisy at
  batch 4;
- a global skip: each network predicts a correction added to its most similar input
  (the refiners to the proxy mask they refine, the relighting net to the input image, for
  both the relit and the cloudy output). Identity is then the starting point, and the
  loss falls within the first hundred steps instead of the first thousands;
- 5x5 / 3x3 stem and output convs instead of 7x7: at full resolution with few channels
  they were a third of the step time;
- the gain head (``gain_head``, the trainer's default since session 26): the relighting
  net's outputs are read as a per-pixel gain on the input and an offset,
  ``relit = image * exp(g) + a`` (g clamped to [-8, 8]; likewise the cloudy output),
  instead of the offset alone.
  A diffuse surface relit is its input times a ratio of irradiances, in linear light and
  in the gamma encoding alike; with the offset alone the net has to learn that ratio times
  the albedo. Three seeds of the 500-step ``full`` model, mean L1 over the five held-out
  scenes: 0.136 / 0.142 / 0.141 with the gain head, 0.129 / 0.140 / 0.162 without: the
  seeds' spread 5x smaller. What the seed moved was the light level: on held-out views
  the offset-head models came out too bright, by up to +0.15 on a scene's average
  (display values), on eval904 most of it in the new shadows (docs/benchmarks.md, issue
  7, session 26). At the shipped budget it did not hold: the shipped hour retrained with
  the gain head (seed 0, 2 225 steps) relit the five scenes worse, mean L1 0.149 against
  the offset-head file's 0.130 (session 27), so the shipped weights stay the offset head.
  Files written without the flag are the offset head.

**Sizes.** The thesis used 64 channels for the relighting net and 16 for the refiners, 9
residual blocks, 256x256 crops, 3-4 days on a GTX 1080 Ti. Defaults here: relighting
c = 32 with 4 blocks (1.38 M parameters), refiners c = 8 with 2 blocks (0.05 M each).
Measured at 128x128 crops, batch 4 (forward, backward, Adam, losses): about 0.5 s a step
with 2 torch threads on 2 idle cores (c = 24 is no faster there: memory-bound), 1.4-2 s
with 1 thread on cores shared with other jobs, where 2 threads collapse to 3-9 s (OpenMP
threads spinning against the other load: use ``mvframe --threads 1`` on a busy machine).
An hour is thus 2 000-7 000 steps (8 000-28 000 crops): enough for the losses to settle on
a few synthetic scenes, which a 64-channel, 9-block net (8x the compute) would not reach.
The receptive field at 1/4 resolution with 4 blocks (~90 px) covers the shadow
displacements within a crop.

Tensor layout: everything is NCHW float32. Masks: 1 sunlit, 0 in shadow (the buffers'
convention and the ground truth's). Images are display-encoded (gamma, see
:data:`INFER_GAMMA`), not linear: that is what the network is trained on (A.1).
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mvframe import InputError

WEIGHTS_FORMAT = "mvframe.sun_relight.weights"
WEIGHTS_VERSION = 1
#: RGB shadow image channels: reprojected caster colour (3), distance ratio, MVS confidence.
RGB_SHADOW_CHANNELS = 5
#: Gamma for display-encoding linear images at inference (centre of A.1's [2.0, 2.8]); the
#: fixed gamma of the no_augmentation ablation.
INFER_GAMMA = 2.4
#: Largest mask blur at cloudiness 1, as a fraction of max(H, W) (Gaussian sigma).
CLOUD_BLUR_SIGMA = 0.03


@dataclass(frozen=True)
class NetConfig:
    """Sizes and ablation flags; stored as JSON in the weights file.

    ``illum_channels`` is C of the illumination buffers (H, W, C); ``illum_names`` names
    them (checked against the buffers at inference). Ablations: ``no_refinement`` (proxy
    masks go straight to the relighting net, no refiners), ``grey_shadows`` (refiners see
    the plain proxy mask instead of the RGB shadow image), ``no_buffers`` (no illumination
    buffers in the relighting net's input).
    """

    illum_channels: int
    illum_names: tuple[str, ...] = ()
    relight_channels: int = 32
    relight_blocks: int = 4
    refine_channels: int = 8
    refine_blocks: int = 2
    rgb_shadow_channels: int = RGB_SHADOW_CHANNELS
    negative_slope: float = 0.2
    no_refinement: bool = False
    grey_shadows: bool = False
    no_buffers: bool = False
    gain_head: bool = False

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["illum_names"] = list(self.illum_names)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> NetConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown config keys {sorted(unknown)}")
        d = dict(d)
        d["illum_names"] = tuple(d.get("illum_names", ()))
        d.setdefault("negative_slope", 0.0)  # files from before LeakyReLU were ReLU
        return cls(**d)

    @classmethod
    def for_ablation(cls, ablation: str, illum_channels: int,
                     illum_names: tuple[str, ...] = (), **sizes: Any) -> NetConfig:
        """The config of ``ablation`` (none, no_refinement, grey_shadows, no_buffers,
        no_augmentation: the last is a data flag and gives the full network)."""
        flags = {"none": {}, "no_augmentation": {}, "no_refinement": {"no_refinement": True},
                 "grey_shadows": {"grey_shadows": True}, "no_buffers": {"no_buffers": True}}
        if ablation not in flags:
            raise ValueError(f"unknown ablation {ablation!r} (one of {', '.join(flags)})")
        return cls(illum_channels=illum_channels, illum_names=tuple(illum_names),
                   **sizes, **flags[ablation])

    @property
    def refiner_in(self) -> int:
        """Refiner input channels: mask (1) [+ RGB shadow image] + image (3)."""
        return 1 + 3 + (0 if self.grey_shadows else self.rgb_shadow_channels)

    @property
    def relight_in(self) -> int:
        """Relighting input channels: image (3) [+ illumination C] + two masks (2)."""
        return 3 + 2 + (0 if self.no_buffers else self.illum_channels)


class ResBlock(nn.Module):
    """conv3x3-LeakyReLU-conv3x3 with an identity shortcut."""

    def __init__(self, ch: int, slope: float = 0.2):
        super().__init__()
        self.slope = slope
        self.c1 = nn.Conv2d(ch, ch, 3, padding=1)
        self.c2 = nn.Conv2d(ch, ch, 3, padding=1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.c2(F.leaky_relu(self.c1(x), self.slope))


class ResnetGenerator(nn.Module):
    """Johnson-style ResNet: (N, in_ch, H, W) -> (N, out_ch, H, W), H and W any size
    (inputs are padded to a multiple of 4 internally and cropped back)."""

    def __init__(self, in_ch: int, out_ch: int, ch: int, blocks: int, stem_kernel: int = 5,
                 head_kernel: int = 3, slope: float = 0.2):
        super().__init__()
        self.slope = slope
        self.stem = nn.Conv2d(in_ch, ch, stem_kernel, padding=stem_kernel // 2,
                              padding_mode="reflect")
        self.down1 = nn.Conv2d(ch, 2 * ch, 3, stride=2, padding=1)
        self.down2 = nn.Conv2d(2 * ch, 4 * ch, 3, stride=2, padding=1)
        self.blocks = nn.Sequential(*[ResBlock(4 * ch, slope) for _ in range(blocks)])
        self.up1 = nn.Conv2d(4 * ch, 2 * ch, 3, padding=1)
        self.up2 = nn.Conv2d(2 * ch, ch, 3, padding=1)
        self.head = nn.Conv2d(ch, out_ch, head_kernel, padding=head_kernel // 2,
                              padding_mode="reflect")
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, a=slope, mode="fan_in",
                                        nonlinearity="leaky_relu")
                nn.init.zeros_(m.bias)
        # the last conv of every residual branch and the head start small (still He-shaped)
        # so that the identity shortcuts dominate at first
        with torch.no_grad():
            for b in self.blocks:
                b.c2.weight.mul_(0.1)
            self.head.weight.mul_(0.1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2:]
        ph, pw = (-h) % 4, (-w) % 4
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph), mode="replicate")
        a = self.slope
        y = F.leaky_relu(self.stem(x), a)
        y = F.leaky_relu(self.down1(y), a)
        y = F.leaky_relu(self.down2(y), a)
        y = self.blocks(y)
        y = F.leaky_relu(self.up1(F.interpolate(y, scale_factor=2.0, mode="nearest")), a)
        y = F.leaky_relu(self.up2(F.interpolate(y, scale_factor=2.0, mode="nearest")), a)
        y = self.head(y)
        return y[..., :h, :w]


def gaussian_blur(x: torch.Tensor, sigma: float) -> torch.Tensor:
    """Separable Gaussian blur of (N, C, H, W) with replicate borders; sigma in pixels."""
    if sigma <= 0.05:
        return x
    r = max(1, int(math.ceil(3.0 * sigma)))
    r = min(r, max(1, min(x.shape[-2:]) - 1))
    t = torch.arange(-r, r + 1, dtype=x.dtype, device=x.device)
    k = torch.exp(-0.5 * (t / sigma) ** 2)
    k = k / k.sum()
    c = x.shape[1]
    kx = k.view(1, 1, 1, -1).repeat(c, 1, 1, 1)
    ky = k.view(1, 1, -1, 1).repeat(c, 1, 1, 1)
    y = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), kx, groups=c)
    return F.conv2d(F.pad(y, (0, 0, r, r), mode="replicate"), ky, groups=c)


class SunRelightNet(nn.Module):
    """The three sub-networks, trained jointly (4.3.1).

    ``forward`` inputs (N = batch, C = illumination channels):

    - ``image`` (N, 3, H, W): the input photo, display-encoded;
    - ``illumination`` (N, C, H, W) or None (ignored with ``no_buffers``);
    - ``shadow_src``, ``shadow_tgt`` (N, 1, H, W): proxy masks, 1 lit, 0 shadow;
    - ``rgb_shadow_src``, ``rgb_shadow_tgt`` (N, 5, H, W) or None (unused with
      ``grey_shadows`` or ``no_refinement``);
    - ``cloudiness`` in [0, 1] (4.5.6.1): blurs the refined masks before relighting with a
      Gaussian of sigma ``cloudiness * CLOUD_BLUR_SIGMA * max(H, W)`` and blends the
      outputs, ``relit * (1 - c) + cloudy * c``. Training uses 0.

    Returns a dict: ``refined_src``, ``refined_tgt`` (N, 1, H, W; the proxy masks under
    ``no_refinement``), ``relit``, ``cloudy`` (N, 3, H, W) and ``output`` (N, 3, H, W), the
    cloudiness blend.
    """

    def __init__(self, config: NetConfig):
        super().__init__()
        self.config = config
        if not config.no_refinement:
            self.refine_src = ResnetGenerator(config.refiner_in, 1, config.refine_channels,
                                              config.refine_blocks,
                                              slope=config.negative_slope)
            self.refine_tgt = ResnetGenerator(config.refiner_in, 1, config.refine_channels,
                                              config.refine_blocks,
                                              slope=config.negative_slope)
        self.relight = ResnetGenerator(config.relight_in, 12 if config.gain_head else 6,
                                       config.relight_channels,
                                       config.relight_blocks, slope=config.negative_slope)

    def _refine(self, net: nn.Module, mask: torch.Tensor, rgb: torch.Tensor | None,
                image: torch.Tensor) -> torch.Tensor:
        parts = [mask]
        if not self.config.grey_shadows:
            if rgb is None:
                raise ValueError("the refiners need the RGB shadow images (or grey_shadows)")
            parts.append(rgb)
        parts.append(image)
        return mask + net(torch.cat(parts, 1))

    def _read(self, image: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """One output from its share of the relighting net's channels: the input plus an
        offset (3 channels), or with ``gain_head`` the input times exp(gain) plus an
        offset (3 + 3)."""
        if not self.config.gain_head:
            return image + y
        return image * torch.exp(y[:, :3].clamp(-8.0, 8.0)) + y[:, 3:]

    def forward(self, image: torch.Tensor, illumination: torch.Tensor | None,
                shadow_src: torch.Tensor, shadow_tgt: torch.Tensor,
                rgb_shadow_src: torch.Tensor | None = None,
                rgb_shadow_tgt: torch.Tensor | None = None,
                cloudiness: float = 0.0) -> dict[str, torch.Tensor]:
        cfg = self.config
        if cfg.no_refinement:
            r_src, r_tgt = shadow_src, shadow_tgt
        else:
            r_src = self._refine(self.refine_src, shadow_src, rgb_shadow_src, image)
            r_tgt = self._refine(self.refine_tgt, shadow_tgt, rgb_shadow_tgt, image)
        c = float(min(max(cloudiness, 0.0), 1.0))
        m_src, m_tgt = r_src, r_tgt
        if c > 0:
            sigma = c * CLOUD_BLUR_SIGMA * max(image.shape[-2:])
            m_src, m_tgt = gaussian_blur(r_src, sigma), gaussian_blur(r_tgt, sigma)
        parts = [image]
        if not cfg.no_buffers:
            if illumination is None or illumination.shape[1] != cfg.illum_channels:
                got = None if illumination is None else illumination.shape[1]
                raise ValueError(f"illumination: expected {cfg.illum_channels} channels, "
                                 f"got {got}")
            parts.append(illumination)
        parts += [m_src, m_tgt]
        y = self.relight(torch.cat(parts, 1))
        relit, cloudy = (self._read(image, part) for part in y.chunk(2, dim=1))
        out = relit if c == 0 else relit * (1 - c) + cloudy * c
        return {"refined_src": r_src, "refined_tgt": r_tgt, "relit": relit,
                "cloudy": cloudy, "output": out}


# -- weights files -------------------------------------------------------------------------
def save_weights(model: SunRelightNet, path: str | Path,
                 metadata: dict[str, Any] | None = None) -> None:
    """Write ``model``'s weights to a safetensors file (atomically), with a JSON header:
    ``format``, ``version``, ``config`` (:class:`NetConfig`) and ``metadata`` (free JSON:
    the training command, data, duration, steps...)."""
    write_model_file(model, path, WEIGHTS_FORMAT, WEIGHTS_VERSION, metadata)


def write_model_file(model: nn.Module, path: str | Path, fmt: str, version: int,
                     metadata: dict[str, Any] | None = None) -> None:
    """The weights file of a model with a ``config`` (``to_dict``): its tensors and the
    JSON header ``format`` ``fmt``, ``version``, ``config``, ``metadata``, written
    atomically (the relighting net's and the shadow detector's files)."""
    from safetensors.torch import save_file

    header = {"format": fmt, "version": str(version),
              "config": json.dumps(model.config.to_dict()),
              "metadata": json.dumps(metadata or {}, default=str)}
    tensors = {k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()}
    atomic_write(Path(path), lambda tmp: save_file(tensors, str(tmp), metadata=header))


def atomic_write(path: Path, write) -> None:
    """Call ``write(tmp)`` for a temporary file beside ``path``, then rename it over
    ``path`` (readers never see a partial file)."""
    import os
    import uuid

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.parent / f".{path.name}.tmp-{os.getpid()}-{uuid.uuid4().hex[:8]}"
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)  # safetensors creates 0600 files
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_safetensors(path: str | Path, what: str = "weights file"
                     ) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """All tensors and the string header of a safetensors file (no pickle is involved);
    a missing or unreadable file raises InputError naming it."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: {what} not found")
    try:
        with safe_open(str(path), framework="pt") as f:
            header = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    except Exception as exc:  # noqa: BLE001 - safetensors raises several kinds
        raise InputError(f"{path}: not a valid {what} ({type(exc).__name__}: {exc})") from None
    return tensors, header


def load_weights(path: str | Path) -> tuple[SunRelightNet, dict[str, Any]]:
    """Read a weights file written by :func:`save_weights`: the model (eval mode) and its
    metadata dict. Missing, truncated, foreign or mismatched files raise
    :class:`mvframe.InputError` naming the path."""
    path = Path(path)
    tensors, header = read_safetensors(path)
    if header.get("format") != WEIGHTS_FORMAT:
        raise InputError(f"{path}: not a sun_relight weights file (format "
                         f"{header.get('format')!r})")
    try:
        config = NetConfig.from_dict(json.loads(header["config"]))
        metadata = json.loads(header.get("metadata", "{}"))
        model = SunRelightNet(config)
        model.load_state_dict(tensors, strict=True)
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise InputError(f"{path}: weights do not match their config ({exc})") from None
    model.eval()
    return model, metadata


# -- inference ------------------------------------------------------------------------------
def encode(linear: np.ndarray, gamma: float = INFER_GAMMA) -> np.ndarray:
    """Linear RGB -> the display encoding the network works in (x ** (1/gamma), clip 1)."""
    return np.clip(np.maximum(linear, 0.0) ** (1.0 / gamma), 0.0, 1.0).astype(np.float32)


def decode(encoded: np.ndarray, gamma: float = INFER_GAMMA) -> np.ndarray:
    """Inverse of :func:`encode` for network outputs (negative values clamp to 0)."""
    return (np.maximum(encoded, 0.0) ** gamma).astype(np.float32)


def _t(a: np.ndarray | None) -> torch.Tensor | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float32)
    if a.ndim == 2:
        a = a[..., None]
    return torch.from_numpy(np.ascontiguousarray(a.transpose(2, 0, 1)))[None]


@torch.no_grad()
def predict(model: SunRelightNet, inputs: dict[str, np.ndarray], cloudiness: float = 0.0
            ) -> dict[str, np.ndarray]:
    """Relight one view. ``inputs`` is :func:`buffers.relight_inputs`' dict ('image'
    (H, W, 3) linear, 'shadow_src'/'shadow_tgt' (H, W), 'rgb_shadow_src'/'rgb_shadow_tgt'
    (H, W, 5) with linear colours, 'illumination' (H, W, C)). Returns linear float32
    'output', 'relit', 'cloudy' (H, W, 3) and the refined masks (H, W)."""
    model.eval()
    cfg = model.config
    ill = inputs.get("illumination")
    if not cfg.no_buffers and (ill is None or ill.shape[-1] != cfg.illum_channels):
        raise ValueError(f"illumination buffers: expected {cfg.illum_channels} channels "
                         f"({', '.join(cfg.illum_names)}), got "
                         f"{None if ill is None else ill.shape[-1]}")
    img = encode(inputs["image"])
    rgb = {}
    for k in ("rgb_shadow_src", "rgb_shadow_tgt"):
        a = np.asarray(inputs[k], dtype=np.float32).copy()
        a[..., :3] = encode(a[..., :3])
        rgb[k] = a
    out = model(_t(img), None if cfg.no_buffers else _t(ill), _t(inputs["shadow_src"]),
                _t(inputs["shadow_tgt"]), _t(rgb["rgb_shadow_src"]),
                _t(rgb["rgb_shadow_tgt"]), cloudiness=cloudiness)
    res = {}
    for k, v in out.items():
        a = v[0].numpy().transpose(1, 2, 0)
        res[k] = decode(a) if a.shape[2] == 3 else np.clip(a[..., 0], 0.0, 1.0)
    return res
