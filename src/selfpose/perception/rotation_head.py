"""PoseCNN's rotation regression: one quaternion per class from features pooled in a detection's box.

PoseCNN (Xiang et al. 2018) finds objects as the segmentation network does
here (labels, centre votes, centre depth) and regresses each object's 3D
rotation directly: features of the detection's box are pooled by RoI align
and a small MLP outputs one quaternion per class, the detected class's being
the estimate. Here the features are the landed segmentation network's own
decoder maps (:meth:`SegmentationNet.decoder_features`), which stays frozen,
so the particle filter's networks do not change when a head is trained.

What the head regresses is the rotation *as seen in the object's RoI*,
``R_roi_obj`` (:mod:`selfpose.perception.roi`): the object's appearance in its
box depends on the rotation relative to the viewing ray through its centre,
not on where in the image it stands (off the optical axis the two differ by up
to the half field of view, about 35° on the D415). ``pose_from_roi`` turns it,
with the Hough centre and the predicted centre depth, into ``T_cam_obj``.

Boxes are squares around the detected box's middle (side: its larger extent
times ``1 + BOX_MARGIN``), in *edge* pixel coordinates of the network's input:
the image spans [0, W] × [0, H], pixel (u, v) covers [u, u + 1] × [v, v + 1].
An edge coordinate scales with the image size, so boxes of a 640 × 480 frame
map onto the network's 160 × 120 input by a division.

Losses (PoseCNN's, in m² with model points in metres): PLoss, the mean squared
distance between model points under the two rotations, for objects without
symmetry; ShapeMatch (SLoss), the mean squared distance from each point under
the estimate to the *closest* point under the truth, for symmetric objects, so
that every rotation equivalent under the symmetry costs nothing. ShapeMatch
has local minima, though: a box turned so that its axes are permuted has each
point near *some* point of the true box. Overfitting 8 images, 5 of 7 RoIs of
a 10 × 6 × 3 cm box stayed there (about 90° off, loss stuck at 1–4·10⁻⁴ m²)
however long they trained. For objects with a *finite* symmetry group
(``DISCRETE``) the default is therefore the group's PLoss, min over S of
PLoss(R, R_true S), zero at exactly the same rotations and with no minimum
but those (PLoss alone has a single one on SO(3)); ``symmetric_loss=
"shape_match"`` restores PoseCNN's choice. Axial objects, whose group is
continuous, always get ShapeMatch.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from selfpose.objects.model import ObjectModel, Symmetry
from selfpose.perception.checkpoint import CheckpointError, load_checkpoint, load_state
from selfpose.perception.codebook import weights_hash
from selfpose.perception.roi import RoiCamera, roi_tensor
from selfpose.perception.segmentation import SegmentationNet, network_input
from selfpose.rotations_torch import quaternion_to_matrix

KIND = "rotation_head"
FEATURES = ("decoder", "roi")  # what the head reads: the segmentation decoder's maps, or the masked full-resolution RoI
ROI_MEAN = 0.3  # subtracted from RoI pixels in [0, 1] (masked RoIs are mostly black)
BOX_MARGIN = 0.1  # the pooled square extends this share of the box's larger side beyond it
LOSS_POINTS = 256  # model points per object in the losses


@dataclass(frozen=True)
class RotationHeadConfig:
    """Architecture settings (stored in checkpoints).

    ``features="decoder"`` (PoseCNN's design): ``feature_channels`` are the
    channels of the decoder maps pooled, coarsest first, the finest
    ``len(feature_channels)`` of the segmentation network's. ``features="roi"``:
    the head's own convolutions (``trunk`` channels, stride 2 each) read the
    masked full-resolution RoI (``roi_size`` px, cut by the object's
    :class:`~selfpose.perception.roi.RoiCamera` at ``render_depth``), as the
    auto-encoders do; see :class:`RotationHead` for why both exist.
    """

    num_classes: int
    feature_channels: tuple[int, ...] = ()
    features: str = "decoder"  # "decoder" or "roi"
    roi_size: int = 64
    render_depth: float = 0.6
    trunk: tuple[int, ...] = (32, 64, 128, 128)
    pool: int = 7  # RoI align output side (bins)
    conv: int = 64  # channels of two 3×3 convolutions on the pooled features (0: none)
    hidden: int = 256  # width of the MLP's two hidden layers
    norm: bool = True  # batch normalization after each convolution

    def __post_init__(self) -> None:
        if self.features not in FEATURES:
            raise ValueError(f"features must be one of {', '.join(FEATURES)}, got {self.features!r}")
        object.__setattr__(self, "feature_channels", tuple(int(c) for c in self.feature_channels))
        object.__setattr__(self, "trunk", tuple(int(c) for c in self.trunk))
        if self.features == "roi" and self.roi_size % 2 ** len(self.trunk):
            raise ValueError(f"roi_size {self.roi_size} must be a multiple of 2**{len(self.trunk)} (one halving per trunk layer)")

    def to_meta(self) -> dict:
        return {**asdict(self), "feature_channels": list(self.feature_channels), "trunk": list(self.trunk)}


def decoder_channels(net: SegmentationNet, levels: int) -> tuple[int, ...]:
    """Channels of the finest ``levels`` decoder maps of ``net``, coarsest first."""
    if not 1 <= levels <= net.cfg.stages:
        raise ValueError(f"levels must be in [1, {net.cfg.stages}] for this network, got {levels}")
    return tuple(net.cfg.width * 2**k for k in reversed(range(levels)))


def roi_align(features: torch.Tensor, boxes: torch.Tensor, image_index: torch.Tensor, input_size: tuple[int, int], pool: int, samples: int = 2) -> torch.Tensor:
    """Features (R, C, pool, pool) averaged over ``samples``² bilinear samples in each of a box's bins.

    Args:
        features: (B, C, h, w), a map covering the whole (padded) input of ``input_size`` (W, H) pixels.
        boxes: (R, 4) (x0, y0, x1, y1) in edge pixel coordinates of that input.
        image_index: (R,) int64, the image of each box.
    Outside the map counts as zero.
    """
    n = pool * samples
    t = (torch.arange(n, dtype=features.dtype, device=features.device) + 0.5) / n
    x = boxes[:, 0:1] + t * (boxes[:, 2:3] - boxes[:, 0:1])  # (R, n)
    y = boxes[:, 1:2] + t * (boxes[:, 3:4] - boxes[:, 1:2])
    # align_corners=False: −1 and +1 are the outer edges of the map, i.e. 0 and W of the input
    gx = x / input_size[0] * 2 - 1
    gy = y / input_size[1] * 2 - 1
    grid = torch.stack(torch.broadcast_tensors(gx[:, None, :], gy[:, :, None]), dim=-1)  # (R, n, n, 2), [..., 0] = x
    sampled = F.grid_sample(features[image_index], grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return F.avg_pool2d(sampled, samples)


def _conv(cin: int, cout: int, norm: bool) -> list[nn.Module]:
    if norm:
        return [nn.Conv2d(cin, cout, 3, padding=1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True)]
    return [nn.Conv2d(cin, cout, 3, padding=1), nn.ReLU(inplace=True)]


class RotationHead(nn.Module):
    """Features of a detection → (conv) → MLP → one unit quaternion (x, y, z, w) per class; the detected class's is ``R_roi_obj``.

    Two inputs, by ``cfg.features``:

    - ``"decoder"``, PoseCNN's: ``forward(features, boxes, image_index, labels,
      input_size)`` pools the segmentation network's decoder maps (all of them;
      the finest the config names are used) by RoI align in boxes (R, 4) in edge
      pixels of the padded input of ``input_size`` (W, H).
    - ``"roi"``: ``forward_rois(rois, labels)`` reads masked RoIs (R, 3, S, S) in
      [0, 1], cut from the full-resolution frame as the auto-encoders' are.

    Why the second: the segmentation network runs at 160 × 120 in the quick
    profile, where an object spans 20–60 pixels and its decoder maps carry
    little of its orientation. A head on them did not learn beyond one rotation
    per class in 1,200–6,000 steps (frozen maps, a trainable copy of the whole
    network, quaternion or 6D output, with and without batch norm: measured,
    docs/posecnn.md), while the same regression from 64-pixel RoIs learned at
    once. PoseCNN's own rotation branch pools VGG16 maps of the 640 × 480 frame.
    """

    def __init__(self, cfg: RotationHeadConfig):
        super().__init__()
        self.cfg = cfg
        if cfg.features == "decoder":
            c = sum(cfg.feature_channels)
            self.conv = nn.Sequential(*_conv(c, cfg.conv, cfg.norm), *_conv(cfg.conv, cfg.conv, cfg.norm)) if cfg.conv else nn.Identity()
            flat = (cfg.conv or c) * cfg.pool * cfg.pool
        else:
            layers, cin = [], 3
            for cout in cfg.trunk:
                layers += [nn.Conv2d(cin, cout, 5, stride=2, padding=2, bias=not cfg.norm)]
                layers += [nn.BatchNorm2d(cout)] if cfg.norm else []
                layers += [nn.ReLU(inplace=True)]
                cin = cout
            self.conv = nn.Sequential(*layers)
            flat = cin * (cfg.roi_size // 2 ** len(cfg.trunk)) ** 2
        self.mlp = nn.Sequential(
            nn.Flatten(),
            nn.Linear(flat, cfg.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.hidden, cfg.hidden),
            nn.ReLU(inplace=True),
            nn.Linear(cfg.hidden, 4 * cfg.num_classes),
        )
        # Start every class at the identity, not at a random (possibly near-zero) quaternion.
        last = self.mlp[-1]
        nn.init.normal_(last.weight, std=1e-3)
        with torch.no_grad():
            last.bias.copy_(torch.tensor([0.0, 0.0, 0.0, 1.0]).repeat(cfg.num_classes))

    def forward(self, features: list[torch.Tensor], boxes: torch.Tensor, image_index: torch.Tensor, labels: torch.Tensor, input_size: tuple[int, int]) -> torch.Tensor:
        if self.cfg.features != "decoder":
            raise ValueError("this rotation head reads RoIs (features='roi'); call forward_rois")
        levels = features[-len(self.cfg.feature_channels):]
        got = tuple(f.shape[1] for f in levels)
        if got != self.cfg.feature_channels:
            raise ValueError(f"the rotation head pools decoder maps of {self.cfg.feature_channels} channels, got {got}")
        pooled = torch.cat([roi_align(f, boxes, image_index, input_size, self.cfg.pool) for f in levels], dim=1)
        return self._quaternions(pooled, labels)

    def forward_rois(self, rois: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        """(R, 4) unit quaternions of ``R_roi_obj`` from masked RoIs (R, 3, S, S) in [0, 1] and their classes (R,) (1-based)."""
        if self.cfg.features != "roi":
            raise ValueError("this rotation head pools decoder maps (features='decoder'); call it with them")
        if tuple(rois.shape[1:]) != (3, self.cfg.roi_size, self.cfg.roi_size):
            raise ValueError(f"the rotation head reads RoIs of 3 × {self.cfg.roi_size} × {self.cfg.roi_size}, got {tuple(rois.shape[1:])}")
        return self._quaternions(rois - ROI_MEAN, labels)

    def _quaternions(self, x: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        q = self.mlp(self.conv(x)).view(-1, self.cfg.num_classes, 4)
        q = q[torch.arange(len(q), device=q.device), labels - 1]
        return F.normalize(q, dim=-1, eps=1e-8)

    def roi_camera(self, model: ObjectModel) -> RoiCamera:
        """The camera the ``"roi"`` head's RoIs of ``model`` are cut with."""
        return RoiCamera.for_object(model.diameter, self.cfg.roi_size, self.cfg.render_depth)


