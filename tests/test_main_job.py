"""The main job's stages resume where a run stopped; the experiments produce every table on a tiny run."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from selfpose.evaluate.job import SimulatedRun
from selfpose.evaluate.results import read_sections
from selfpose.pipeline.job import ABLATION_EXPERIMENT, MainJob, RunSettings

JOB_STAGES = {"_catalog": "catalog", "_synthetic": "synthetic", "_splits": "splits"}  # the pipeline's, on MainJob
HARNESS_STAGES = {"gallery": "gallery", "heldout": "heldout", "table1": "table1", "gap": "gap", "poses": "poses", "grasping": "grasping",
                  "example": "example", "labels": "labels", "report": "report"}  # the evaluation's, on SimulatedRun


def _job(path, settings):
    return MainJob(path, SimulatedRun.harness(), "quick", settings=settings, say=lambda _: None)


def _recording(monkeypatch, calls: list[str], interrupt: str | None = None):
    """Replace every stage's work by a recorder; ``interrupt`` raises KeyboardInterrupt in that stage (a user's Ctrl-C)."""
    def make(stage):
        def work(self, *args):
            name = f"{stage}-{args[0]}" if args else stage
            if name == interrupt:
                raise KeyboardInterrupt
            calls.append(name)
        return work

    for method, stage in JOB_STAGES.items():
        monkeypatch.setattr(MainJob, method, make(stage))
    for method, stage in HARNESS_STAGES.items():
        monkeypatch.setattr(SimulatedRun, method, make(stage))
    for method, stage in (("_collect", "collect"), ("_finetune", "finetune")):
        monkeypatch.setattr(MainJob, method, make(stage))
    monkeypatch.setattr(SimulatedRun, "evaluate_round", make("evaluate"))


def test_a_run_interrupted_after_collection_resumes_with_finetuning(tmp_path, monkeypatch):
    settings = RunSettings(rounds=2, shares=(0.5, 1.0))
    calls: list[str] = []
    _recording(monkeypatch, calls, interrupt="finetune-1")
    with pytest.raises(KeyboardInterrupt):
        _job(tmp_path / "run", settings).run()
    assert calls == ["catalog", "synthetic", "heldout", "collect-1"]
    recorded = json.loads((tmp_path / "run" / "run.json").read_text())
    assert list(recorded["stages"]) == calls and all(v >= 0 for v in recorded["stages"].values())

    calls.clear()
    _recording(monkeypatch, calls)
    _job(tmp_path / "run", settings).run()
    assert calls == ["finetune-1", "evaluate-1", "collect-2", "finetune-2", "evaluate-2", "splits", "table1", "gap", "poses", "grasping", "example", "gallery", "labels", "report"]

    # a run folder is not reused with other settings
    with pytest.raises(ValueError, match="other settings"):
        _job(tmp_path / "run", RunSettings(rounds=3))


def test_the_run_summary_names_the_machine_its_networks_and_times_come_from(tmp_path):
    import torch

    from selfpose.machine import cpu_model

    job = _job(tmp_path / "run", RunSettings())
    job.state.finish("catalog", 2.0)
    text = job.harness.summary_section().text[0]
    assert cpu_model() in text and f"on {torch.backends.cpu.get_cpu_capability()}" in text
    assert "bfloat16" in text  # native or not: the precision the networks trained in


def test_loop_and_experiment_run_only_what_they_need(tmp_path, monkeypatch):
    calls: list[str] = []
    _recording(monkeypatch, calls)
    job = _job(tmp_path / "run", RunSettings(rounds=2))
    job.run_rounds()
    assert calls == ["catalog", "synthetic", "heldout", "collect-1", "finetune-1", "evaluate-1", "collect-2", "finetune-2", "evaluate-2"]
    calls.clear()
    job.run_experiment("table1")
    assert calls == ["splits", "table1"]
    calls.clear()
    job.run_experiment("grasping")
    assert calls == ["grasping"]
    with pytest.raises(ValueError, match="unknown experiment"):
        job.run_experiment("table3")


_FINETUNE = MainJob._finetune


def test_the_last_fine_tuning_trains_the_ablations_network_beside_its_own_when_the_ablation_follows(tmp_path, monkeypatch):
    import selfpose.train.finetune as finetune
    import selfpose.train.registry as registry

    fine_tunings: list[tuple[str, bool, list]] = []
    monkeypatch.setattr(registry, "get_set", lambda name, cache_dir=None: name)
    monkeypatch.setattr(finetune, "finetune_jobs", lambda parent, profile, models, scenes, **kw: [("jobs of", parent, tuple(scenes), kw["autoencoders"])])
    experiments: list[str | None] = []  # what each set is for (None: the loop's own; see registry.newest_set)
    monkeypatch.setattr(finetune, "finetune_perception", lambda parent, profile, models, scenes, name, autoencoders=True, beside=(), **kw:
                        fine_tunings.append((name, autoencoders, list(beside))) or experiments.append(kw.get("experiment")))
    monkeypatch.setattr(MainJob, "ablation_scenes", lambda self: [tmp_path / "per-frame-scene"])
    calls: list[str] = []
    _recording(monkeypatch, calls)
    monkeypatch.setattr(MainJob, "_finetune", _FINETUNE)  # the real one, on the recorded fine-tunings

    _job(tmp_path / "loop", RunSettings(rounds=2)).run_rounds()  # no ablation follows: each round's own networks only
    assert fine_tunings == [("quick-r1", True, []), ("quick-r2", True, [])]

    fine_tunings.clear()
    experiments.clear()
    _job(tmp_path / "run", RunSettings(rounds=2)).run()
    ablation = ("jobs of", "quick-synthetic", (tmp_path / "per-frame-scene",), False)
    assert fine_tunings == [("quick-r1", True, []), ("quick-r2", True, [ablation]), ("quick-r2-per-frame", False, [])]
    assert experiments == [None, None, ABLATION_EXPERIMENT]


_SYNTHETIC = MainJob._synthetic


def test_the_synthetic_trainings_pool_makes_the_held_out_scenes_when_their_stage_follows(tmp_path, monkeypatch):
    import selfpose.train.perception as perception

    pools: list[list] = []
    monkeypatch.setattr(perception, "train_perception", lambda profile, catalog, beside=(), **kw: pools.append(list(beside)))
    monkeypatch.setattr(SimulatedRun, "heldout_job", lambda self: "held-out job")
    calls: list[str] = []
    _recording(monkeypatch, calls)
    monkeypatch.setattr(MainJob, "_synthetic", _SYNTHETIC)  # the real one, on the recorded pools

    job = _job(tmp_path / "run", RunSettings(rounds=1))
    job.run(only=lambda n: n in ("catalog", "synthetic", "heldout"))
    assert pools == [["held-out job"]] and calls == ["catalog", "heldout"]  # the held-out stage still runs (and finds the scenes made)

    pools.clear()
    job.state.stages.pop("synthetic")  # the networks again, the held-out stage done: nothing beside them
    job.run(only=lambda n: n in ("catalog", "synthetic", "heldout"))
    assert pools == [[]]
    pools.clear()
    _job(tmp_path / "other", RunSettings(rounds=1)).run(only=lambda n: n in ("catalog", "synthetic"))  # no held-out stage planned
    assert pools == [[]]


def test_the_held_out_job_makes_the_held_out_scenes_of_the_held_out_stage(tmp_path, renderer, cache):
    """The pool's held-out job writes, scene for scene, the set the held-out stage writes, and counts its scenes as steps."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from collect_doubles import small_world_config

    from selfpose.evaluate.heldout import DONE_MARK, HeldoutSettings, make_heldout
    from selfpose.evaluate.job import heldout_work
    from selfpose.objects.catalog import Catalog

    names, settings = ["foam_brick", "cracker_box"], HeldoutSettings(scenes=2, objects_per_scene=2, views_per_scene=1)
    steps: list[int] = []
    job_root = heldout_work(tmp_path / "job", names, settings, small_world_config(), cache, renderer=renderer, progress=False, on_step=steps.append)
    stage_root = make_heldout(tmp_path / "stage", names, Catalog(cache), settings, cache_dir=cache, renderer=renderer, world_config=small_world_config())
    assert steps == [1, 2] and (job_root / DONE_MARK).is_file()
    written = sorted(p.relative_to(stage_root) for p in stage_root.rglob("*") if p.is_file())
    assert written == sorted(p.relative_to(job_root) for p in job_root.rglob("*") if p.is_file())
    for rel in written:
        assert (job_root / rel).read_bytes() == (stage_root / rel).read_bytes(), rel


