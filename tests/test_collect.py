"""The collection loop's mechanics with oracle-backed stand-ins for the networks (see collect_doubles.py).

What is checked: the curriculum's scenes, frames saved with the labels they were
given, human interventions when initialization keeps failing, the run log, and
resuming after a real process was killed mid-scene.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from collect_doubles import SMALL_POLICY, oracle_collector, settings, small_world_config

from selfpose.collect.loop import RUN_LOG, CollectError, Curriculum, read_run_log
from selfpose.data.bop import dataset_scenes, dataset_stats, object_names, read_mask, read_scene_camera, read_scene_gt, read_scene_gt_info
from selfpose.world.factory import make_world

TESTS = Path(__file__).parent


@pytest.fixture(scope="module")
def world(cache):
    with make_world(small_world_config(), cache_dir=cache) as w:
        yield w


def test_the_curriculum_starts_with_single_objects_then_clutter():
    c = Curriculum(interactions_per_setup=2)
    objs = ["a", "b", "c"]
    plans = [c.plan(objs, i, seed=0) for i in range(7)]
    assert plans[:3] == [(["a"], True), (["b"], True), (["c"], True)]
    assert [p[0] for p in plans[3:]] == [objs] * 4
    assert [p[1] for p in plans[3:]] == [True, False, False, True]  # a fresh setup, two interactions, a fresh setup
    assert Curriculum(single_object_scenes=0, clutter_objects=2).plan(objs, 0, 0)[0] in (["a", "b"], ["a", "c"], ["b", "c"])


def test_clutter_puts_out_the_objects_with_the_fewest_labels():
    objs = ["a", "b", "c", "d"]
    c = Curriculum(single_object_scenes=4, clutter_objects=2, interactions_per_setup=0)
    assert c.plan(objs, 4, seed=0, labels={"a": 30, "b": 5, "c": 28, "d": 12}) == (["b", "d"], True)
    assert c.plan(objs, 5, seed=0, labels={"a": 30, "b": 40, "c": 28, "d": 12}) == (["c", "d"], True)
    assert c.plan(objs, 4, seed=0, labels={"a": 30, "c": 28}) == (["b", "d"], True)  # none yet counts as fewest
    ties = {tuple(c.plan(objs, 4, seed=s, labels={})[0]) for s in range(12)}
    assert len(ties) > 1  # equal counts are drawn at random
    assert all(len(set(t)) == 2 for t in ties)
    with pytest.raises(ValueError, match="clutter_choice"):
        Curriculum(clutter_choice="most")


def test_a_focused_curriculum_puts_its_object_in_every_scene():
    """`selfpose learn`: the new object alone first, then in every clutter setup beside the known ones with the fewest labels."""
    objs = ["a", "b", "c", "new"]
    c = Curriculum(single_object_scenes=2, clutter_objects=3, interactions_per_setup=1, focus="new")
    assert [c.plan(objs, i, seed=0) for i in range(2)] == [(["new"], True), (["new"], True)]
    assert c.plan(objs, 2, seed=0, labels={"a": 9, "b": 1, "c": 4, "new": 0}) == (["b", "c", "new"], True)
    assert all("new" in c.plan(objs, i, seed=s)[0] and len(c.plan(objs, i, seed=s)[0]) == 3 for i in range(2, 8) for s in range(3))
    assert Curriculum(single_object_scenes=0, clutter_objects=1, focus="new").plan(objs, 0, 0)[0] == ["new"]
    with pytest.raises(ValueError, match="focus"):
        Curriculum(focus="other").plan(objs, 0, 0)


def test_a_run_saves_every_verified_frame_with_its_labels(world, tmp_path):
    seen = []
    collector = oracle_collector(world, settings(2), on_frame=lambda f, tracked, saved: seen.append((f, saved)))
    summary = collector.run(tmp_path / "ds", ["foam_brick", "tomato_soup_can"], progress=False)
    views = len(SMALL_POLICY.sweep(world.workspace.centre))
    records = read_run_log(tmp_path / "ds")
    assert summary.scenes == 2 and summary.frames == sum(views - r.skipped_views for r in records) > 0
    assert summary.images == summary.frames and all(saved for _, saved in seen)
    assert summary.instances == {"foam_brick": summary.images, "tomato_soup_can": summary.images // 2}
    scenes = dataset_scenes(tmp_path / "ds")
    assert [p.name for p in scenes] == ["000000", "000001"]
    # the labels and camera poses are the ones the loop was given, and the masks are drawn from them
    cams = read_scene_camera(scenes[1])
    gt, info = read_scene_gt(scenes[1]), read_scene_gt_info(scenes[1])
    assert len(gt) == views - records[1].skipped_views and all(len(v) == 2 for v in gt.values())
    frame = seen[-1][0]
    last = max(gt)
    # the stored camera is forward kinematics as fusion corrected it (the labels' camera); in this noiseless world, within 1 mm
    assert np.allclose(cams[last]["T_world_cam"], frame.T_base_cam, atol=1e-3)
    assert all(0 < rec["visib_fract"] <= 1 and rec["px_count_visib"] > 20 for rec in info[last])
    assert read_mask(scenes[1], last, 0).sum() >= read_mask(scenes[1], last, 0, visible=True).sum() > 0
    assert [sorted(r.objects) for r in records] == [["foam_brick"], ["foam_brick", "tomato_soup_can"]]
    assert records[0].initialization["foam_brick"]["accepted"] and records[0].scene_id == 0


@pytest.mark.parametrize("labels", ["fused", "per_frame"])
def test_frames_the_single_frame_gate_failed_receive_fused_labels_whose_masks_match_the_visibility(world, tmp_path, labels):
    """The brick's tracked pose fails the gate 5 cm off on every other frame: fusion labels it there all the same, per-frame labels lose those frames."""
    from dataclasses import replace

    seen = []
    collector = oracle_collector(world, replace(settings(1), labels=labels), track_fail=("foam_brick",),
                                 on_frame=lambda f, tracked, saved: seen.append((world.oracle.truth(f), tracked, saved)))
    summary = collector.run(tmp_path / "ds", ["foam_brick"], progress=False)
    failed = [not t.poses["foam_brick"].accepted for _, t, _ in seen]
    assert any(failed) and not all(failed)
    if labels == "per_frame":
        assert summary.images == failed.count(False)
        return
    # the ablation beside it: the same frames labelled as the loop before fusion did
    ablation = oracle_collector(world, replace(settings(1), labels=labels), track_fail=("foam_brick",))
    ablation.run(tmp_path / "fused", ["foam_brick"], progress=False, per_frame_out=tmp_path / "per_frame")
    assert dataset_stats(tmp_path / "per_frame").images == failed.count(False) and dataset_stats(tmp_path / "fused").images == len(seen)
    assert summary.images == len(seen) == summary.instances["foam_brick"]
    (scene,) = dataset_scenes(tmp_path / "ds")
    gt = read_scene_gt(scene)
    for image_id, (truth, _, _) in zip(sorted(gt), seen):
        (label,) = gt[image_id]
        (inst,) = truth.names
        true, saved = truth.mask(inst), read_mask(scene, image_id, 0, visible=True)
        assert (saved & true).sum() / (saved | true).sum() > 0.8, (image_id, failed[image_id])
        assert np.linalg.norm(label["T_cam_obj"][:3, 3] - truth.T_cam_obj[inst][:3, 3]) < 0.005


