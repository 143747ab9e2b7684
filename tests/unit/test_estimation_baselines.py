"""Baseline (b)'s configuration: the tutorial's parameters by default, the tuned set by name."""

import dataclasses

import pytest

from sinref_app.estimation.baselines import TUNED_O3D_RANSAC, Open3dRansacBaseline, Open3dRansacConfig
from sinref_app.app.estimators import available_estimators, make_estimator


def test_the_default_baseline_keeps_the_tutorial_parameters():
    cfg = make_estimator("o3d-ransac").config
    assert cfg == Open3dRansacConfig()
    assert (cfg.voxels_per_diameter, cfg.normal_radius, cfg.fpfh_radius, cfg.fpfh_max_nn) == (20.0, 2.0, 5.0, 100)
    assert (cfg.mutual_filter, cfg.ransac_distance, cfg.edge_length_check, cfg.icp_distance) == (True, 1.5, 0.9, 0.4)
    assert (cfg.ransac_iterations, cfg.ransac_confidence) == (100000, 0.999)


def test_the_tuned_baseline_is_registered_with_its_own_name_and_parameters():
    assert "o3d-ransac-tuned" in available_estimators()
    est = make_estimator("o3d-ransac-tuned")
    assert est.name == "o3d-ransac-tuned" and est.config == TUNED_O3D_RANSAC != Open3dRansacConfig()
    assert Open3dRansacBaseline().name == "o3d-ransac"  # the class attribute is not changed for others


def test_overrides_replace_single_parameters_and_unknown_ones_fail():
    est = Open3dRansacBaseline(voxels_per_diameter=33.0)
    assert est.config == dataclasses.replace(Open3dRansacConfig(), voxels_per_diameter=33.0)
    with pytest.raises(TypeError):
        Open3dRansacBaseline(no_such_parameter=1)


def test_the_asift_icp_ablation_is_the_geometric_estimator_without_its_searches_and_checks():
    from sinref_app.estimation.geometric import GeometricConfig, GeometricEstimator

    est = make_estimator("asift-icp")
    assert isinstance(est, GeometricEstimator) and est.name == "asift-icp"
    cfg = est.config
    assert cfg.use_keypoints and cfg.use_affine_views and cfg.ransac_restarts > 0  # the matches stay
    assert (cfg.use_support_plane, cfg.box_rest_yaw, cfg.box_face_keep, cfg.n_grid, cfg.try_flips) == (False, 0, 0, 0, False)
    assert (cfg.use_hull, cfg.use_appearance) == (False, False)
    assert make_estimator("geometric").name == "geometric" and make_estimator("geometric").config == GeometricConfig()
