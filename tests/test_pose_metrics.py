import numpy as np
import pytest

from selfpose.evaluate.pose_error import add, add_s
from selfpose.evaluate.pose_metrics import accuracy_curve, auc, share_below
from selfpose.rotations import axis_angle


def test_add_of_a_pure_translation_is_its_length_and_add_s_of_a_symmetric_turn_is_zero():
    square = np.array([[1.0, 0, 0], [0, 1, 0], [-1, 0, 0], [0, -1, 0]])
    R, t = np.eye(3), np.zeros(3)
    assert add(R, t + [0.03, 0.04, 0], R, t, square) == pytest.approx(0.05)
    quarter = axis_angle(np.array([0, 0, 1.0]), np.pi / 2)
    # a quarter turn maps the square's corners onto each other: ADD sees it, ADD-S does not
    assert add(quarter, t, R, t, square) == pytest.approx(np.sqrt(2))
    assert add_s(quarter, t, R, t, square) == pytest.approx(0.0, abs=1e-12)


def test_add_s_is_the_mean_nearest_neighbour_distance_from_the_true_points():
    # bop_toolkit's adi: for each ground-truth-posed point, its nearest estimated-posed point
    pts = np.array([[0.0, 0, 0], [1, 0, 0]])
    est_t = np.array([0.0, 0.0, 0.5])
    # gt points (0,0,0), (1,0,0); est points (0,0,.5), (1,0,.5): nearest distances 0.5, 0.5
    assert add_s(np.eye(3), est_t, np.eye(3), np.zeros(3), pts) == pytest.approx(0.5)
    # a squeezed estimate: est points both near (0,0,0): gt (1,0,0) is 1 away from both
    squeeze = np.diag([0.0, 1.0, 1.0])  # not a rotation, but the definition holds for any map
    assert add_s(squeeze, np.zeros(3), np.eye(3), np.zeros(3), pts) == pytest.approx(0.5)


def test_auc_by_hand():
    # errors 0, 5 cm, 10 cm and beyond: areas 1, 0.5, 0, 0
    assert auc([0.0, 0.05, 0.10, 0.3]) == pytest.approx(1.5 / 4)
    assert auc([0.02]) == pytest.approx(0.8)
    # a failed estimate counts as an infinite error
    assert auc([0.0, np.inf]) == pytest.approx(0.5)
    assert auc([0.0, np.nan]) == pytest.approx(0.5)
    assert np.isnan(auc([]))


def test_the_exact_auc_matches_the_area_under_the_sampled_curve():
    rng = np.random.default_rng(0)
    errors = np.abs(rng.normal(0, 0.04, 500))
    thresholds, acc = accuracy_curve(errors, steps=20001)
    area = np.trapezoid(acc, thresholds) / thresholds[-1]
    assert area == pytest.approx(auc(errors), abs=1e-4)
    assert acc[0] == 0.0 and np.all(np.diff(acc) >= 0)
    assert acc[-1] == pytest.approx(np.mean(errors <= 0.1))


def test_share_below():
    assert share_below([0.005, 0.015, 0.03, np.inf], 0.02) == pytest.approx(0.5)
    assert np.isnan(share_below([], 0.02))
