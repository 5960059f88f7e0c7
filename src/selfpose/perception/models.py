"""The runtime bundle of perception networks, loaded from explicit checkpoint files.

Pose initialization and tracking take a :class:`PerceptionModels`: the
segmentation network of a set of objects, one auto-encoder and one codebook per
object, and the RoI camera each auto-encoder was trained with. Everything is
read from checkpoint files named by the caller (what training wrote, or a
fine-tuned network); the settings the networks were trained with come from the
checkpoints' metadata, never from a profile, so this module knows nothing of
training. ``selfpose.train.perception.load_perception`` finds a profile's files.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder, AutoencoderConfig
from selfpose.perception.checkpoint import CheckpointError, load_checkpoint, load_state
from selfpose.perception.codebook import Codebook, cached_codebook
from selfpose.perception.roi import RoiCamera
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig

SEGMENTATION_KIND = "segmentation"
AUTOENCODER_KIND = "autoencoder"


@dataclass
class PerceptionModels:
    """The trained networks one pose estimator uses.

    ``classes`` are the segmentation network's object names (label i + 1 is
    ``classes[i]``); ``image_size`` (W, H) is the size it was trained at.
    ``provenance`` holds each checkpoint's record of where it came from
    (keys ``"segmentation"`` and the object names).
    """

    classes: list[str]
    models: dict[str, ObjectModel]
    segmentation: SegmentationNet
    autoencoders: dict[str, Autoencoder]
    codebooks: dict[str, Codebook]
    image_size: tuple[int, int]
    render_depth: float
    masked_rois: bool = True  # the auto-encoders take RoIs masked by the object's segmentation
    provenance: dict[str, dict[str, Any]] = field(default_factory=dict)

    #: the label of an object that has an auto-encoder but no segmentation class: no pixel carries it
    UNSEGMENTED = -1

    def label(self, name: str) -> int:
        """Segmentation label (≥ 1) of object ``name``, :attr:`UNSEGMENTED` for an object with an auto-encoder only.

        ValueError for an object these networks do not know at all.
        """
        if name in self.classes:
            return self.classes.index(name) + 1
        if name in self.autoencoders and name in self.codebooks and name in self.models:
            return self.UNSEGMENTED  # found by global initialization only
        raise ValueError(f"unknown object {name!r}: these networks know {', '.join(self.objects)}")

    @property
    def objects(self) -> list[str]:
        """Every object these networks can estimate: the segmented classes first, then those known by auto-encoder only."""
        return [*self.classes, *self.unsegmented]

    @property
    def unsegmented(self) -> list[str]:
        """Objects with an auto-encoder and codebook but no segmentation class (found from depth; see PoseInitializer)."""
        return [n for n in self.autoencoders if n not in self.classes and n in self.codebooks and n in self.models]

    def with_objects(self, models: dict[str, ObjectModel], autoencoders: dict[str, Autoencoder], codebooks: dict[str, Codebook]) -> PerceptionModels:
        """These networks plus objects the segmentation was not trained on (auto-encoder and codebook each)."""
        return replace(self, models={**self.models, **models}, autoencoders={**self.autoencoders, **autoencoders}, codebooks={**self.codebooks, **codebooks})

    def roi_camera(self, name: str) -> RoiCamera:
        """The RoI camera of ``name``'s auto-encoder and codebook."""
        return RoiCamera.for_object(self.models[name].diameter, self.autoencoders[name].cfg.roi_size, self.render_depth)


def load_segmentation(path: str | Path, expect_meta: dict | None = None) -> tuple[SegmentationNet, dict]:
    """The trained network in eval mode and its metadata; CheckpointError names the file on any mismatch."""
    ckpt = load_checkpoint(path, SEGMENTATION_KIND, expect_meta=expect_meta)
    try:
        net = SegmentationNet(SegmentationNetConfig(**ckpt.meta["net"]))
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {path} has no usable network settings ({e})") from e
    load_state(net, ckpt, path)
    net.eval()
    return net, {**ckpt.meta, "provenance": ckpt.provenance}


