"""Object detection on camera frames: resize to the network's input, segment, vote, scale back."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import cv2
import numpy as np

from selfpose.perception.hough import Detection
from selfpose.perception.segmentation import SegmentationNet, detect, first_argmax, predict


@dataclass
class FrameSegmentation:
    """Network output on one frame, at the frame's resolution.

    labels (H, W) int class per pixel (0 background); detections with centres,
    boxes and masks in frame pixels.
    """

    labels: np.ndarray
    detections: list[Detection]


def full_resolution_labels(probs: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Class map (H, W) at ``size`` (W, H) from class probabilities (h, w, C+1) at the network's resolution.

    The probabilities are upsampled bilinearly before the argmax, so object
    boundaries are smooth at full resolution instead of blocks of the network's pixels.
    """
    planes = np.ascontiguousarray(np.moveaxis(np.asarray(probs, dtype=np.float32).reshape(*probs.shape[:2], -1), -1, 0))
    # class by class, each plane upsampled alone (the same bilinear values as all at once) as first_argmax takes it
    return first_argmax(cv2.resize(plane, size, interpolation=cv2.INTER_LINEAR) for plane in planes)


class ObjectDetector:
    """Runs a :class:`SegmentationNet` on frames of any size.

    The frame is resized (area averaging) to ``input_size`` (W, H), the size the
    network was trained at; Hough voting runs there; centres, boxes and masks are
    mapped back to the frame's pixels, labels and masks through bilinearly
    upsampled class probabilities (:func:`full_resolution_labels`).
    """

    def __init__(self, net: SegmentationNet, classes: list[str], input_size: tuple[int, int], **voting):
        self.net = net
        self.classes = list(classes)
        self.input_size = (int(input_size[0]), int(input_size[1]))
        self.voting = {"min_votes": 10, **voting}

    def __call__(self, rgb: np.ndarray, depth: np.ndarray | None = None, seeds: Mapping[int, tuple[float, float]] | None = None) -> FrameSegmentation:
        """Segment and detect in ``rgb`` (H, W, 3) uint8 (and ``depth`` (H, W) metres for RGB-D networks).

        ``seeds``: per class label, where its centre is expected in the frame's pixels (u, v), e.g. a
        tracked pose's projected origin: the voting takes it for the class's peak where the class's
        pixels point at it (:func:`~selfpose.perception.hough.hough_voting`).
        """
        h, w = rgb.shape[:2]
        iw, ih = self.input_size
        same = (w, h) == (iw, ih)
        small = rgb if same else cv2.resize(rgb, (iw, ih), interpolation=cv2.INTER_AREA)
        small_depth = None
        if depth is not None and self.net.cfg.use_depth:
            small_depth = depth if same else cv2.resize(depth.astype(np.float32), (iw, ih), interpolation=cv2.INTER_NEAREST)
        pred = predict(self.net, small, small_depth)
        sx, sy = w / iw, h / ih
        # pixel centres: u_small = (u_full + 0.5) / s − 0.5
        small_seeds = {c: ((u + 0.5) / sx - 0.5, (v + 0.5) / sy - 0.5) for c, (u, v) in (seeds or {}).items()}
        dets = detect(pred, num_classes=len(self.classes), seeds=small_seeds or None, **self.voting)
        if same:
            return FrameSegmentation(labels=pred["labels"], detections=dets)
        labels = full_resolution_labels(pred["probs"], (w, h))
        grow = np.ones((2 * int(np.ceil(max(sx, sy))) + 1,) * 2, np.uint8)
        scaled = []
        for d in dets:
            # The instance's pixels at full resolution: its class in the smooth label map, within
            # its (blocky, slightly grown) low-resolution mask, which separates touching instances.
            near = cv2.dilate(cv2.resize(d.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST), grow) > 0
            mask = near & (labels == d.label)
            # Pixel centres: u_full = (u_small + 0.5) · s − 0.5.
            cu = (d.center[0] + 0.5) * sx - 0.5
            cv_ = (d.center[1] + 0.5) * sy - 0.5
            box = (int(d.box[0] * sx), int(d.box[1] * sy), int((d.box[2] + 1) * sx) - 1, int((d.box[3] + 1) * sy) - 1)
            scaled.append(replace(d, center=(cu, cv_), box=box, mask=mask))
        return FrameSegmentation(labels=labels, detections=scaled)

    def name_of(self, label: int) -> str:
        return self.classes[label - 1]
