"""Tests of services/head_tracker/segment.py: the head apart from the body and the chair."""

from __future__ import annotations

import numpy as np
import pytest

from tmsbot.services.head_tracker.segment import (
    MotionSegmenter,
    SegmentSettings,
    initial_head_mask,
    on_background,
    static_background,
)

FX = FY = 365.0
CX, CY = 40.0, 50.0
K = (FX, FY, CX, CY)


def _grid(z: np.ndarray, u0: int = 0, v0: int = 0) -> np.ndarray:
    """(h, w, 3) camera points of a depth grid ``z`` (m) whose pixel (0, 0) is image (u0, v0)."""
    h, w = z.shape
    u = (np.arange(w) + u0 - CX) / FX
    v = (np.arange(h) + v0 - CY) / FY
    return np.stack([u[None, :] * z, v[:, None] * z, z + 0 * u[None, :]], axis=-1)


def _head_scene():
    """A 100 x 80 grid: a sphere of radius 0.09 m centred 1.0 m away (the head), a neck strip
    below it at the sphere's front depth, a headrest plane 0.12 m behind the centre."""
    h, w = 100, 80
    u = (np.arange(w) - CX) / FX
    v = (np.arange(h) - CY) / FY
    z = np.full((h, w), 1.12)  # the headrest / wall behind
    c = np.array([0.0, 0.0, 1.0])
    # Ray-sphere intersection (nearest hit) for every pixel.
    d = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((h, w))), axis=-1)
    b = d @ c
    dd = np.einsum("...i,...i->...", d, d)
    disc = b * b - dd * (c @ c - 0.09**2)
    hit = disc > 0
    t = np.where(hit, (b - np.sqrt(np.clip(disc, 0, None))) / dd, 0.0)
    z = np.where(hit, t, z)  # t is depth since d has z = 1
    # The neck: a strip 4 cm wide from 10 cm below the centre down, 3 cm behind the face.
    neck = (np.abs(u[None, :] * 1.0) < 0.02) & (v[:, None] * 1.0 > 0.095) & ~hit
    z = np.where(neck, 0.95, z)
    return _grid(z), hit, neck


def test_initial_head_mask_keeps_the_head_and_drops_the_headrest_and_the_neck():
    grid, sphere, neck = _head_scene()
    valid = np.ones(sphere.shape, dtype=bool)
    head = initial_head_mask(grid, valid, np.array([0.0, 0.0, 1.0]), SegmentSettings())
    below = grid[..., 1] > SegmentSettings().jaw_below_m
    # Every sphere pixel above the jaw line but the silhouette's steepest rim is head.
    inner = sphere & ~below
    assert head[inner].mean() > 0.9
    assert not head[~sphere].any()  # headrest and neck
    assert not head[neck].any() and not head[below].any()


def test_static_background_and_on_background():
    z = np.array([[1.0, 1.1], [0.0, 1.2]])
    head = np.array([[True, False], [False, False]])
    bg = static_background(z, head)
    np.testing.assert_allclose(bg, [[0.0, 1.1], [0.0, 1.2]], atol=0)
    # Points at the image pixels (u0 + j, v0 + i) of the grid, origin (10, 20).
    u0, v0 = 10, 20

    def point(i, j, depth):
        return [(j + u0 - CX) / FX * depth, (i + v0 - CY) / FY * depth, depth]

    p = np.array([point(0, 1, 1.103), point(0, 1, 1.09), point(1, 1, 1.2), point(1, 0, 1.0),
                  point(0, 0, 1.0), point(5, 5, 1.1)])  # fmt: skip
    got = on_background(p, bg, (u0, v0), K, tol_m=0.006)
    np.testing.assert_array_equal(got, [True, False, True, False, False, False])