def load_autoencoder(path: str | Path, expect_meta: dict | None = None) -> tuple[Autoencoder, dict]:
    """The trained auto-encoder in eval mode and its metadata; CheckpointError names the file on mismatch."""
    ckpt = load_checkpoint(path, AUTOENCODER_KIND, expect_meta=expect_meta)
    try:
        net = Autoencoder(AutoencoderConfig(**ckpt.meta["net"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} has no usable network settings ({e})") from e
    load_state(net, ckpt, path)
    net.eval()
    return net, {**ckpt.meta, "provenance": ckpt.provenance}


def autoencoder_codebook(model: ObjectModel, path: str | Path, step_deg: float, *, cache_dir=None, renderer=None, progress: bool = False):
    """The codebook of the auto-encoder checkpoint ``path`` (built once, then cached as :func:`load_models` finds it)."""
    net, meta = load_autoencoder(path)
    return cached_codebook(model, net, RotationGrid(step_deg), float(meta["render_depth"]), cache_dir=cache_dir, renderer=renderer, progress=progress)


def load_models(
    segmentation: str | Path,
    autoencoders: Mapping[str, str | Path],
    models: Mapping[str, ObjectModel],
    *,
    codebook_step_deg: float,
    expect_segmentation: dict | None = None,
    expect_autoencoders: Mapping[str, dict] | None = None,
    cache_dir=None,
    renderer=None,
    progress: bool = False,
) -> PerceptionModels:
    """Load a segmentation checkpoint and one auto-encoder checkpoint per object; build missing codebooks.

    ``models`` maps object names to their catalog models; each checkpoint must
    have been trained on exactly that model (its content hash), else
    CheckpointError. ``expect_*`` are optional metadata a caller requires.
    Objects in ``autoencoders`` the segmentation has no class for are loaded too:
    these networks know them by auto-encoder only (:attr:`PerceptionModels.unsegmented`).
    """
    seg, seg_meta = load_segmentation(segmentation, expect_meta=expect_segmentation)
    classes = list(seg_meta.get("classes", []))
    for name, want in zip(classes, seg_meta.get("model_hashes", [])):
        if name in models and models[name].content_hash != want:
            raise CheckpointError(f"checkpoint {segmentation} was trained on another version of {name}; retrain it")
    missing = [n for n in classes if n not in autoencoders or n not in models]
    if missing:
        raise CheckpointError(f"no auto-encoder or model given for {', '.join(missing)} (segmentation {segmentation})")
    unsegmented = [n for n in autoencoders if n not in classes]  # known by auto-encoder only: found from depth, not by class
    missing = [n for n in unsegmented if n not in models]
    if missing:
        raise CheckpointError(f"no object model given for {', '.join(missing)} (auto-encoders {', '.join(str(autoencoders[n]) for n in missing)})")
    try:
        syn = seg_meta["training"]["synthetic"]
        image_size = (int(syn["width"]), int(syn["height"]))
    except (KeyError, TypeError) as e:
        raise CheckpointError(f"checkpoint {segmentation} does not record its training image size ({e})") from e
    grid = RotationGrid(codebook_step_deg)
    aes, books, provenance = {}, {}, {"segmentation": seg_meta["provenance"]}
    depths, masked = set(), set()
    for name in [*classes, *unsegmented]:
        model, path = models[name], autoencoders[name]
        net, meta = load_autoencoder(path, expect_meta=(expect_autoencoders or {}).get(name))
        if meta.get("model_hash") != model.content_hash:
            raise CheckpointError(f"checkpoint {path} was not trained on this version of {name}; retrain it")
        depths.add(float(meta["render_depth"]))
        masked.add(bool(meta.get("training", {}).get("augmentation", {}).get("masked", True)))
        aes[name], provenance[name] = net, meta["provenance"]
        books[name] = cached_codebook(model, net, grid, float(meta["render_depth"]), cache_dir=cache_dir, renderer=renderer, progress=progress)
    if len(depths) > 1 or len(masked) > 1:
        raise CheckpointError("the auto-encoders were trained with different render depths or RoI masking; use one set")
    return PerceptionModels(
        classes=classes,
        models={n: models[n] for n in [*classes, *unsegmented]},
        segmentation=seg,
        autoencoders=aes,
        codebooks=books,
        image_size=image_size,
        render_depth=depths.pop(),
        masked_rois=masked.pop(),
        provenance=provenance,
    )