# -- boxes and network input --------------------------------------------------------------------

def square_boxes(boxes: np.ndarray, margin: float = BOX_MARGIN) -> np.ndarray:
    """Squares (R, 4) around the middle of boxes (R, 4) (x0, y0, x1, y1), side = larger extent × (1 + ``margin``)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    c = (b[:, :2] + b[:, 2:]) / 2
    half = np.maximum(b[:, 2] - b[:, 0], b[:, 3] - b[:, 1])[:, None] * (1 + margin) / 2
    return np.hstack([c - half, c + half])


def mask_box(mask: np.ndarray) -> np.ndarray:
    """(4,) edge-pixel box (x0, y0, x1, y1) of the True pixels of ``mask`` (H, W)."""
    v, u = np.nonzero(mask)
    return np.array([u.min(), v.min(), u.max() + 1, v.max() + 1], dtype=np.float64)


def detection_box(box: tuple[int, int, int, int]) -> np.ndarray:
    """(4,) edge-pixel box of a :class:`~selfpose.perception.hough.Detection`'s inclusive pixel box."""
    u0, v0, u1, v1 = box
    return np.array([u0, v0, u1 + 1, v1 + 1], dtype=np.float64)


def padded_input(net: SegmentationNet, rgb: np.ndarray, depth: np.ndarray | None) -> tuple[torch.Tensor, tuple[int, int]]:
    """Network input (B, 3 or 4, H', W') of images rgb (B, H, W, 3) uint8 and depth (B, H, W) metres, padded as :func:`predict` pads.

    Returns the tensor and its padded size (W', H'); boxes of the unpadded images
    keep their edge coordinates (the padding is at the right and bottom).
    """
    if net.cfg.use_depth and depth is None:
        raise ValueError("this segmentation network takes depth as input; pass the depth images")
    x = network_input(rgb, depth if net.cfg.use_depth else None)
    m = 2 ** (net.cfg.stages + 1)
    h, w = x.shape[-2:]
    ph, pw = (-h) % m, (-w) % m
    if ph or pw:
        x = F.pad(x, (0, pw, 0, ph), mode="replicate")
    return x, (w + pw, h + ph)


