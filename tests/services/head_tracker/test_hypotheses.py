"""Tests for services/head_tracker/hypotheses.py."""

import numpy as np
import pytest

from tmsbot.services.head_tracker.hypotheses import (
    TemplateSettings,
    check_head_template,
    fit_sphere,
)


def cap_points(centre, radius_m, rng, n=1200, half_angle_deg=60.0, noise_m=0.0015, facing=-1):
    """Points on the cap of a sphere facing the camera (``facing=-1``: the near side, towards
    -z) or facing away (``+1``: the inside of a bowl seen from its open side)."""
    a = np.radians(half_angle_deg)
    cos_t = rng.uniform(np.cos(a), 1.0, n)
    phi = rng.uniform(0.0, 2 * np.pi, n)
    sin_t = np.sqrt(1.0 - cos_t**2)
    d = np.stack([sin_t * np.cos(phi), sin_t * np.sin(phi), facing * cos_t], axis=1)
    p = np.asarray(centre) + radius_m * d
    return p + rng.normal(0.0, noise_m, p.shape)


def test_fit_sphere_recovers_a_noisy_cap():
    rng = np.random.default_rng(0)
    centre = np.array([0.05, -0.03, 1.1])
    c, r = fit_sphere(cap_points(centre, 0.09, rng, noise_m=0.001))
    np.testing.assert_allclose(c, centre, atol=3e-3)  # a 60 deg cap pins the centre to mm
    assert abs(r - 0.09) < 3e-3


def test_fit_sphere_of_a_degenerate_set_is_infinite():
    c, r = fit_sphere(np.zeros((10, 3)))
    assert np.isinf(r) and np.isnan(c).all()


def test_a_head_sized_cap_is_accepted():
    rng = np.random.default_rng(1)
    fit = check_head_template(cap_points([0.0, 0.0, 1.0], 0.11, rng))
    assert fit.ok and fit.reason == ""
    assert fit.fitness > 0.9 and 0.5 < fit.score <= 1.0
    assert abs(fit.radius_m - 0.11) < 5e-3 and fit.rmse_m < 3e-3


def test_flat_things_and_wrong_sizes_are_rejected_with_a_reason():
    rng = np.random.default_rng(2)
    xy = rng.uniform(-0.08, 0.08, (1500, 2))
    board = np.c_[xy, 1.2 + rng.normal(0.0, 0.002, 1500)]
    assert check_head_template(board).reason == "flat"
    tilted = board @ np.array([[1.0, 0.0, 0.0], [0.0, 0.8, -0.6], [0.0, 0.6, 0.8]]).T
    assert check_head_template(tilted).reason == "flat"
    big = cap_points([0.0, 0.0, 1.6], 0.4, rng, half_angle_deg=25.0)  # a chest-like curve
    assert check_head_template(big).reason == "not head-sized"
    bowl = cap_points([0.0, 0.0, 0.9], 0.1, rng, facing=1)  # a headrest's hollow, a corner
    assert check_head_template(bowl).reason == "concave"
    few = check_head_template(cap_points([0.0, 0.0, 1.0], 0.1, rng, n=20))
    assert few.reason == "few points" and few.score == 0.0 and few.n_points == 20
    for fit in (check_head_template(board), check_head_template(big)):
        assert not fit.ok and fit.score == 0.0


def test_a_rough_cap_fits_poorly():
    rng = np.random.default_rng(3)
    cap = cap_points([0.0, 0.0, 1.0], 0.1, rng, noise_m=0.02)
    fit = check_head_template(cap, TemplateSettings(min_fitness=0.5))
    assert fit.reason in ("poor fit", "not head-sized")
    assert fit.fitness < 0.5


def test_settings_are_validated():
    with pytest.raises(ValueError, match="min_radius_m <= radius_m"):
        TemplateSettings(radius_m=0.3)
    with pytest.raises(ValueError, match="min_fitness"):
        TemplateSettings(min_fitness=1.5)
