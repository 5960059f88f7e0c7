"""Augmented auto-encoder (as in PoseRBPF / Sundermeyer et al.): RoI → code → clean rendering.

The encoder maps a (3, S, S) RoI to a unit-normalised code (128-d by default);
the decoder reconstructs the clean rendering of the object at the same
rotation. Trained on augmented inputs (backgrounds, lights, occlusion,
truncation, shifts, scale jitter, noise), the code depends on the object's
rotation and little else, so a codebook of codes over a rotation grid turns a
RoI into a rotation distribution.

selfpose trains one auto-encoder per object, as PoseRBPF does: a new object
(``selfpose objects add``) trains only its own network, and fine-tuning one
object on self-labelled data cannot degrade another.

Unlike the original AAE, every convolution but the output one is followed by
batch normalization: after 1,000 steps it lifted retrieval within 15° on
augmented cracker_box RoIs from 22% to 56% (foam_brick: 4% to 18%).
``decoder_width`` can make the decoder narrower than the encoder (only the
encoder makes the codes): half as wide, after 1,000 steps it scored as well or
better (cracker_box 87% vs 85%, mug 56% vs 49% within 15° on RoIs at the true
centre); the README gives a full benchmark run with it.

``kernel`` sets the encoder's kernels (the AAE's 5 × 5 by default). The
encoder is 86% of a 64-px auto-encoder's multiply-adds and runs in training,
in every codebook, filter step and gate check; with 3 × 3 kernels it is 0.36×
of them, and after the quick profile's 1,200 steps retrieval within 15° was as
good or better (64.9% against 62.6% of 1,101 synthetic RoIs, 48.8% against
47.5% of 160 world snapshots; docs/perception.md), so the quick profile uses 3.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class AutoencoderConfig:
    """Architecture settings (stored in checkpoints)."""

    roi_size: int = 64  # input/output side in pixels; a power of two ≥ 32
    code_dim: int = 128
    width: int = 32  # channels of the first conv; doubled at each stage, capped at 8× width
    batch_norm: bool = True  # after every conv but the last (see the module docstring)
    decoder_width: int | None = None  # the decoder's first-stage channels (default: ``width``)
    kernel: int = 5  # the encoder's convolutions' side (odd; the AAE's 5; 3 is 0.36x the multiply-adds, see the module docstring)

    def to_meta(self) -> dict:
        return asdict(self)

    @property
    def stages(self) -> int:
        n = self.roi_size.bit_length() - 1
        if 2**n != self.roi_size or self.roi_size < 32:
            raise ValueError(f"roi_size must be a power of two ≥ 32, got {self.roi_size}")
        return n - 2  # down to 4×4

    def __post_init__(self):
        if self.kernel < 1 or self.kernel % 2 == 0:
            raise ValueError(f"kernel must be odd and positive (it is padded by (kernel − 1) / 2 on each side), got {self.kernel}")


def _norm(cfg: AutoencoderConfig, channels: int) -> list[nn.Module]:
    return [nn.BatchNorm2d(channels)] if cfg.batch_norm else []


class Autoencoder(nn.Module):
    """Input (B, 3, S, S) float in [0, 1]; ``encode`` → (B, D) unit codes; ``forward`` → (reconstruction, code)."""

    def __init__(self, cfg: AutoencoderConfig):
        super().__init__()
        self.cfg = cfg
        widths = [min(cfg.width * 2**i, cfg.width * 8) for i in range(cfg.stages)]
        layers, cin = [], 3
        for w in widths:
            layers += [nn.Conv2d(cin, w, cfg.kernel, stride=2, padding=cfg.kernel // 2), *_norm(cfg, w), nn.LeakyReLU(0.2, inplace=True)]
            cin = w
        self.encoder = nn.Sequential(*layers)
        self.fc_enc = nn.Linear(cin * 16, cfg.code_dim)
        dw = cfg.decoder_width if cfg.decoder_width is not None else cfg.width
        dec_widths = [min(dw * 2**i, dw * 8) for i in range(cfg.stages)]
        self.fc_dec = nn.Linear(cfg.code_dim, dec_widths[-1] * 16)
        dec, rev = [], list(reversed(dec_widths))
        for i, w in enumerate(rev):
            cout = rev[i + 1] if i + 1 < len(rev) else 3
            dec.append(nn.ConvTranspose2d(w, cout, 4, stride=2, padding=1))
            if i + 1 < len(rev):
                dec += [*_norm(cfg, cout), nn.LeakyReLU(0.2, inplace=True)]
        self.decoder = nn.Sequential(*dec)
        self._bottleneck = dec_widths[-1]

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        h = self.encoder(x - 0.5)
        return F.normalize(self.fc_enc(h.flatten(1)), dim=1)

    def decode(self, code: torch.Tensor) -> torch.Tensor:
        h = self.fc_dec(code).view(-1, self._bottleneck, 4, 4)
        return torch.sigmoid(self.decoder(F.leaky_relu(h, 0.2)))

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        code = self.encode(x)
        return self.decode(code), code


def bootstrapped_l2(recon: torch.Tensor, target: torch.Tensor, keep: float = 0.25) -> torch.Tensor:
    """Mean of the largest ``keep`` share of per-pixel squared errors (the AAE's bootstrapped loss)."""
    err = ((recon - target) ** 2).sum(1).flatten(1)
    k = max(1, int(err.shape[1] * keep))
    return err.topk(k, dim=1).values.mean()
