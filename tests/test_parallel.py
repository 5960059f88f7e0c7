"""Collection over several cells on Ray (collect/parallel.py), with the oracle-backed cells of collect_doubles.py.

What is checked: two workers write the same dataset one process writes for the same
seeds (unique scene ids, one models/, readable by the BOP reader, the same labels
per scene index), and a worker killed for real mid-scene leaves every scene once,
none half-written; the run also resumes a dataset a single process began.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from collect_doubles import OracleCell, oracle_collector, settings, small_world_config

from selfpose.collect.loop import read_run_log
from selfpose.collect.parallel import STAGING, chains, collect_parallel
from selfpose.data.bop import dataset_scenes, dataset_stats, object_names, read_scene_camera, read_scene_gt
from selfpose.objects.catalog import Catalog
from selfpose.world.factory import make_world

pytest.importorskip("ray")

TESTS = Path(__file__).parent
OBJECTS = ["foam_brick", "tomato_soup_can"]


@pytest.fixture()
def ray_path(monkeypatch):
    """Ray's worker processes import collect_doubles from the tests folder."""
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")]))


def _models():
    catalog = Catalog()
    return {n: catalog.get(n) for n in OBJECTS}


def _labels_by_index(root: Path) -> dict[int, list]:
    """Per scene index of the run log: per image, its labels as (obj name, T_base_obj) (the camera's pose times the label)."""
    names = object_names(root)
    out = {}
    for r in read_run_log(root):
        if r.scene_id is None:
            out[r.index] = []
            continue
        scene = root / "train" / f"{r.scene_id:06d}"
        gt, cams = read_scene_gt(scene), read_scene_camera(scene)
        out[r.index] = [[(names[g["obj_id"]], cams[i]["T_world_cam"] @ g["T_cam_obj"]) for g in gt[i]] for i in sorted(gt)]
    return out


def _same_labels(a: dict[int, list], b: dict[int, list], tol_m: float = 5e-4, tol_deg: float = 1.0) -> bool:
    """Per scene index the same images with the same objects, poses within ``tol_m`` and ``tol_deg``.

    Not bit for bit: the simulated arm ends a motion within its controller's tolerance,
    so where it came from moves the camera by up to 0.05 mm, and fusion's refinement
    then ends up to 0.04 mm and 0.19° apart (measured on these scenes); scene 0, the
    first in a new world in both runs, comes out identical.
    """
    if sorted(a) != sorted(b):
        return False
    for i in a:
        if len(a[i]) != len(b[i]):
            return False
        for img_a, img_b in zip(a[i], b[i]):
            if [n for n, _ in img_a] != [n for n, _ in img_b]:
                return False
            for (_, Ta), (_, Tb) in zip(img_a, img_b):
                angle = np.degrees(np.arccos(np.clip((np.trace(Ta[:3, :3].T @ Tb[:3, :3]) - 1) / 2, -1.0, 1.0)))
                if np.linalg.norm(Ta[:3, 3] - Tb[:3, 3]) > tol_m or angle > tol_deg:
                    return False
    return True


def test_scenes_form_chains_that_one_cell_runs_in_order():
    s = settings(4)  # every scene a fresh setup
    assert chains(s, set()) == [[0], [1], [2], [3]]
    from dataclasses import replace

    from selfpose.collect.loop import Curriculum

    s = replace(s, scenes=7, curriculum=Curriculum(single_object_scenes=2, interactions_per_setup=2))
    assert chains(s, set()) == [[0], [1], [2, 3, 4], [5, 6]]
    assert chains(s, {0, 3}) == [[1], [2], [4], [5, 6]]  # after a finished scene, a chain starts again from a fresh setup


