"""Batches made ahead in a worker process are exactly the batches made in process; failures surface."""

from __future__ import annotations

from functools import partial

import numpy as np
import pytest
import torch
import trimesh

from selfpose.data.backgrounds import random_texture
from selfpose.data.synthetic import SyntheticConfig, textured_model
from selfpose.perception.autoencoder import AutoencoderConfig
from selfpose.train.autoencoder import roi_batches
from selfpose.train.prefetch import Prefetcher, PrefetchError, to_numpy, to_torch
from selfpose.train.profiles import AutoencoderTraining, SegmentationTraining
from selfpose.train.segmentation import scene_batches

TINY_SCENES = SyntheticConfig(width=64, height=48, objects_per_scene=(1, 2), distractors_per_scene=(0, 1), pool_size=4)


@pytest.fixture(scope="module")
def boxes():
    rng = np.random.default_rng(5)
    return [textured_model(f"box{i}", trimesh.creation.box(extents=s), random_texture(rng, 64)) for i, s in enumerate([(0.08, 0.05, 0.12), (0.06, 0.06, 0.06)])]


def _same(a, b) -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif isinstance(a, (tuple, list)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    else:
        assert type(a) is type(b)
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_tensors_and_arrays_keep_their_kind_in_transit():
    batch = {"x": torch.arange(6).view(2, 3), "y": (np.ones(3, np.uint8), torch.zeros(2))}
    back = to_torch(to_numpy(batch))
    _same(back, batch)


@pytest.mark.parametrize("reuse", [False, True])
def test_prefetched_scene_batches_equal_in_process_ones_also_after_a_jump(boxes, reuse):
    from selfpose.render.renderer import Renderer

    cfg = SegmentationTraining(batch_size=2, use_depth=True, reuse_rotated=reuse, synthetic=TINY_SCENES)
    with Renderer() as renderer:
        direct = scene_batches(boxes, cfg, 3, renderer)
        expected = {i: direct(i) for i in range(4)}
    with Prefetcher(partial(scene_batches, boxes, cfg, 3), start=1) as ahead:
        for i in (1, 2, 3):
            _same(ahead(i), expected[i])
        _same(ahead(0), expected[0])  # out of order: the worker restarts there


def test_prefetched_autoencoder_batches_equal_in_process_ones(boxes):
    from selfpose.render.renderer import Renderer

    cfg = AutoencoderTraining(batch_size=4, net=AutoencoderConfig(roi_size=32, code_dim=16, width=8))
    with Renderer() as renderer:
        direct = roi_batches(boxes[0], cfg, 1, renderer)
        expected = [direct(i) for i in range(3)]
    with Prefetcher(partial(roi_batches, boxes[0], cfg, 1)) as ahead:
        for i in range(3):
            _same(ahead(i), expected[i])


def failing_source(renderer):
    def batch(i: int):
        if i == 2:
            raise ValueError("scene 2 has no objects")
        return {"i": torch.tensor([i])}

    return batch


def test_a_failing_worker_raises_with_its_traceback():
    with Prefetcher(failing_source) as ahead:
        assert int(ahead(0)["i"]) == 0 and int(ahead(1)["i"]) == 1
        with pytest.raises(PrefetchError, match="scene 2 has no objects"):
            ahead(2)


def test_after_a_failure_the_prefetcher_starts_again_where_it_is_asked():
    with Prefetcher(failing_source, start=2) as ahead:
        with pytest.raises(PrefetchError):
            ahead(2)
        assert int(ahead(3)["i"]) == 3
