"""``selfpose learn``: which sets it takes, its stages in order and resumed, its report section, its one-line errors.

The training it runs (a class added to the segmentation from the parent's
weights, the new object's auto-encoder on its real RoIs) is tested in
test_finetune.py on a collected dataset.
"""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from selfpose.cli import app
from selfpose.evaluate.learn import SimulatedLearn, learn_section, paired_auc_difference
from selfpose.pipeline.learn import LearnJob, LearnSettings
from selfpose.train.profiles import Profile
from selfpose.train.registry import ModelSet, register

PROFILE = Profile(name="tiny", objects=("foam_brick", "cracker_box"))


def _sets(cache):
    """Two registered sets whose checkpoint files exist (empty: the stages that would load them are replaced)."""
    files = {n: cache / f"{n}.pt" for n in ("seg", "foam_brick", "cracker_box", "mug")}
    cache.mkdir(parents=True, exist_ok=True)
    for f in files.values():
        f.write_bytes(b"")
    aes = {n: str(files[n]) for n in ("foam_brick", "cracker_box")}
    register(ModelSet(name="tiny-synthetic", profile="tiny", segmentation=str(files["seg"]), autoencoders=aes, codebook_step_deg=30.0, created=1.0), cache)
    return register(ModelSet(name="tiny-synthetic+mug", profile="tiny", segmentation=str(files["seg"]), autoencoders={**aes, "mug": str(files["mug"])},
                             codebook_step_deg=30.0, parent="tiny-synthetic", unsegmented=["mug"], data={"kind": "added", "object": "mug"}, created=2.0), cache)


def _recording(monkeypatch, calls, interrupt=None):
    def make(stage):
        def work(self, *args):
            if stage == interrupt:
                raise KeyboardInterrupt
            calls.append(stage)
        return work

    monkeypatch.setattr(LearnJob, "_collect", make("collect"))
    monkeypatch.setattr(LearnJob, "_finetune", make("finetune"))
    for stage in ("heldout", "evaluate", "report"):
        monkeypatch.setattr(SimulatedLearn, stage, make(stage))


