"""PoseCNN-style segmentation and centre-voting network.

For every pixel the network predicts a class (background or one of the
objects), a unit vector (du, dv) towards the centre of the object the pixel
belongs to, and that centre's depth. :func:`detect` turns these maps into
detections by Hough voting (:mod:`selfpose.perception.hough`).

The backbone is a small U-Net whose width and depth are settings: the
``quick`` profile trains on a laptop CPU in minutes; the ``paper`` profile is
the same code with more channels and larger images.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from selfpose.perception.hough import Detection, hough_voting

#: a target label the losses skip (pixels of collected images that no label explains, see selfpose.data.collected)
IGNORE_LABEL = -1


@dataclass(frozen=True)
class SegmentationNetConfig:
    """Architecture settings (stored in checkpoints so a mismatch is caught on load)."""

    num_classes: int  # objects, without background
    width: int = 16  # channels after the stem; doubled at each stage
    stages: int = 3  # down-sampling stages after the stride-2 stem (input padded to a multiple of 2**(stages+1))
    use_depth: bool = False  # feed the depth image as a fourth input channel

    def to_meta(self) -> dict:
        return asdict(self)


def _block(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Conv2d(cin, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
        nn.Conv2d(cout, cout, 3, padding=1, bias=False),
        nn.BatchNorm2d(cout),
        nn.ReLU(inplace=True),
    )


class SegmentationNet(nn.Module):
    """U-Net with three heads. Input (B, 3 or 4, H, W) float in [0, 1] (depth channel in metres / 2).

    A stride-2 stem puts the U-Net at half resolution (4× less work on a CPU);
    the heads are upsampled back to the input size.

    Output dict: ``logits`` (B, C+1, H, W), ``direction`` (B, 2, H, W) unit vectors,
    ``depth`` (B, 1, H, W) centre depth in metres.
    """

    def __init__(self, cfg: SegmentationNetConfig):
        super().__init__()
        self.cfg = cfg
        cin = 4 if cfg.use_depth else 3
        widths = [cfg.width * 2**i for i in range(cfg.stages + 1)]
        self.stem = nn.Sequential(
            nn.Conv2d(cin, widths[0], 3, stride=2, padding=1, bias=False),
            nn.BatchNorm2d(widths[0]),
            nn.ReLU(inplace=True),
            _block(widths[0], widths[0]),
        )
        self.down = nn.ModuleList(_block(widths[i], widths[i + 1]) for i in range(cfg.stages))
        self.up = nn.ModuleList(_block(widths[i + 1] + widths[i], widths[i]) for i in reversed(range(cfg.stages)))
        self.head_cls = nn.Conv2d(widths[0], cfg.num_classes + 1, 1)
        self.head_dir = nn.Conv2d(widths[0], 2, 1)
        self.head_depth = nn.Conv2d(widths[0], 1, 1)
        self.register_buffer("mean", torch.tensor([0.45, 0.45, 0.45, 0.5][:cin]).view(1, cin, 1, 1))

    def forward(self, x: torch.Tensor, full_size: bool = True) -> dict[str, torch.Tensor]:
        """The three heads at the input's size, or with ``full_size=False`` at the network's half resolution.

        Training can compute its losses at half resolution against targets
        reduced by :func:`halve_targets` and skip the upsampling (see
        ``SegmentationTraining.half_resolution_loss``).
        """
        out = self.heads(x, full_size)
        out["direction"] = F.normalize(out["direction"], dim=1, eps=1e-6)
        return out

    def heads(self, x: torch.Tensor, full_size: bool = True) -> dict[str, torch.Tensor]:
        """:meth:`forward` with the centre directions not yet normalised to unit length (:func:`predict` normalises them itself)."""
        size = x.shape[-2:]
        y = self.decoder_features(x)[-1]

        def full(t: torch.Tensor) -> torch.Tensor:
            return F.interpolate(t, size=size, mode="bilinear", align_corners=False) if full_size else t

        depth = F.softplus(full(self.head_depth(y))) + 0.05
        return {"logits": full(self.head_cls(y)), "direction": full(self.head_dir(y)), "depth": depth}

    def decoder_features(self, x: torch.Tensor) -> list[torch.Tensor]:
        """The decoder's feature maps of input ``x`` (B, 3 or 4, H, W), coarsest first.

        Entry k has ``width · 2**(stages − 1 − k)`` channels at 1 / 2**(stages − k)
        of the input's size (exactly so where H and W are multiples of
        2**(stages + 1), as :func:`predict` pads them); the last, at half
        resolution, is what the three heads read. Other heads (PoseCNN's rotation
        regression, :mod:`selfpose.perception.rotation_head`) pool from them.
        """
        x = x - self.mean
        skips = [self.stem(x)]
        for down in self.down:
            skips.append(down(F.max_pool2d(skips[-1], 2)))
        y = skips.pop()
        out = []
        for up in self.up:
            skip = skips.pop()
            y = F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False)
            y = up(torch.cat([y, skip], dim=1))
            out.append(y)
        return out


@torch.no_grad()
def with_added_classes(net: SegmentationNet, extra: int, bias_offset: float = -1.0) -> SegmentationNet:
    """A copy of ``net`` whose class head has ``extra`` more classes (labels after its own), every other weight the same.

    A new class's row of the 1 × 1 head starts as the mean of the objects' rows
    with its bias lowered by ``bias_offset`` (so nothing is called the new class
    before fine-tuning teaches it), plus a little noise to tell the rows apart:
    the object learned after the others (``selfpose learn``) starts as what the
    network calls "some object", and fine-tuning only has to tell it apart.
    """
    if extra < 1:
        raise ValueError(f"extra must be at least 1, got {extra}")
    cfg = SegmentationNetConfig(**{**net.cfg.to_meta(), "num_classes": net.cfg.num_classes + extra})
    wider = SegmentationNet(cfg)
    state = {k: v for k, v in net.state_dict().items() if not k.startswith("head_cls.")}
    wider.load_state_dict(state, strict=False)
    old = net.cfg.num_classes + 1
    w, b = net.head_cls.weight, net.head_cls.bias
    gen = torch.Generator().manual_seed(old)
    wider.head_cls.weight[:old] = w
    wider.head_cls.bias[:old] = b
    wider.head_cls.weight[old:] = w[1:].mean(0, keepdim=True) + 0.01 * w.abs().mean() * torch.randn((extra, *w.shape[1:]), generator=gen)
    wider.head_cls.bias[old:] = b[1:].mean() + bias_offset
    return wider


def segmentation_loss(
    out: dict[str, torch.Tensor],
    labels: torch.Tensor,
    directions: torch.Tensor,
    centre_depth: torch.Tensor,
    class_weights: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Losses for one batch.

    Args:
        out: the network's output.
        labels: (B, H, W) int64 class per pixel (0 background, :data:`IGNORE_LABEL` skipped).
        directions: (B, 2, H, W) target unit vectors (zero on background).
        centre_depth: (B, H, W) target centre depth in metres (ignored on background).
        class_weights: (C+1,) cross-entropy weights (background is most pixels).

    Returns ``{"total", "class", "direction", "depth"}``.
    """
    ce = F.cross_entropy(out["logits"], labels, weight=class_weights, ignore_index=IGNORE_LABEL)
    fg = (labels > 0).unsqueeze(1).float()
    n = fg.sum().clamp(min=1.0)
    l_dir = (F.smooth_l1_loss(out["direction"], directions, reduction="none", beta=0.1) * fg).sum() / (2 * n)
    l_depth = (torch.abs(out["depth"][:, 0] - centre_depth) * fg[:, 0]).sum() / n
    total = ce + l_dir + 0.5 * l_depth
    return {"total": total, "class": ce, "direction": l_dir, "depth": l_depth}