def test_an_object_colour_never_passes_is_labelled_only_through_fusion_by_depth_and_silhouette(world, tmp_path):
    """The can's look differs from its model (every verdict shape-only): no human intervention, fusion labels it, per-frame labels never do."""
    from dataclasses import replace

    seen = []
    collector = oracle_collector(world, replace(settings(2), curriculum=Curriculum(single_object_scenes=0, interactions_per_setup=0)),
                                 shape_only=("tomato_soup_can",), on_frame=lambda f, tracked, saved: saved and seen.append(world.oracle.truth(f)))
    summary = collector.run(tmp_path / "ds", ["foam_brick", "tomato_soup_can"], progress=False, per_frame_out=tmp_path / "per_frame")
    records = read_run_log(tmp_path / "ds")
    assert summary.interventions == 0 and all(not r.initialization["tomato_soup_can"]["accepted"] and r.initialization["tomato_soup_can"]["shape"] for r in records)
    visible = [r for r in records if r.fusion["tomato_soup_can"]["seen"]]  # in one scene the brick hides the can from every view
    assert visible and all(r.fusion["tomato_soup_can"]["fused"] and r.fusion["tomato_soup_can"]["shape_only"] for r in visible)
    assert all(r.instances["tomato_soup_can"] == r.fusion["tomato_soup_can"]["labelled"] >= 0.8 * r.saved_images for r in visible)
    assert all(r.fusion["foam_brick"]["fused"] and not r.fusion["foam_brick"]["shape_only"] for r in records)
    assert all(r.fusion["foam_brick"]["coverage"] >= 0.85 for r in records)  # the run log says how well it covered what stands there
    assert dataset_stats(tmp_path / "per_frame").instances == 0  # no frame where every object's own pose passed
    scene = dataset_scenes(tmp_path / "ds")[0]
    gt, names = read_scene_gt(scene), object_names(tmp_path / "ds")
    for image_id, truth in zip(sorted(gt), seen):
        for k, label in enumerate(gt[image_id]):
            if names[label["obj_id"]] != "tomato_soup_can":
                continue
            inst = next(i for i, n in truth.names.items() if n == "tomato_soup_can")
            assert np.linalg.norm(label["T_cam_obj"][:3, 3] - truth.T_cam_obj[inst][:3, 3]) < 0.005
            saved, true = read_mask(scene, image_id, k, visible=True), truth.mask(inst)
            assert (saved & true).sum() / (saved | true).sum() > 0.8
    # the same views, with fusion's silhouette check asking more than the can shows: refused, and the run log says why
    strict = oracle_collector(world, replace(settings(2), curriculum=Curriculum(single_object_scenes=0, interactions_per_setup=0),
                                             fusion=replace(settings(2).fusion, silhouette_min_iou=1.01)), shape_only=("tomato_soup_can",))
    strict.run(tmp_path / "strict", ["foam_brick", "tomato_soup_can"], progress=False)
    record = read_run_log(tmp_path / "strict")[visible[0].index]
    assert record.fusion["tomato_soup_can"]["seen"] and not record.fusion["tomato_soup_can"]["fused"]
    assert "silhouette" in record.fusion["tomato_soup_can"]["reason"] and "tomato_soup_can" not in record.instances


