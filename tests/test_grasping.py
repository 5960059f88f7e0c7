"""The grasping experiment (Table II) with estimators that read the world's truth: protocol, judging, tables.

The networks are too slow (and the quick ones may be untrained) for a test; the
stand-ins here answer from the oracle, so what is tested is the protocol's own
mechanics: the bin, re-evaluation, the initialization budget, the world's
judgement and the result tables. benchmarks/bench_grasping.py runs the networks.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import ObjectPose
from selfpose.evaluate import grasping as G
from selfpose.evaluate.grasping import TABLE_COLUMNS, GraspingResult, GraspingSettings, Trial, TruthEstimator, bin_of, cell_with_bin, grasping_section, grasping_trials, in_bin
from selfpose.evaluate.results import read_section, write_section
from selfpose.geometry import make_transform
from selfpose.interaction.grasp_place import Bin
from selfpose.objects.catalog import Catalog
from selfpose.world.config import noiseless

OBJECTS = ("foam_brick", "potted_meat_can")


def tiny(**kw) -> GraspingSettings:
    world = noiseless(cell_with_bin()).with_resolution(160, 120)
    return GraspingSettings(scenes=1, objects_per_scene=2, objects=OBJECTS, world=world, init_budget_s=2.0, **kw)


class HopelessEstimator(TruthEstimator):
    """Initialization that never finds a pose, taking 0.1 s per object and call, as a filter run would (and saying so in its times)."""

    def initialize(self, frame, names, budgets):
        self.calls.append(tuple(names))
        self.budgets = [*getattr(self, "budgets", []), dict(budgets)]
        time.sleep(0.1 * len(names))
        return {n: ObjectPose(n, None, Verdict.failed("not found"), attempts=1, times={"filter": 0.1}) for n in names}


class FirstOutOfReachEstimator(TruthEstimator):
    """The first initialization puts the scene's first target 1.5 m further along the camera's axis (out of the arm's reach); then the truth."""

    def initialize(self, frame, names, budgets):
        poses = super().initialize(frame, names, budgets)
        first = G.scene_objects(OBJECTS, 2, 0, 0)[0]
        if len(self.calls) == 1:
            T = poses[first].T_cam_obj.copy()
            T[2, 3] += 1.5
            poses[first].T_cam_obj = T
        return poses


def test_the_bin_holds_what_is_inside_its_walls_below_its_rim():
    b = Bin((0.4, 0.5), (0.3, 0.2), 0.1)
    pts = np.array([[0.4, 0.5, 0.02], [0.54, 0.59, 0.09], [0.56, 0.5, 0.02], [0.4, 0.5, 0.12], [0.4, 0.61, 0.05]])
    assert b.holds(pts).tolist() == [True, True, False, False, False]
    assert b.outer_size_m == pytest.approx((0.32, 0.22, 0.1))
    obstacle = b.obstacle()
    assert np.allclose(obstacle.model.extents, b.outer_size_m) and np.allclose(obstacle.T_base_obj[:3, 3], (0.4, 0.5, 0.05))
    brick = Catalog().get("foam_brick")
    standing = make_transform(np.eye(3), [0.4, 0.5, 0.01 + brick.extents[2] / 2])
    assert in_bin(b, brick, standing)
    assert not in_bin(b, brick, make_transform(np.eye(3), [0.4, 0.5, 0.2]))  # above the rim, not in it


def test_the_pipelines_bin_is_the_configured_one():
    config = cell_with_bin().bin
    b = bin_of(config)
    assert config.enabled and b.centre_m == tuple(config.centre) and b.inner_size_m == tuple(config.inner_size) and b.height_m == config.height
    with pytest.raises(ValueError, match="bin"):
        GraspingSettings(world=dataclasses.replace(cell_with_bin(), bin=dataclasses.replace(config, enabled=False)))


def test_trials_clear_a_scene_into_the_bin_and_the_world_agrees(cache):
    seen: dict[str, TruthEstimator] = {}
    final: dict[str, np.ndarray] = {}

    def estimator(world):
        seen["e"] = TruthEstimator(world)
        return seen["e"]

    def progress(trial):
        final[trial.object] = np.array(trial.detail["final_xyz_m"])

    result = grasping_trials(None, Catalog(cache), tiny(), estimator=estimator, cache_dir=cache, progress=progress, label="truth")
    assert [t.object for t in result.trials] and sorted(t.object for t in result.trials) == sorted(OBJECTS)
    b = bin_of(tiny().world.bin)
    for t in result.trials:
        assert t.success and t.reason == "ok", (t.object, t.reason, t.detail)
        assert b.holds(final[t.object][None])[0]  # (the proxies' origin is their middle)
        assert 0 <= t.init_s < 1.0 and math.isfinite(t.grasp_s) and t.grasp_s > 1.0  # the motions take robot seconds
        assert t.detail["robot_s"] > 0 and t.detail["returned"]
    first, second = result.trials
    # the first trial initializes both objects in one call; the second re-evaluates what is left and needs no call
    assert [sorted(c) for c in seen["e"].calls] == [sorted(OBJECTS)]
    assert seen["e"].reevaluated == [(), (second.object,)]
    assert first.reinitialized == sorted(OBJECTS) and second.reevaluated == [second.object] and second.reinitialized == []
    assert result.success_rate == 1.0

    section = grasping_section([result])
    table, failures = section.tables
    assert table.columns == TABLE_COLUMNS and [r[0] for r in table.rows] == ["truth"]
    assert all(isinstance(x, int | float) and math.isfinite(x) for x in table.rows[0][1:])
    assert table.rows[0][1] == 2 and table.rows[0][2] == 100.0
    assert failures.rows == []


def test_an_initializer_that_never_succeeds_times_out_within_the_budget(cache):
    seen = {}

    def estimator(world):
        seen["e"] = HopelessEstimator(world)
        return seen["e"]

    settings = dataclasses.replace(tiny(), init_budget_s=0.6, obstacle_budget_s=0.25, trials=1)
    t0 = time.perf_counter()
    result = grasping_trials(None, Catalog(cache), settings, estimator=estimator, cache_dir=cache, label="hopeless")
    (trial,) = result.trials
    # each call gives the target what is left of its budget and its neighbour the obstacles' budget
    (neighbour,) = set(OBJECTS) - {trial.object}
    assert [sorted(b) for b in seen["e"].budgets] == [sorted(OBJECTS)] * trial.init_calls
    assert all(b[neighbour] == 0.25 for b in seen["e"].budgets)
    left = [b[trial.object] for b in seen["e"].budgets]
    assert left[0] <= 0.6 and all(later < earlier for earlier, later in zip(left, left[1:]))
    assert (trial.success, trial.reason) == (False, "init timeout")
    assert 0.6 <= trial.init_s < 0.6 + 0.5  # the budget (its own 0.1 s per call), overrun by at most a call and a fresh look
    assert trial.obstacles_s == pytest.approx(trial.init_calls * 0.1, rel=0.25)  # the neighbour's share of the calls (and their overhead)
    assert trial.init_calls >= 2 and math.isnan(trial.grasp_s)  # tried again on fresh frames; never grasped
    assert time.perf_counter() - t0 < 30
    section = grasping_section([result])
    assert section.tables[1].rows == [["init timeout", 1]]
    assert section.tables[0].rows[0][2] == 0.0 and section.tables[0].rows[0][5] is None  # no grasp was tried


def test_the_section_has_a_row_per_network_set_and_survives_the_round_trip(tmp_path):
    def trial(ok, reason, init, grasp):
        return Trial(0, "mug", ok, reason, init, 0.5, grasp)

    synthetic = GraspingResult("synthetic only", [trial(False, "init timeout", 45.2, float("nan")), trial(True, "ok", 3.0, 12.0), trial(False, "dropped", 5.0, 14.0)])
    tuned = GraspingResult("fine-tuned", [trial(True, "ok", 2.0, 11.0), trial(True, "ok", 4.0, 13.0), trial(False, "slipped", 1.0, 9.0)])
    section = grasping_section([synthetic, tuned])
    table, failures = section.tables
    assert [r[0] for r in table.rows] == ["synthetic only", "fine-tuned"]
    assert table.rows[0][1:] == [3, pytest.approx(33.3), pytest.approx(17.73), pytest.approx(np.std([45.2, 3.0, 5.0]), abs=0.01), pytest.approx(4.0 + 0.5 + 13.0), pytest.approx(13.0)]
    assert table.rows[1][2] == pytest.approx(66.7)
    assert failures.columns == ["reason", "synthetic only", "fine-tuned"]
    assert sorted(failures.rows) == [["dropped", 1, 0], ["init timeout", 1, 0], ["slipped", 0, 1]]
    back = read_section(write_section(tmp_path, section))
    assert back.tables[0].rows == table.rows and back.figures["results"][0]["trials"][0]["grasp_s"] is None


def test_an_object_no_grasp_could_start_on_is_tried_again_after_the_others(cache):
    seen = {}

    def estimator(world):
        seen["e"] = FirstOutOfReachEstimator(world)
        return seen["e"]

    result = grasping_trials(None, Catalog(cache), tiny(), estimator=estimator, cache_dir=cache)
    second, first = result.trials  # the first object's trial ends last
    assert (second.success, first.success) == (True, True), (second.reason, first.reason)
    assert first.detail["deferred"]["reason"] == "no IK" and "deferred" not in second.detail
    # its unreachable pose was kept, failed the re-evaluation before the other's grasp and was initialized again as an obstacle
    assert first.object in second.reevaluated and first.object in second.reinitialized and first.init_calls == 1
    assert seen["e"].calls[1] == (first.object,)  # initialized again as the other's neighbour
