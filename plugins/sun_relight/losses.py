"""Training losses of sun_relight (thesis 4.3.4, eq. 4.2-4.5) with the weight maps w1, w2
and an offline substitute for the perceptual term.

    L         = L_relight + L_src + L_tgt                              (4.2)
    L_src     = E[ |r_src - S*_src| ]                                  (4.3)
    L_tgt     = E[ w1 * P(r_tgt, S*_tgt) ]                             (4.4)
    L_relight = E[ w2 * P(I_R, I*) ]  (+ E[ P(C, C*) ], see below)     (4.5)

**P, offline.** The thesis' P compares VGG19 features (Chen & Koltun). No pretrained
weights may be downloaded here, so P is replaced by a per-pixel map that the weights
multiply directly::

    P(x, y) = 1.0 * |x - y|  +  0.5 * (1 - SSIM(x, y)) / 2  +  0.5 * |grad x - grad y|

(mean over channels; SSIM from ``kornia.metrics.ssim`` with a 7x7 Gaussian window, its
local map; grad = forward differences in x and y, each L1). L1 anchors colour and level,
SSIM the local structure and contrast a perceptual loss rewards, the gradient term the
sharpness of shadow boundaries. The weights (1, 0.5, 0.5) put the three terms at similar
magnitudes on our data at the start of training.

**w1** (4.4): "pixels shadowed by geometry that is not reconstructed in the proxy" are
those the ground truth puts in shadow while the proxy's mask says sunlit, i.e.
``S*_tgt < 0.5 and S_tgt(proxy) >= 0.5``; w1 = 1/10 there, 1 elsewhere. Only the
ground-truth and proxy masks enter (not the network's output), so w1 is a constant of the
sample. (The reverse error, proxy shadow where the truth is lit, is over-reconstruction,
which the RGB shadow images exist to expose: it keeps full weight.)

**w2** (4.5): ``1 - 0.9 |r_tgt - S*_tgt|``, computed from the refined target mask but
detached, so that it only weights the relighting loss and does not push the refiner. In
the no_refinement ablation r_tgt is the proxy mask.

**Cloudy output.** The thesis trains the network to output a cloudy image too (4.4.2)
without writing its loss; we add E[P(C, C*)], unweighted (no shadows in it), to
L_relight.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

#: weights of the terms of the offline perceptual substitute P
P_L1, P_SSIM, P_GRAD = 1.0, 0.5, 0.5
SSIM_WINDOW = 7
#: w1 on pixels shadowed by geometry the proxy lacks (thesis: 1/10)
W1_MISSING = 0.1


def ssim_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Local SSIM (N, C, H, W) of two (N, C, H, W) images (kornia, Gaussian window)."""
    from kornia.metrics import ssim

    return ssim(x, y, SSIM_WINDOW, max_val=1.0, padding="same")


def gradient_l1_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """|dx x - dx y| + |dy x - dy y| per pixel (N, C, H, W) (forward differences, the last
    row/column padded with zero difference)."""
    d = x - y
    gx = F.pad(d[..., :, 1:] - d[..., :, :-1], (0, 1, 0, 0))
    gy = F.pad(d[..., 1:, :] - d[..., :-1, :], (0, 0, 0, 1))
    return gx.abs() + gy.abs()


def perceptual_map(x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """The offline substitute of P as a per-pixel map (N, 1, H, W) (mean over channels)."""
    m = P_L1 * (x - y).abs()
    m = m + P_SSIM * (1.0 - ssim_map(x, y)) * 0.5
    m = m + P_GRAD * gradient_l1_map(x, y)
    return m.mean(1, keepdim=True)


def weight_w1(gt_tgt: torch.Tensor, proxy_tgt: torch.Tensor) -> torch.Tensor:
    """w1 (N, 1, H, W) from the true and proxy target masks (1 lit, 0 shadow): 1/10 where
    the truth is in shadow but the proxy lit (a caster missing from the proxy), else 1."""
    missing = (gt_tgt < 0.5) & (proxy_tgt >= 0.5)
    return torch.where(missing, torch.full_like(gt_tgt, W1_MISSING), torch.ones_like(gt_tgt))


def weight_w2(refined_tgt: torch.Tensor, gt_tgt: torch.Tensor) -> torch.Tensor:
    """w2 = 1 - 0.9 |r_tgt - S*_tgt| (N, 1, H, W), detached (|.| clipped to [0, 1])."""
    return 1.0 - 0.9 * (refined_tgt.detach() - gt_tgt).abs().clamp(0.0, 1.0)


def relight_losses(out: dict[str, torch.Tensor], batch: dict[str, torch.Tensor],
                   refinement: bool = True) -> dict[str, torch.Tensor]:
    """Eq. 4.2-4.5 on a batch. ``out`` is :class:`network.SunRelightNet`'s dict;
    ``batch`` holds ``target`` and ``cloudy`` (N, 3, H, W), ``gt_src``, ``gt_tgt``,
    ``shadow_tgt`` (proxy) (N, 1, H, W). Returns ``total``, ``relight``, ``cloudy``,
    ``src``, ``tgt`` (scalars; ``src``/``tgt`` are 0 without refinement)."""
    gt_src, gt_tgt = batch["gt_src"], batch["gt_tgt"]
    w2 = weight_w2(out["refined_tgt"], gt_tgt)
    l_relight = (w2 * perceptual_map(out["relit"], batch["target"])).mean()
    l_cloudy = perceptual_map(out["cloudy"], batch["cloudy"]).mean()
    zero = l_relight.new_zeros(())
    if refinement:
        l_src = (out["refined_src"] - gt_src).abs().mean()
        w1 = weight_w1(gt_tgt, batch["shadow_tgt"])
        l_tgt = (w1 * perceptual_map(out["refined_tgt"], gt_tgt)).mean()
    else:
        l_src = l_tgt = zero
    total = l_relight + l_cloudy + l_src + l_tgt
    return {"total": total, "relight": l_relight, "cloudy": l_cloudy, "src": l_src,
            "tgt": l_tgt}