def _run_killed_at(pause: str, out, tmp_path, scenes: int = 2) -> None:
    """Start a collection in a subprocess, wait until it pauses at ``pause`` ("sweep": scene 1's first frame;
    "interaction": after scene 0's last frame), and SIGKILL it there."""
    marker = tmp_path / f"paused-{pause}"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    proc = subprocess.Popen([sys.executable, str(TESTS / "collect_doubles.py"), str(out), str(scenes), pause, str(marker)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None and not marker.exists():
        time.sleep(0.05)
    assert proc.poll() is None and marker.exists(), proc.stdout.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_a_run_killed_mid_sweep_writes_nothing_of_that_scene_and_resumes_it(world, tmp_path, cache):
    out = tmp_path / "ds"
    _run_killed_at("sweep", out, tmp_path)
    split = out / "train"
    assert sorted(p.name for p in split.iterdir()) == ["000000"]  # scene 1 was buffered, not written: no folder, not even a partial one
    assert [r.index for r in read_run_log(out)] == [0]
    summary = oracle_collector(world, settings(2)).run(out, ["foam_brick", "tomato_soup_can"], progress=False)
    assert [p.name for p in dataset_scenes(out)] == ["000000", "000001"]
    assert [r.index for r in read_run_log(out)] == [0, 1] and summary.scenes == 2


def test_a_run_killed_between_a_scene_s_last_frame_and_its_interaction_does_not_collect_it_again(world, tmp_path, cache):
    out = tmp_path / "ds"
    _run_killed_at("interaction", out, tmp_path)
    split = out / "train"
    assert sorted(p.name for p in split.iterdir()) == ["000000"] and not read_run_log(out)  # final folder, no log line yet
    summary = oracle_collector(world, settings(2)).run(out, ["foam_brick", "tomato_soup_can"], progress=False)
    records = read_run_log(out)
    assert [r.index for r in records] == [0, 1] and [r.scene_id for r in records] == [0, 1]  # scene 0's record came from its folder
    assert [p.name for p in dataset_scenes(out)] == ["000000", "000001"] and summary.scenes == 2
    assert records[0].interaction is None and records[0].saved_images == dataset_stats(out).images - records[1].saved_images


def test_failing_initialization_calls_for_a_human_and_saves_nothing(world, tmp_path):
    collector = oracle_collector(world, settings(1), fail=("foam_brick",))
    summary = collector.run(tmp_path / "ds", ["foam_brick"], progress=False)
    rec = read_run_log(tmp_path / "ds")[0]
    assert rec.interventions == collector.settings.max_interventions == summary.interventions
    assert rec.saved_images == 0 and rec.scene_id is None and "told to fail" in rec.error
    assert dataset_scenes(tmp_path / "ds") == []
    # a rearrangement that helps: the second try succeeds
    collector = oracle_collector(world, settings(1), fail=("foam_brick",), fail_times=1)
    collector.run(tmp_path / "ds2", ["foam_brick"], progress=False)
    rec = read_run_log(tmp_path / "ds2")[0]
    assert rec.interventions == 1 and rec.saved_images > 0


def test_a_scene_whose_start_found_nothing_is_swept_and_labelled_from_its_way_points(world, tmp_path):
    # the standard view fails three times (the first try and both interventions); the sweep's re-initialization finds it
    collector = oracle_collector(world, settings(1), fail=("foam_brick",), fail_times=1 + settings(1).max_interventions)
    collector.run(tmp_path / "ds", ["foam_brick"], progress=False)
    rec = read_run_log(tmp_path / "ds")[0]
    assert rec.interventions == collector.settings.max_interventions and "told to fail" in rec.error
    assert rec.saved_images > 0 and rec.instances["foam_brick"] == rec.saved_images


def test_one_object_to_start_from_is_enough_the_others_are_found_from_the_way_points(world, tmp_path):
    clutter = replace(settings(1), curriculum=Curriculum(single_object_scenes=0, clutter_objects=None, interactions_per_setup=0))
    collector = oracle_collector(world, clutter, fail=("foam_brick",), fail_times=1)
    collector.run(tmp_path / "ds", ["foam_brick", "tomato_soup_can"], progress=False)
    rec = read_run_log(tmp_path / "ds")[0]
    assert rec.interventions == 0 and not rec.initialization["foam_brick"]["accepted"] and rec.initialization["tomato_soup_can"]["accepted"]
    assert rec.instances["foam_brick"] > 0  # the one that failed at the start


def test_the_command_refuses_an_unknown_clutter_choice_in_one_line_writing_nothing(tmp_path, monkeypatch, capsys):
    from selfpose.cli import app
    from selfpose.cli.common import run_guarded

    monkeypatch.setattr(sys, "argv", ["selfpose", "collect", "--out", str(tmp_path / "ds"), "--clutter-choice", "most"])
    with pytest.raises(SystemExit) as e:
        run_guarded(app)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip() and not line.startswith("pybullet")]
    assert e.value.code != 0 and len(err) == 1 and "clutter_choice" in err[0]
    assert not (tmp_path / "ds").exists()


def test_bad_settings_are_one_line_errors(world, tmp_path):
    with pytest.raises(CollectError, match="do not know"):
        oracle_collector(world, settings(1)).run(tmp_path / "x", ["power_drill"], progress=False)
    with pytest.raises(ValueError, match="scenes"):
        settings(0)
    assert not (tmp_path / "x" / RUN_LOG).exists()


def test_a_killed_run_resumes_into_a_valid_dataset(world, tmp_path, cache):
    out = tmp_path / "ds"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS), os.environ.get("PYTHONPATH", "")])}
    marker = tmp_path / "writing"
    proc = subprocess.Popen([sys.executable, str(TESTS / "collect_doubles.py"), str(out), "3", "writing", str(marker)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    split = out / "train"
    deadline = time.monotonic() + 240
    # the run holds while scene 1 is being written (scene 0 finished): kill it there without warning
    while time.monotonic() < deadline and proc.poll() is None and not marker.exists():
        time.sleep(0.05)
    assert proc.poll() is None and marker.exists(), proc.stdout.read().decode()[-2000:]
    assert (split / "000000").is_dir() and any(p.name.endswith(".partial") for p in split.iterdir())
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert (split / "000000").is_dir() and not (split / "000001").is_dir()
    finished_before = json.loads((split / "000000" / "scene_gt.json").read_text())

    summary = oracle_collector(world, settings(3)).run(out, ["foam_brick", "tomato_soup_can"], progress=False)
    stats = dataset_stats(out)
    assert [p.name for p in dataset_scenes(out)] == ["000000", "000001", "000002"]
    assert not any(p.name.endswith(".partial") for p in split.iterdir())
    assert json.loads((split / "000000" / "scene_gt.json").read_text()) == finished_before  # the finished scene is untouched
    assert summary.scenes == 3 and stats.scenes == 3 and stats.images == summary.images
    for scene in dataset_scenes(out):
        gt = read_scene_gt(scene)
        assert gt and any(read_mask(scene, i, 0, visible=True).any() for i in gt)  # every file reads; the object is seen
