"""The reference depth-completion network (torch, the optional ``train`` extra).

A compact U-Net in the spirit of the published transparent-object depth-completion baselines
(TransCG's DFNet, ClearGrasp's refinement): RGB + raw depth in, completed depth out. Four
resolutions, two 3x3 conv + BatchNorm + ReLU blocks per level, bilinear up-sampling with skip
connections, ``width`` channels at full resolution (16 -> ~0.49 M parameters). It predicts a
correction to the hole-filled raw depth (``frames.fill_holes``), so an untrained network already
returns the non-learned baseline and training spends its budget on what a sensor gets wrong:
glass, edges, the holes' shapes. Depth enters and leaves relative to each frame's mean raw depth
(scale-equivariant), so real rooms deeper than the rendered tables are no extrapolation.

Loss: L1 on every pixel with ground truth, the transparent region weighted ``1 + tr_weight``
(the papers up-weight Ω_tr; TCG-Depth and TransCG score there).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from generator.benchmark.frames import INPUT_CHANNELS

LEVELS = 4


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class DepthUNet(nn.Module):
    def __init__(self, width: int = 16):
        super().__init__()
        chans = [width * 2**i for i in range(LEVELS)]
        self.down = nn.ModuleList()
        cin = len(INPUT_CHANNELS)
        for c in chans:
            self.down.append(_block(cin, c))
            cin = c
        self.up = nn.ModuleList(_block(chans[i + 1] + chans[i], chans[i]) for i in reversed(range(LEVELS - 1)))
        self.head = nn.Conv2d(chans[0], 1, 1)
        nn.init.zeros_(self.head.weight)  # start as the hole-filled raw depth
        nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x: (B, 5, H, W) network_inputs -> (B, H, W) depth in metres.

        Scale-equivariant: the depth channel is divided by each frame's mean valid raw depth and the
        output multiplied back, so a scene twice as far (the same picture) gives twice the depth —
        a network that never saw a wall at 2 m still treats it like the tables it trained on."""
        h, w = x.shape[-2:]
        filled, valid = x[:, 3], x[:, 4]
        scale = ((filled * valid).sum((1, 2)) / valid.sum((1, 2)).clamp_min(1.0)).clamp_min(1e-3)[:, None, None]
        x = torch.cat([x[:, :3], (filled / scale)[:, None], valid[:, None]], dim=1)
        m = 2 ** (LEVELS - 1)
        y = F.pad(x, (0, (-w) % m, 0, (-h) % m), mode="replicate")
        skips = []
        for i, block in enumerate(self.down):
            y = block(y if i == 0 else F.max_pool2d(y, 2))
            skips.append(y)
        for block, skip in zip(self.up, reversed(skips[:-1]), strict=True):
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = block(torch.cat([y, skip], dim=1))
        correction = self.head(y)[:, 0, :h, :w]
        return (x[:, 3] + correction) * scale


def loss_fn(pred: torch.Tensor, gt: torch.Tensor, mask_tr: torch.Tensor, tr_weight: float) -> torch.Tensor:
    """Weighted L1 over pixels with ground truth (gt > 0)."""
    valid = (gt > 0).float()
    weight = valid * (1.0 + tr_weight * mask_tr.float())
    return (weight * (pred - gt).abs()).sum() / weight.sum().clamp_min(1.0)


def parameter_count(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
