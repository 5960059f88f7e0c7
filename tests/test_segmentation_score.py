"""Segmentation F1 and the paired bootstrap interval of an F1 gain over images."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.evaluate.perception import SegmentationScore, f1_difference


def _images(rng, n: int, error: float) -> list[tuple[np.ndarray, np.ndarray]]:
    """n pairs of (predicted, truth) 20 × 20 class maps of two objects, ``error`` of the object pixels mislabelled background."""
    out = []
    for _ in range(n):
        truth = np.zeros((20, 20), np.int64)
        truth[2:10, 2:10], truth[11:18, 11:18] = 1, 2
        pred = truth.copy()
        pred[(truth > 0) & (rng.random(truth.shape) < error)] = 0
        out.append((pred, truth))
    return out


def _score(images) -> SegmentationScore:
    s = SegmentationScore(["a", "b"])
    for pred, truth in images:
        s.add(pred, truth)
    return s


def test_the_same_network_gains_nothing_and_its_interval_is_zero():
    s = _score(_images(np.random.default_rng(0), 12, 0.2))
    d = f1_difference(s, s)
    assert d["a"] == (0.0, 0.0, 0.0) and d["mean"] == (0.0, 0.0, 0.0)
    assert len(s.per_image) == 12 and np.array_equal(sum(s.per_image)[0], s.tp)


def test_a_clear_gain_has_an_interval_above_zero_and_a_noisy_one_holds_zero():
    rng = np.random.default_rng(1)
    worse = _score(_images(rng, 48, 0.3))
    better = _score(_images(rng, 48, 0.05))
    d = f1_difference(worse, better)
    point, lo, hi = d["mean"]
    assert point == pytest.approx(better.mean_f1() - worse.mean_f1())
    assert 0 < lo <= point <= hi
    # two draws of the same noise level: the interval holds 0
    a, b = _score(_images(rng, 8, 0.3)), _score(_images(rng, 8, 0.3))
    _, lo, hi = f1_difference(a, b)["mean"]
    assert lo < 0 < hi


def test_scores_of_different_images_are_refused():
    rng = np.random.default_rng(2)
    with pytest.raises(ValueError, match="same images"):
        f1_difference(_score(_images(rng, 3, 0.1)), _score(_images(rng, 4, 0.1)))


def test_views_of_one_scene_are_resampled_together():
    """12 scenes of 4 identical views: the interval resamples the 12 scenes (it equals the 12 views' own, F1 pooling the counts),
    where counting the 48 images as independent draws would narrow it."""
    rng = np.random.default_rng(3)
    worse, better = _images(rng, 12, 0.3), _images(rng, 12, 0.2)

    def scenes(images, views):
        s = SegmentationScore(["a", "b"])
        for k, (pred, truth) in enumerate(images):
            for _ in range(views):
                s.add(pred, truth, group=k)
        return s

    grouped = f1_difference(scenes(worse, 4), scenes(better, 4))["mean"]
    assert grouped == pytest.approx(f1_difference(scenes(worse, 1), scenes(better, 1))["mean"])
    flat = f1_difference(_score([x for x in worse for _ in range(4)]), _score([x for x in better for _ in range(4)]))["mean"]
    assert flat[0] == pytest.approx(grouped[0])
    assert flat[2] - flat[1] < 0.7 * (grouped[2] - grouped[1])
    assert scenes(worse, 4).scenes == 12 and _score(worse).scenes is None