def halve_targets(labels: torch.Tensor, directions: torch.Tensor, centre_depth: torch.Tensor, num_classes: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Targets of :func:`segmentation_loss` at half resolution, one value per 2 × 2 block of pixels.

    A block takes its most frequent class (background on a tie), and the mean
    direction (renormalised) and centre depth of its pixels of that class, so
    a block on the border of two objects does not mix their centres. The half-
    resolution grid is the one :class:`SegmentationNet` computes on (its
    stride-2 stem), whose pixel centres are the centres of the blocks.

    Args: labels (B, H, W) int64, directions (B, 2, H, W), centre_depth (B, H, W), with H and W even.
    Returns the same three at (H/2, W/2).
    """
    h, w = labels.shape[-2:]
    if h % 2 or w % 2:
        raise ValueError(f"halve_targets needs an even image size, got {w}x{h}")
    share = F.avg_pool2d(F.one_hot(labels, num_classes + 1).permute(0, 3, 1, 2).float(), 2)
    half = share.argmax(1)
    same = (labels == half.repeat_interleave(2, 1).repeat_interleave(2, 2)).unsqueeze(1).float()
    count = F.avg_pool2d(same, 2).clamp(min=1e-6)
    dirs = F.normalize(F.avg_pool2d(directions * same, 2) / count, dim=1, eps=1e-6)
    fg = (half > 0).unsqueeze(1).float()
    depth = F.avg_pool2d(centre_depth.unsqueeze(1) * same, 2) / count
    return half, dirs * fg, (depth * fg)[:, 0]


def network_input(rgb: np.ndarray, depth: np.ndarray | None = None) -> torch.Tensor:
    """(B, 3 or 4, H, W) float input from rgb (B, H, W, 3) uint8 and optional depth (B, H, W) metres.

    Depth enters as metres / 2 (about [0, 1] on a table top); invalid pixels stay 0.
    """
    x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(0, 3, 1, 2).float().div(255.0)
    if depth is not None:
        d = torch.from_numpy(np.ascontiguousarray(depth, dtype=np.float32)).unsqueeze(1) / 2.0
        x = torch.cat([x, d.clamp(0.0, 2.0)], dim=1)
    return x


@torch.inference_mode()
def predict(net: SegmentationNet, rgb: np.ndarray, depth: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Run the network on one image.

    Args:
        rgb: (H, W, 3) uint8.
        depth: (H, W) float32 metres, needed when the network uses depth.

    Returns ``labels`` (H, W) int, ``probs`` (H, W, C+1) float32, ``direction`` (H, W, 2),
    ``depth`` (H, W) centre depth in metres.
    """
    net.eval()
    if net.cfg.use_depth and depth is None:
        raise ValueError("this segmentation network takes depth as input; pass the depth image")
    x = network_input(rgb[None], depth[None] if net.cfg.use_depth else None)
    h, w = rgb.shape[:2]
    m = 2 ** (net.cfg.stages + 1)
    ph, pw = (-h) % m, (-w) % m
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    out = net.heads(x)
    probs = torch.softmax(out["logits"], dim=1)[0, :, :h, :w].numpy()
    # torch's reductions over the two direction channels and the classes run a slow strided path on a CPU
    # (4 ms each on a 160x120 frame); the same values, plane by plane: the unit vector as F.normalize gives it
    # (its norm is the correctly rounded sqrt(du² + dv²)), and the first class of the largest probability, as argmax
    du, dv = out["direction"][0, :, :h, :w].numpy()
    norm = np.maximum(np.sqrt(du * du + dv * dv), np.float32(1e-6))
    return {
        "labels": first_argmax(probs),
        "probs": probs.transpose(1, 2, 0),
        "direction": np.stack([du / norm, dv / norm], axis=-1),
        "depth": out["depth"][0, 0, :h, :w].numpy(),
    }


def first_argmax(planes: Iterable[np.ndarray]) -> np.ndarray:
    """Per pixel, the index (H, W) int64 of the largest of ``planes`` (C arrays (H, W), e.g. a (C, H, W) array or a generator),
    the first of equal ones (as ``argmax`` over C), one plane at a time (no strided pass over the class axis)."""
    planes = iter(planes)
    best = np.array(next(planes), copy=True)
    labels = np.zeros(best.shape, np.uint8)
    for c, plane in enumerate(planes, start=1):
        if c == 256:
            labels = labels.astype(np.int64)
        np.copyto(labels, c, where=plane > best)
        np.maximum(best, plane, out=best)
    return labels.astype(np.int64)


def detect(prediction: dict[str, np.ndarray], num_classes: int, **voting) -> list[Detection]:
    """Detections from :func:`predict`'s maps by Hough voting (keyword arguments go to :func:`hough_voting`)."""
    return hough_voting(prediction["labels"], prediction["direction"], prediction["depth"], num_classes=num_classes, **voting)