# -- the experiments on a tiny run -------------------------------------------------------------------

@pytest.fixture(scope="module")
def tiny(tmp_path_factory, renderer, cache):
    """Two objects' tiny networks as two registered sets, and a held-out set of 1 scene × 2 views in a small world."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from collect_doubles import small_world_config
    from test_finetune import AE, SEG

    from selfpose.evaluate.heldout import HeldoutSettings, make_heldout
    from selfpose.objects.catalog import Catalog
    from selfpose.train.autoencoder import train_autoencoder
    from selfpose.train.perception import load_set
    from selfpose.train.registry import ModelSet
    from selfpose.train.segmentation import train_segmentation

    names = ["foam_brick", "cracker_box"]
    catalog = Catalog(cache)
    models = {n: catalog.get(n) for n in names}
    folder = tmp_path_factory.mktemp("tiny-run")
    sets = {}
    for label, seed in (("synthetic", 0), ("+100% real", 1)):
        seg = train_segmentation([models[n] for n in names], SEG, seed=seed, out_dir=folder / f"seg{seed}", progress=False, renderer=renderer)
        aes = {n: str(train_autoencoder(models[n], AE, seed=seed, out_dir=folder / f"{n}{seed}", progress=False, renderer=renderer)) for n in names}
        sets[label] = load_set(ModelSet(f"tiny-{seed}", "tiny", str(seg), aes, codebook_step_deg=30.0), catalog, cache_dir=cache, renderer=renderer)
    heldout = make_heldout(folder / "heldout", names, catalog, HeldoutSettings(scenes=2, objects_per_scene=2, views_per_scene=1),
                           cache_dir=cache, renderer=renderer, world_config=small_world_config())
    return folder, sets, heldout


def _finite_cells(table) -> bool:
    return all(isinstance(c, str) or (c is not None and math.isfinite(c)) for row in table.rows for c in row[1:])


def test_the_experiments_write_every_table_with_its_rows_and_columns(tiny, renderer, cache):
    from dataclasses import replace

    from selfpose.estimation.initialization import InitSettings
    from selfpose.evaluate.experiments import VARIANTS, example_figure, pose_figure, pose_gallery, pose_scores, table1
    from selfpose.evaluate.heldout import heldout_images
    from selfpose.evaluate.report import write_report

    folder, sets, heldout = tiny
    run = folder / "run"
    from selfpose.data.bop import object_names, read_scene_gt

    images = heldout_images(heldout)
    assert len(images) == 2
    names = object_names(heldout)
    labelled = [[names[label["obj_id"]] for label in read_scene_gt(scene)[image_id]] for scene, image_id in images]
    # each scene holds its own objects only, once each (an object out of view has no label)
    assert all(len(set(ls)) == len(ls) and set(ls) <= {"cracker_box", "foam_brick"} for ls in labelled) and any(len(ls) == 2 for ls in labelled)

    t1 = table1(run, sets, heldout)
    f1, gain = t1.tables
    assert f1.columns == ["object", "synthetic", "+100% real", "paper synthetic", "paper +100% real"]
    # each gain with its interval over the images: "+0.012 [-0.030, +0.051]" (or n/a for an object never seen)
    assert gain.columns == ["object", "+100% real − synthetic"] and [r[0] for r in gain.rows] == ["foam_brick", "cracker_box", "MEAN"]
    for _, cell in gain.rows:
        if cell != "n/a":
            point, lo, hi = (float(x) for x in cell.replace("[", " ").replace("]", " ").replace(",", " ").split())
            assert lo <= hi and -1 <= point <= 1
    assert [r[0] for r in f1.rows] == ["foam_brick", "cracker_box", "MEAN"]
    assert all(0.0 <= c <= 1.0 for r in f1.rows for c in r[1:] if c is not None) and f1.rows[0][3] == pytest.approx(0.122)
    assert f1.rows[-1][1] is not None and math.isfinite(f1.rows[-1][1])

    from test_finetune import SEG

    from selfpose.evaluate.experiments import sim_to_real_gap
    from selfpose.train.profiles import Profile

    gap = sim_to_real_gap(run, sets["synthetic"], Profile("tiny", ("foam_brick", "cracker_box"), segmentation=SEG), heldout, n_scenes=2, renderer=renderer)
    (t,) = gap.tables
    assert [r[0] for r in t.rows] == ["foam_brick", "cracker_box"] and [r[1] for r in t.rows] == ["textureless", "none"]
    assert all(math.isfinite(r[2]) and math.isfinite(r[3]) for r in t.rows) and t.rows[0][5] == pytest.approx(0.122)

    fast = replace(InitSettings(), max_attempts=1, time_budget_s=5.0, filter=replace(InitSettings().filter, particles=20))
    by_share = {label: pose_scores(p, heldout, fast, renderer=renderer, cache_dir=cache) for label, p in sets.items()}
    by_particles = {20: by_share["+100% real"], 10: pose_scores(sets["+100% real"], heldout, fast, particles=10, renderer=renderer, cache_dir=cache)}
    # PoseCNN beside the filter: a (briefly trained) rotation head per set
    from selfpose.evaluate.experiments import POSECNN_VARIANTS, posecnn_scores
    from selfpose.perception.rotation_head import load_rotation_head
    from selfpose.train.profiles import RotationHeadTraining
    from selfpose.train.rotation_head import train_rotation_head

    head_cfg = RotationHeadTraining(steps=2, roi_size=32, trunk=(8, 16, 16), hidden=16, rois_per_class=2)
    posecnn = {}
    for label, p in sets.items():
        order = [p.models[c] for c in p.classes]
        path = train_rotation_head(None, order, head_cfg, synthetic=None, out_dir=folder / f"head-{len(posecnn)}", progress=False, renderer=renderer)
        posecnn[label] = posecnn_scores(p, load_rotation_head(path, None, p.classes)[0], heldout, fast, renderer=renderer, cache_dir=cache)
    assert all(len(sc.records) == len(by_share[label][0].records) for label, sc in posecnn.items())
    poses = pose_figure(run, by_share, by_particles, "tiny", posecnn=posecnn)
    add_s, add, per_object, times, particles = poses.tables
    for t in (add_s, add):
        assert t.columns == ["filter", "synthetic", "+100% real"] and _finite_cells(t)
        assert [r[0] for r in t.rows] == [v.label for v in VARIANTS] + [v for v, _, _ in POSECNN_VARIANTS]
        assert all(0.0 <= c <= 1.0 for r in t.rows for c in r[1:])
    assert [r[0] for r in per_object.rows] == ["cracker_box", "foam_brick"]
    assert times.columns == ["networks", "RGB", "RGB-D", "PoseCNN"] and _finite_cells(times) and all(c > 0 for r in times.rows for c in r[1:])
    assert particles.columns == ["filter", "10", "20"] and _finite_cells(particles)
    assert len(poses.plots) == 4 and all(len(s.x) == len(s.y) for p in poses.plots for s in p.series)

    example = example_figure(run, sets["synthetic"], sets["+100% real"], heldout)
    assert len(example.images) == 2 and all((run / i.path).stat().st_size > 1000 for i in example.images)

    gallery = pose_gallery(run, sets["synthetic"], sets["+100% real"], heldout, fast, count=1, renderer=renderer, cache_dir=cache)
    assert len(gallery.images) == 2 and all((run / i.path).is_file() for i in gallery.images)

    assert [s.name for s in read_sections(run)] == ["table1", "gap", "poses", "example", "gallery"]
    html, md = write_report(run)
    text = html.read_text()
    assert text.count("<table") >= 6 and "Table I" in text and md.is_file()
    raw = json.loads((run / "results" / "poses.json").read_text())
    assert np.isfinite(raw["figures"]["by_share"]["synthetic"]["RGB-D + SDF"]["add_s_auc"])


def test_a_short_pose_figure_spreads_its_images_over_the_held_out_scenes():
    from selfpose.evaluate.heldout import spread

    images = [(scene, i) for scene in range(4) for i in range(4)]
    picked = spread(images, 8)
    assert len(picked) == 8 and len(set(picked)) == 8
    assert {scene for scene, _ in picked} == {0, 1, 2, 3} and picked[0] == (0, 0) and picked[-1] == (3, 3)
    assert spread(images, None) == images == spread(images, 20) and spread(images, 0) == []