def resized_frame(rgb: np.ndarray, depth: np.ndarray | None, input_size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray | None, tuple[float, float]]:
    """A frame rgb (H, W, 3) and depth (H, W) at the network's ``input_size`` (W, H), as the detector resizes it, and the scale (W / w, H / h)."""
    h, w = rgb.shape[:2]
    iw, ih = input_size
    if (w, h) == (iw, ih):
        return rgb, depth, (1.0, 1.0)
    small = cv2.resize(rgb, (iw, ih), interpolation=cv2.INTER_AREA)
    small_depth = None if depth is None else cv2.resize(depth.astype(np.float32), (iw, ih), interpolation=cv2.INTER_NEAREST)
    return small, small_depth, (w / iw, h / ih)


@torch.no_grad()
def predict_rotations(head: RotationHead, net: SegmentationNet, rgb: np.ndarray, depth: np.ndarray | None, boxes: np.ndarray, labels: np.ndarray, input_size: tuple[int, int]) -> np.ndarray:
    """``R_roi_obj`` (R, 3, 3) of the objects in edge-pixel boxes (R, 4) of one frame (rgb (H, W, 3) uint8, depth (H, W) m).

    ``labels`` (R,) are their classes (1-based); the frame is resized to the
    network's ``input_size`` (W, H) as the detector resizes it, and the boxes made
    square (:func:`square_boxes`) there.
    """
    boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    if not len(boxes):
        return np.zeros((0, 3, 3))
    net.eval()
    head.eval()
    small, small_depth, (sx, sy) = resized_frame(rgb, depth, input_size)
    x, size = padded_input(net, small[None], None if small_depth is None else small_depth[None])
    b = square_boxes(boxes / [sx, sy, sx, sy])
    q = head(net.decoder_features(x), torch.from_numpy(b).float(), torch.zeros(len(b), dtype=torch.int64), torch.as_tensor(np.asarray(labels), dtype=torch.int64), size)
    return quaternion_to_matrix(q.double()).numpy()


