"""The shadow detector of ``--source-sun auto``: a small ResNet that tells, from the photo
alone, which pixels the sun reaches.

Why. :mod:`estimate` scores a candidate sun by how well the shadows it casts on the proxy
explain the image. Its first cue was the image's high-passed log luminance, in which
albedo texture is as strong as the shadows: on the 8-view low-quality held-out scenes
eval901 and eval902 the true sun's correlation with it was 0.09 and 0.08, below that of
suns 73 and 37 degrees away. With the synthetic truth's source shadow mask in its place
(an oracle, one-off measurement) the same search on the same proxies came within 3.9 and
4.4 degrees (docs/benchmarks.md, issue 7, session 27): the proxy was good enough, the
cue was not. This network learns the cue from the training scenes' true shadow masks.

Network: :class:`~mvframe_sun_relight.network.ResnetGenerator` (the relighting net's
architecture), display-encoded RGB in, one logit out (sigmoid: the probability that the
pixel is sunlit, 1 lit as the masks). Trained by ``mvframe train sun_shadows`` with binary
cross-entropy against the true source mask, on the relighting trainer's crops and A.1
augmentation (exposure, white balance, gamma, sun and sky scales), so that it does not
depend on the capture's exposure. At inference the photo is area-downsampled to at most
:data:`WORK_WIDTH` columns first (the training scenes' width: a convolutional net sees
shadows at the scale it learned them) and the probability is returned at that size.

Weights file: safetensors with a JSON header (format :data:`DETECTOR_FORMAT`, the config,
free metadata), read as weights only.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mvframe import InputError

from .network import ResnetGenerator, encode, read_safetensors, write_model_file

DETECTOR_FORMAT = "mvframe.sun_relight.shadow_detector"
DETECTOR_VERSION = 1
#: Photos wider than this are area-downsampled to it before detection (training scenes'
#: width).
WORK_WIDTH = 256
SHIPPED_DETECTOR = Path(__file__).resolve().parent / "weights" / "shadow_detector.safetensors"


@dataclass(frozen=True)
class DetectorConfig:
    """Sizes of the detector; stored as JSON in its weights file and checkpoints."""

    channels: int = 16
    blocks: int = 4
    negative_slope: float = 0.2
    kind: str = "shadow_detector"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> DetectorConfig:
        unknown = set(d) - {f.name for f in fields(cls)}
        if unknown or d.get("kind") != "shadow_detector":
            raise ValueError(f"not a shadow detector config ({sorted(d)})")
        return cls(**d)


class ShadowDetector(nn.Module):
    """(N, 3, H, W) display-encoded image -> (N, 1, H, W) logit of 'sunlit'."""

    def __init__(self, config: DetectorConfig):
        super().__init__()
        self.config = config
        self.net = ResnetGenerator(3, 1, config.channels, config.blocks,
                                   slope=config.negative_slope)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        return self.net(image)


def detector_losses(model: ShadowDetector, batch: dict[str, torch.Tensor]
                    ) -> dict[str, torch.Tensor]:
    """Binary cross-entropy of the logit against the true source mask ``gt_src`` (1 lit),
    and the L1 of the probability (reported, not optimised)."""
    logit = model(batch["image"])
    gt = batch["gt_src"].clamp(0.0, 1.0)
    bce = F.binary_cross_entropy_with_logits(logit, gt)
    l1 = (torch.sigmoid(logit.detach()) - gt).abs().mean()
    return {"total": bce, "bce": bce, "l1": l1}


def save_detector(model: ShadowDetector, path: str | Path,
                  metadata: dict[str, Any] | None = None) -> None:
    """Write the detector's weights (atomically) with its config and ``metadata``."""
    write_model_file(model, path, DETECTOR_FORMAT, DETECTOR_VERSION, metadata)


def load_detector(path: str | Path) -> tuple[ShadowDetector, dict[str, Any]]:
    """The detector (eval mode) and its metadata; InputError naming ``path`` when the file
    is missing, damaged or not a detector."""
    path = Path(path)
    tensors, header = read_safetensors(path, "shadow detector weights file")
    if header.get("format") != DETECTOR_FORMAT:
        raise InputError(f"{path}: not a shadow detector weights file (format "
                         f"{header.get('format')!r})")
    try:
        model = ShadowDetector(DetectorConfig.from_dict(json.loads(header["config"])))
        model.load_state_dict(tensors, strict=True)
        metadata = json.loads(header.get("metadata", "{}"))
    except (KeyError, ValueError, TypeError, RuntimeError) as exc:
        raise InputError(f"{path}: weights do not match their config ({exc})") from None
    model.eval()
    return model, metadata


def work_size(width: int, height: int) -> tuple[int, int]:
    """(width, height) the detector works at for a photo of ``width x height``."""
    if width <= WORK_WIDTH:
        return width, height
    return WORK_WIDTH, max(1, round(height * WORK_WIDTH / width))


@torch.no_grad()
def lit_probability(model: ShadowDetector, linear: np.ndarray) -> np.ndarray:
    """Probability (h, w) float32 that each pixel of the linear RGB photo (H, W, 3) is
    sunlit, at :func:`work_size` (area-downsampled, display-encoded with the inference
    gamma)."""
    import cv2

    h, w = linear.shape[:2]
    ww, wh = work_size(w, h)
    img = np.asarray(linear, np.float32)
    if (ww, wh) != (w, h):
        img = cv2.resize(img, (ww, wh), interpolation=cv2.INTER_AREA)
    x = torch.from_numpy(np.ascontiguousarray(encode(img).transpose(2, 0, 1)))[None]
    return torch.sigmoid(model(x))[0, 0].numpy().astype(np.float32)