def test_learn_takes_the_set_that_knows_the_object_by_auto_encoder_only_and_resumes(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    _sets(cache)
    calls: list[str] = []
    _recording(monkeypatch, calls, interrupt="finetune")
    job = LearnJob(tmp_path / "job", SimulatedLearn.harness(), "mug", PROFILE, cache_dir=cache, say=lambda _: None)
    assert job.parent.name == "tiny-synthetic+mug" and job.learned_name == "tiny-synthetic+mug-learned"  # the newest set by default
    assert sorted(job.known) == ["cracker_box", "foam_brick"]
    with pytest.raises(KeyboardInterrupt):
        job.run()
    assert calls == ["heldout", "collect"]
    calls.clear()
    _recording(monkeypatch, calls)
    LearnJob(tmp_path / "job", SimulatedLearn.harness(), "mug", PROFILE, cache_dir=cache, say=lambda _: None).run()
    assert calls == ["finetune", "evaluate", "report"]
    recorded = json.loads((tmp_path / "job" / "run.json").read_text())
    assert recorded["settings"]["object"] == "mug" and recorded["settings"]["parent"] == "tiny-synthetic+mug"
    assert list(recorded["stages"]) == ["heldout", "collect", "finetune", "evaluate", "report"]
    with pytest.raises(ValueError, match="other settings"):  # the same folder with other sizes is another job
        LearnJob(tmp_path / "job", SimulatedLearn.harness(), "mug", PROFILE, settings=LearnSettings(single_scenes=5), cache_dir=cache, say=lambda _: None)


def test_learn_refuses_an_object_the_set_segments_or_does_not_know(tmp_path):
    cache = tmp_path / "cache"
    _sets(cache)
    with pytest.raises(ValueError, match="segments it already"):
        LearnJob(tmp_path / "a", SimulatedLearn.harness(), "foam_brick", PROFILE, cache_dir=cache, say=lambda _: None)
    with pytest.raises(ValueError, match="does not know it"):
        LearnJob(tmp_path / "b", SimulatedLearn.harness(), "power_drill", PROFILE, cache_dir=cache, say=lambda _: None)
    with pytest.raises(ValueError, match="does not know it"):
        LearnJob(tmp_path / "c", SimulatedLearn.harness(), "mug", PROFILE, parent="tiny-synthetic", cache_dir=cache, say=lambda _: None)
    (cache / "mug.pt").unlink()
    with pytest.raises(ValueError, match=r"mug\.pt, which does not exist"):
        LearnJob(tmp_path / "d", SimulatedLearn.harness(), "mug", PROFILE, cache_dir=cache, parent="tiny-synthetic+mug", say=lambda _: None)
    assert not any((tmp_path / d).exists() for d in "abcd")  # nothing written
    with pytest.raises(ValueError, match="at least one scene"):
        LearnSettings(single_scenes=0, clutter_scenes=0)


def test_the_cli_says_in_one_line_what_is_wrong(tmp_path):
    cache = tmp_path / "cache"
    _sets(cache)
    from selfpose.cli.common import UserError

    for args, message in ((["mug", "--profile", "paper"], "no networks of the paper profile"),
                          (["mug", "--profile", "quick", "--models", "tiny-synthetic+mug"], "belongs to the tiny profile")):
        out = CliRunner().invoke(app, ["learn", *args, "--out", str(tmp_path / "x"), "--cache", str(cache)])
        assert out.exit_code != 0 and isinstance(out.exception, UserError) and message in str(out.exception), out.output
    assert not (tmp_path / "x").exists()


def test_the_report_section_gives_f1_per_object_and_the_new_objects_pose_before_and_after():
    doc = {"object": "mug", "before": "s+mug", "after": "s+mug-learned", "images": 3,
           "f1": {"before": {"foam_brick": 0.8, "cracker_box": 0.9, "mug": 0.0}, "after": {"foam_brick": 0.82, "cracker_box": 0.88, "mug": 0.7}},
           "f1_gain": {"foam_brick": [0.02, -0.01, 0.05], "cracker_box": [-0.02, -0.04, 0.0], "mug": [0.7, 0.6, 0.8], "mean": [0.23, 0.2, 0.26]},
           "poses": {"before": [{"image": "000001/0", "add_s_m": 0.05}, {"image": "000001/1", "add_s_m": float("inf")}],
                     "after": [{"image": "000001/0", "add_s_m": 0.01}, {"image": "000001/1", "add_s_m": 0.02}]}}
    section = learn_section(doc, {"collect": 60.0, "finetune": 30.0})
    f1, pose, stages = section.tables
    assert [r[0] for r in f1.rows] == ["mug (new)", "foam_brick", "cracker_box", "MEAN (known objects)"]
    assert f1.rows[0][1:3] == [0.0, 0.7] and f1.rows[0][3] == "+0.700 [+0.600, +0.800]" and f1.rows[-1][1] == pytest.approx(0.85)
    assert pose.rows[0][1] == pytest.approx(0.25) and pose.rows[0][2] == pytest.approx(0.85)  # AUC to 10 cm: (0.5 + 0) / 2, (0.9 + 0.8) / 2
    assert stages.rows[-1][1] == 90.0
    point, lo, hi = paired_auc_difference(doc["poses"]["before"], doc["poses"]["after"])
    assert point == pytest.approx(0.6) and lo <= point <= hi


def test_the_cli_passes_its_sizes_and_no_look_to_the_job(tmp_path, monkeypatch):
    cache = tmp_path / "cache"
    files = {n: cache / f"{n}.pt" for n in ("seg", "foam_brick", "mug")}
    cache.mkdir(parents=True)
    for f in files.values():
        f.write_bytes(b"")
    register(ModelSet(name="quick-synthetic+mug", profile="quick", segmentation=str(files["seg"]),
                      autoencoders={n: str(files[n]) for n in ("foam_brick", "mug")}, codebook_step_deg=30.0, unsegmented=["mug"]), cache)
    calls: list[str] = []
    _recording(monkeypatch, calls)
    out = CliRunner().invoke(app, ["learn", "mug", "--out", str(tmp_path / "job"), "--cache", str(cache), "--single", "1", "--no-look"])
    assert out.exit_code == 0, out.output
    assert calls == ["heldout", "collect", "finetune", "evaluate", "report"]
    recorded = json.loads((tmp_path / "job" / "run.json").read_text())["settings"]["learn"]
    assert recorded["learn_look"] is False and recorded["single_scenes"] == 1 and recorded["replay_share"] == 0.5
