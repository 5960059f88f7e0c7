"""Training profiles: one typed settings tree per scale, ``quick`` (a laptop CPU) and ``paper``."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from selfpose.data.roi_views import RoiAugmentation
from selfpose.data.synthetic import SyntheticConfig
from selfpose.perception.autoencoder import AutoencoderConfig

# Three of the five look different in the world than in their models, in the paper's ways (its Table I):
# potted_meat_can is metal (glare, depth holes), foam_brick textureless (its model shows scan blotches), and
# pudding_box a product update (another label design: colour cannot judge it, only its shape can label it; the
# paper's strongest case). It took cracker_box's place, a box whose world look does not differ.
QUICK_OBJECTS = ("potted_meat_can", "pudding_box", "mustard_bottle", "mug", "foam_brick")


@dataclass(frozen=True)
class SegmentationTraining:
    steps: int = 3600  # 4,600 before the whole loop had to fit 45 min (docs/selfsupervision.md)
    batch_size: int = 8
    lr: float = 2e-3
    width: int = 16
    stages: int = 4
    use_depth: bool = True  # RGB-D input: depth separates objects from the table where colour cannot
    reuse_rotated: bool = False  # each rendered scene also serves, turned by 180°, in the next step (half the rendering)
    half_resolution_loss: bool = False  # losses on the network's half-resolution grid: no upsampling in training
    checkpoint_every: int = 250
    precision: str = "auto"  # selfpose.precision: bfloat16 autocast where the hardware has it
    prefetch: bool = True  # render the next batches in a worker process while a step trains (same batches)
    synthetic: SyntheticConfig = SyntheticConfig()


@dataclass(frozen=True)
class AutoencoderTraining:
    steps: int = 1200  # 2,000 before, as for the segmentation network
    batch_size: int = 32
    lr: float = 1e-3
    net: AutoencoderConfig = AutoencoderConfig(roi_size=64, code_dim=128, width=32, decoder_width=16, kernel=3)  # 3x3: docs/scale.md, eleventh and twelfth sections
    render_depth: float = 0.6  # metres: distance at which training views and codebook views are rendered
    checkpoint_every: int = 250
    precision: str = "auto"
    prefetch: bool = False  # measured no gain here: rendering 64-px views is a small share of a step
    augmentation: RoiAugmentation = RoiAugmentation()  # masked inputs by default (see selfpose.data.roi_views)
    reuse_renders: bool = True  # each rendered view also serves, re-augmented, in the next batch (see RoiViews)


@dataclass(frozen=True)
class CodebookSettings:
    step_deg: float = 10.0


@dataclass(frozen=True)
class FinetuneSettings:
    """Self-supervised fine-tuning (:mod:`selfpose.train.finetune`): continues from the parent's weights."""

    segmentation_steps: int = 500
    autoencoder_steps: int = 300
    real_fraction: float = 0.5  # share of each batch from collected data; the rest synthetic, so that it does not overfit
    segmentation_lr: float = 5e-4
    autoencoder_lr: float = 3e-4
    real_jitter: float = 0.15  # brightness gain range of real RoIs (±)
    min_visible: float = 0.3  # labels less visible than this teach the auto-encoders nothing
    void_margin_px: int = 16  # a pixel without depth this far from anything unexplained above the table is background (data.collected)


@dataclass(frozen=True)
class RotationHeadTraining:
    """PoseCNN's rotation regression head (:mod:`selfpose.train.rotation_head`); the particle filter's networks stay as they are.

    ``features="roi"`` (the default) reads masked full-resolution RoIs and
    learns from rendered ones; ``"decoder"`` pools the segmentation network's
    decoder maps (PoseCNN's design), which did not learn rotation at the quick
    profile's 160 × 120 (docs/posecnn.md).
    """

    features: str = "roi"
    steps: int = 4000
    lr: float = 1e-3
    hidden: int = 256  # MLP width
    norm: bool = True  # batch normalization after the head's convolutions
    loss_points: int = 256  # model points of PLoss / ShapeMatch
    symmetric_loss: str = "group"  # discrete symmetry: "group" (min over its rotations of PLoss) or "shape_match" (PoseCNN's)
    checkpoint_every: int = 250
    finetune_steps: int = 300
    finetune_lr: float = 3e-4
    real_fraction: float = 0.5  # share of each fine-tuning batch from collected images, the rest synthetic
    # "roi": RoIs cut as the auto-encoders' are
    roi_size: int = 64
    render_depth: float = 0.6  # metres: the RoI camera's (as the auto-encoders')
    trunk: tuple[int, ...] = (32, 64, 128, 128)  # channels of the 5 × 5 stride-2 convolutions
    rois_per_class: int = 8  # RoIs of every object per step
    augmentation: RoiAugmentation = RoiAugmentation()
    # "decoder": pooled decoder maps of synthetic scenes
    batch_size: int = 8  # images per step (all their objects are RoIs)
    levels: int = 3  # the finest decoder maps pooled
    pool: int = 7  # RoI align bins per side
    conv: int = 64  # channels of the convolutions on the pooled features (0: none)
    box_jitter: float = 0.1  # std of a training box's shift (share of its side) and of its log-scale
    min_pixels: int = 30  # visible pixels (at the network's input size) for an object to be a training RoI
    scenes: int = 0  # > 0: cycle through the first this many scenes ("decoder") or batches ("roi") (tests); 0: the endless stream


@dataclass(frozen=True)
class Profile:
    """Everything a training run is built from; its fields end up in checkpoint metadata."""

    name: str
    objects: tuple[str, ...]
    segmentation: SegmentationTraining = field(default_factory=SegmentationTraining)
    autoencoder: AutoencoderTraining = field(default_factory=AutoencoderTraining)
    codebook: CodebookSettings = field(default_factory=CodebookSettings)
    rotation_head: bool = False  # also train PoseCNN's rotation regression (the baseline; the particle filter does not use it; on in the paper profile)
    rotation_head_training: RotationHeadTraining = field(default_factory=RotationHeadTraining)
    finetune: FinetuneSettings = field(default_factory=FinetuneSettings)
    seed: int = 0


def quick() -> Profile:
    """A few objects, small images and networks: minutes on 2 CPU cores."""
    return Profile(name="quick", objects=QUICK_OBJECTS)


def paper() -> Profile:
    """The 20 objects and PoseRBPF-like sizes (128-px RoIs, 5° grid); hours on a CPU."""
    from selfpose.objects.ycb import YCB_NAMES

    return Profile(
        name="paper",
        objects=tuple(YCB_NAMES),
        segmentation=SegmentationTraining(
            steps=40_000,
            batch_size=8,
            width=32,
            stages=4,
            checkpoint_every=1000,
            synthetic=replace(SyntheticConfig(), width=320, height=240, objects_per_scene=(1, 8)),
        ),
        autoencoder=AutoencoderTraining(steps=30_000, batch_size=64, net=AutoencoderConfig(roi_size=128, code_dim=128, width=32), checkpoint_every=1000),
        codebook=CodebookSettings(step_deg=5.0),
        rotation_head=True,  # the paper's pose figure compares with PoseCNN
        rotation_head_training=RotationHeadTraining(steps=20_000, roi_size=128, trunk=(32, 64, 128, 128, 256), checkpoint_every=1000),
    )


PROFILES = {"quick": quick, "paper": paper}


def get_profile(name: str) -> Profile:
    if name not in PROFILES:
        raise ValueError(f"unknown profile {name!r}; choose one of {', '.join(PROFILES)}")
    return PROFILES[name]()