@torch.no_grad()
def predict_roi_rotations(head: RotationHead, models: list[ObjectModel], rgb: np.ndarray, K: np.ndarray, masks: list[np.ndarray], uvz: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """``R_roi_obj`` (R, 3, 3) from a ``"roi"`` head: RoIs of the full-resolution frame rgb (H, W, 3) at centres ``uvz`` (R, 3) (px, px, m), masked by ``masks`` (R × (H, W) bool).

    ``models[label - 1]`` is the model of class ``label`` (its RoI camera's side follows its diameter).
    """
    if not len(masks):
        return np.zeros((0, 3, 3))
    head.eval()
    rois = np.stack([head.roi_camera(models[int(c) - 1]).crop(rgb, K, u, v, z, mask=m) for (u, v, z), m, c in zip(np.asarray(uvz, dtype=np.float64), masks, labels)])
    q = head.forward_rois(roi_tensor(rois), torch.as_tensor(np.asarray(labels), dtype=torch.int64))
    return quaternion_to_matrix(q.double()).numpy()


# -- losses ---------------------------------------------------------------------------------------

def loss_points(model: ObjectModel, n: int = LOSS_POINTS) -> np.ndarray:
    """Up to ``n`` of the model's vertices (N, 3) metres, evenly subsampled: the points of the losses.

    Vertices rather than surface samples, so that a shape symmetric as a mesh
    keeps the symmetry as a point set (the ShapeMatch loss is then exactly zero
    at an equivalent rotation) where all its vertices are used.
    """
    v = np.asarray(model.vertices, dtype=np.float64)
    return v if len(v) <= n else v[np.linspace(0, len(v) - 1, n).astype(np.int64)]


def point_matching_loss(R_est: torch.Tensor, R_true: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """PLoss (R,) m²: ½ mean_i ‖R_est x_i − R_true x_i‖² over points (R, N, 3) metres; rotations (R, 3, 3)."""
    d = points @ (R_est - R_true).transpose(-1, -2)
    return 0.5 * (d * d).sum(-1).mean(-1)


def shape_match_loss(R_est: torch.Tensor, R_true: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """ShapeMatch loss (R,) m²: ½ mean_i min_j ‖R_est x_i − R_true x_j‖² over points (R, N, 3) metres."""
    a = points @ R_est.transpose(-1, -2)
    b = points @ R_true.transpose(-1, -2)
    return 0.5 * (torch.cdist(a, b) ** 2).min(-1).values.mean(-1)


def group_matching_loss(R_est: torch.Tensor, R_true: torch.Tensor, points: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
    """min over the symmetry rotations S of PLoss(R_est, R_true S) (R,) m²; group (R, G, 3, 3) in the object frame."""
    R_eq = R_true[:, None] @ group  # (R, G, 3, 3)
    d = points[:, None] @ (R_est[:, None] - R_eq).transpose(-1, -2)  # (R, G, N, 3)
    return 0.5 * (d * d).sum(-1).mean(-1).min(-1).values


#: which loss a RoI gets (see :func:`rotation_loss`)
POINT_MATCHING, SHAPE_MATCH, GROUP_MATCHING = 0, 1, 2


def rotation_loss(q_est: torch.Tensor, R_true: torch.Tensor, points: torch.Tensor, loss_kind: torch.Tensor, group: torch.Tensor | None = None) -> torch.Tensor:
    """Mean over R RoIs of each one's loss: PLoss, ShapeMatch or the symmetry group's PLoss, by ``loss_kind`` (R,) int.

    q_est (R, 4) (x, y, z, w); R_true (R, 3, 3); points (R, N, 3) metres; group
    (R, G, 3, 3) each RoI's symmetry rotations (needed for :data:`GROUP_MATCHING`).
    """
    R_est = quaternion_to_matrix(q_est)
    loss = point_matching_loss(R_est, R_true, points)
    if bool((loss_kind == SHAPE_MATCH).any()):
        loss = torch.where(loss_kind == SHAPE_MATCH, shape_match_loss(R_est, R_true, points), loss)
    if bool((loss_kind == GROUP_MATCHING).any()):
        loss = torch.where(loss_kind == GROUP_MATCHING, group_matching_loss(R_est, R_true, points, group), loss)
    return loss.mean()


def loss_kind(model: ObjectModel, symmetric_loss: str) -> int:
    """The loss of ``model``'s RoIs: PLoss without symmetry; ShapeMatch for axial objects and, with
    ``symmetric_loss="shape_match"`` (PoseCNN's choice), for discrete ones; else the group's PLoss."""
    if symmetric_loss not in ("group", "shape_match"):
        raise ValueError(f"symmetric_loss must be 'group' or 'shape_match', got {symmetric_loss!r}")
    if model.symmetry is Symmetry.NONE:
        return POINT_MATCHING
    if model.symmetry is Symmetry.AXIAL or symmetric_loss == "shape_match":
        return SHAPE_MATCH
    return GROUP_MATCHING


# -- checkpoints ----------------------------------------------------------------------------------

def load_rotation_head(path: str | Path, segmentation: SegmentationNet | None, classes: list[str], expect_meta: dict | None = None) -> tuple[RotationHead, dict]:
    """The trained head in eval mode and its metadata.

    CheckpointError (naming the file) unless it regresses ``classes`` and, for a
    head that pools decoder maps, was trained on exactly ``segmentation``'s.
    """
    ckpt = load_checkpoint(path, KIND, expect_meta=expect_meta)
    if ckpt.meta.get("classes") != list(classes):
        raise CheckpointError(f"checkpoint {path} regresses rotations of {ckpt.meta.get('classes')}, not of {list(classes)}")
    reads_decoder = ckpt.meta.get("net", {}).get("features", "decoder") == "decoder"
    if reads_decoder and ckpt.meta.get("segmentation_weights") != weights_hash(segmentation):
        raise CheckpointError(f"checkpoint {path} was trained on the features of other segmentation weights; train the head again")
    try:
        head = RotationHead(RotationHeadConfig(**ckpt.meta["net"]))
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path} has no usable network settings ({e})") from e
    load_state(head, ckpt, path)
    head.eval()
    return head, {**ckpt.meta, "provenance": ckpt.provenance}