def test_motion_segmenter_drops_pixels_that_stay_still_while_the_head_moves():
    """The left half of a frontal patch moves 5 mm towards the camera with the head, the right
    half stays: after a few frames only the right half is dropped; with the head still nothing
    is learnt."""
    rng = np.random.default_rng(3)
    h, w, u0, v0 = 30, 40, 20, 30
    s = SegmentSettings()
    seg = MotionSegmenter((u0, v0), (h, w), K, s)
    model_z = np.full((h, w), 1.0)
    T_model_cam0 = np.eye(4)
    T_model_cam0[:3, 3] = [0.0, 0.0, -1.0]
    T_cam_model = np.eye(4)
    T_cam_model[:3, 3] = [0.0, 0.0, 1.0]
    H, W = 120, 120
    # Still head first: no evidence either way.
    for _ in range(30):
        depth = np.zeros((H, W), np.uint16)
        depth[v0 : v0 + h, u0 : u0 + w] = np.rint(1000 + rng.normal(0, 1.5, (h, w)))
        drop = seg.update(depth, model_z, T_cam_model, T_model_cam0)
        assert not drop.any()
    moved = T_cam_model.copy()
    moved[2, 3] -= 0.005
    dropped = np.zeros((h, w), bool)
    for _ in range(15):
        depth = np.zeros((H, W), np.uint16)
        live = np.full((h, w), 1000.0)
        live[:, : w // 2] -= 5.0  # the head's half moved with it
        depth[v0 : v0 + h, u0 : u0 + w] = np.rint(live + rng.normal(0, 1.5, (h, w)))
        dropped |= seg.update(depth, model_z, moved, T_model_cam0)
    # The projection of the moved head half shifts by a fraction of a pixel; skip its border.
    assert dropped[1:-1, w // 2 + 2 : -1].all()  # the patch's own border gives no evidence
    assert not dropped[:, : w // 2 - 2].any()


def test_segment_settings_reject_bad_values():
    with pytest.raises(ValueError, match="noise_m"):
        SegmentSettings(noise_m=0.0)
    with pytest.raises(ValueError, match="drop_llr"):
        SegmentSettings(drop_llr=-1.0)


@pytest.mark.slow
def test_a_torso_that_stays_still_while_the_head_turns_does_not_pull_the_tracked_rotation():
    """A head turning 10 deg and nodding 5 deg about its neck, drifting 8 mm over 6 s, in front
    of a still torso, neck, headrest and wall (tests/bench/seated_head.py, the pseudo-real row),
    nominal Kinect v2 noise: tracked within 10 % of the same frames with every pixel that is not
    head blanked (the head alone with the very same noise, ``--blank-body``), no frame LOST.

    Today's tracker (before segment.py, ``--legacy``) fails it: 1.42 mm / 2.33 deg RMS with the
    body against 0.83 mm / 0.63 deg for the blanked frames (2.75-3.23 mm / 6.9-7.1 deg with the
    localiser before issue 28's). With segmentation 0.85 mm / 0.65 deg (seed 1; seeds 1-3: 0.1-2.4
    % above the blanked frames in mm, -0.2-2.8 % in deg; before: 1.41-1.45 mm / 2.24-2.34 deg;
    docs/head_tracking_body.md). Neither meets 0.5 mm / 0.3 deg: the head alone does not, on
    this motion and noise.
    """
    from dataclasses import replace

    from bench.seated_head import render_seated, score, track, tracker_settings

    settings = tracker_settings("nominal")
    body = render_seated("average", "nominal", seed=1, body=True)
    alone = render_seated("average", "nominal", seed=1, body=True, blank_body=True)
    got = score(track(body, settings)[1], body)
    ref = score(track(alone, settings)[1], alone)
    legacy_s = replace(settings, segment=replace(settings.segment, enabled=False))
    legacy = score(track(body, legacy_s)[1], body)
    bound_mm, bound_deg = 1.1 * ref["rms_mm"], 1.1 * ref["rms_deg"]
    assert got["lost_frames"] == 0, got
    assert got["rms_mm"] <= bound_mm and got["rms_deg"] <= bound_deg, (got, ref)
    # The check has teeth: the tracker without segmentation fails it by far.
    assert legacy["rms_deg"] > 2.0 * bound_deg, (legacy, ref)


@pytest.mark.slow
def test_on_an_exact_sensor_the_still_body_costs_nothing():
    """The same scene on the ``ideal`` profile (1 mm quantisation only): the turn is tracked
    within 0.1 mm / 0.1 deg RMS with the body in view (0.030 / 0.033 measured, the blanked
    frames 0.029 / 0.034; without segmentation 0.69 mm / 1.85 deg, 2.89 / 7.19 with the
    localiser before issue 28's: tests/bench/seated_head.py --noise ideal [--legacy])."""
    from bench.seated_head import render_seated, score, track, tracker_settings

    frames = render_seated("average", "ideal", seed=1, body=True)
    tracker, poses, _ = track(frames, tracker_settings("ideal"))
    got = score(poses, frames)
    assert got["lost_frames"] == 0 and got["rms_mm"] < 0.1 and got["rms_deg"] < 0.1, got
    # The motion found some still pixels the initial segmentation had kept, never most.
    n_model = int((tracker.reference.depth_grid_m > 0).sum())
    assert tracker.not_head is None or tracker.not_head.sum() < 0.2 * n_model