def test_two_workers_write_the_dataset_one_process_writes(tmp_path, cache, ray_path):
    one = tmp_path / "one"
    with make_world(small_world_config(), cache_dir=cache) as world:
        oracle_collector(world, settings(4)).run(one, OBJECTS, progress=False)
    two = tmp_path / "two"
    summary = collect_parallel(OracleCell(4, str(cache)), settings(4), two, OBJECTS, _models(), workers=2, progress=False)

    assert summary.scenes == 4 and sorted(r.index for r in read_run_log(two)) == [0, 1, 2, 3]
    ids = [r.scene_id for r in read_run_log(two) if r.scene_id is not None]
    assert sorted(ids) == list(range(len(ids))) == [int(p.name) for p in dataset_scenes(two)]  # unique ids, no gap
    assert len({r.cell["pid"] for r in read_run_log(two)}) == 2  # two cells did the work
    stats = dataset_stats(two)
    assert stats.images == dataset_stats(one).images > 0 and stats.instances_per_object == dataset_stats(one).instances_per_object
    assert sorted(p.name for p in (two / "models").iterdir()) == sorted(p.name for p in (one / "models").iterdir())
    assert not (two / STAGING).exists() and not list((two / "train").glob(".*"))
    labels_one, labels_two = _labels_by_index(one), _labels_by_index(two)
    assert _same_labels(labels_one, labels_two)
    assert not _same_labels(labels_one, {**labels_two, 0: labels_two[1]})  # the comparison can fail


def test_a_worker_killed_mid_scene_leaves_every_scene_once_and_none_half_written(tmp_path, cache, ray_path):
    out, marker = tmp_path / "ds", tmp_path / "killed"
    summary = collect_parallel(OracleCell(4, str(cache), kill_scene=2, marker=str(marker)), settings(4), out, OBJECTS, _models(), workers=2, progress=False)

    assert marker.is_file()  # the worker did die, at scene 2's first frame
    records = read_run_log(out)
    assert sorted(r.index for r in records) == [0, 1, 2, 3] and summary.scenes == 4
    assert next(r for r in records if r.index == 2).cell["pid"] != int(marker.read_text())  # redone by the restarted worker
    scenes = dataset_scenes(out)
    assert len(scenes) == len({r.scene_id for r in records if r.scene_id is not None}) == 4
    for p in scenes:  # every scene whole: its labels, images and record
        gt = read_scene_gt(p)
        assert gt and len(list((p / "rgb").iterdir())) == len(gt) and (p / "collect_record.json").is_file()
    assert not (out / STAGING).exists() and not list((out / "train").glob(".*"))

    with make_world(small_world_config(), cache_dir=cache) as world:  # the same seeds in one process: the same labels
        oracle_collector(world, settings(4)).run(tmp_path / "one", OBJECTS, progress=False)
    assert _same_labels(_labels_by_index(tmp_path / "one"), _labels_by_index(out))


def test_workers_resume_a_dataset_one_process_began(tmp_path, cache, ray_path):
    out = tmp_path / "ds"
    with make_world(small_world_config(), cache_dir=cache) as world:
        oracle_collector(world, settings(2)).run(out, OBJECTS, progress=False)
    summary = collect_parallel(OracleCell(3, str(cache)), settings(3), out, OBJECTS, _models(), workers=2, progress=False)
    records = read_run_log(out)
    assert sorted(r.index for r in records) == [0, 1, 2] and summary.scenes == 3
    assert [r.cell for r in sorted(records, key=lambda r: r.index)][:2] == [{}, {}]  # the first two were not collected again


def test_the_main_job_s_truth_logs_pair_with_a_parallel_round_s_images_in_dataset_order(tmp_path, cache, ray_path):
    """``selfpose run --workers``: each cell records its scenes' truth; once the round is in, both truth logs pair with their datasets' images."""
    from selfpose.evaluate.job import SimulatedRun
    from selfpose.evaluate.labels import label_errors
    from selfpose.pipeline.job import MainJob

    job = MainJob(tmp_path / "run", SimulatedRun.harness(small_world_config), "quick", say=lambda _: None, workers=2)
    cells = job.harness.parallel_cells(0, 1, settings(4), "unused")
    open_cell = OracleCell(4, str(cache), truth=True, slow_scene=0)  # scene 0 is merged after scenes 1 and 2: out of index order
    collect_parallel(open_cell, settings(4), job.round_root(1), OBJECTS, _models(), workers=2, per_frame_out=job.ablation_root(1),
                     on_merged=cells.on_merged, progress=False)
    cells.finish()
    records = read_run_log(job.round_root(1))
    assert [r.index for r in records][:2] != [0, 1] and next(r for r in records if r.index == 0).scene_id != 0  # merged out of order
    catalog = Catalog()
    for root in (job.round_root(1), job.ablation_root(1)):
        errors = label_errors(root, catalog)  # None when the log does not pair up with the images
        assert errors is not None and set(errors) == set(OBJECTS), root
        every = [e for v in errors.values() for e in v]
        assert len(every) == dataset_stats(root).instances and max(every) < 0.002  # each label next to its own frame's truth
