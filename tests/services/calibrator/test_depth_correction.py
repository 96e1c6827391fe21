"""Tests for services/calibrator/depth_correction.py, services/common/depth_correction.py and
sim/depth_calibration.py: the fit, the file, the out-of-range policy, the dithered lookup
table, board samples and a simulated calibration."""

import numpy as np
import pytest

from tmsbot.services.calibrator import depth_correction as dc
from tmsbot.services.calibrator.board import find_corners
from tmsbot.services.common.depth_correction import load, save

A, P, PHI = 0.002, 0.47, 0.3  # a known wiggling curve: 2 mm, 0.47 m period


def wiggle(z):
    return A * np.sin(2 * np.pi * np.asarray(z) / P + PHI)


def synthetic(n=400_000, lo=0.6, hi=1.6, sigma=0.0015, seed=0):
    """(measured, true) (n,) m: uniform true depth, wiggling, Gaussian noise, whole mm."""
    rng = np.random.default_rng(seed)
    true = rng.uniform(lo, hi, n)
    measured = np.rint((true + wiggle(true) + sigma * rng.standard_normal(n)) * 1e3) * 1e-3
    return measured, true


@pytest.fixture(scope="module")
def fitted():
    return dc.fit_depth_correction(*synthetic(), "cam-7", z_range_m=(0.6, 1.6))


def test_fit_recovers_a_known_wiggling_curve(fitted):
    z = np.linspace(0.6, 1.6, 1001)
    err = fitted.bias_m(z) - wiggle(z)
    # Amplitude residual: 2 mm of wiggling recovered to within 0.05 mm everywhere in range.
    assert np.abs(err).max() < 5e-5, np.abs(err).max()
    assert fitted.camera_id == "cam-7" and (fitted.z_min_m, fitted.z_max_m) == (0.6, 1.6)
    f = fitted.fit
    assert f["bias_rms_before_mm"] == pytest.approx(1e3 * A / np.sqrt(2), rel=0.05)
    assert f["bias_rms_after_mm"] < 0.05 and f["rms_after_mm"] == pytest.approx(1.53, abs=0.05)
    # Correcting a measured depth gives the true one back (the fixed point of z = m - b(z)).
    np.testing.assert_allclose(fitted.correct_m(z + wiggle(z)), z, atol=5e-5)


def test_fit_refuses_a_range_it_has_no_samples_for():
    m, t = synthetic(50_000)
    keep = (t < 0.9) | (t > 1.1)  # a 20 cm gap
    with pytest.raises(ValueError, match="not covered"):
        dc.fit_depth_correction(m[keep], t[keep], "cam")
    with pytest.raises(ValueError, match="too few"):
        dc.fit_depth_correction(m[:10], t[:10], "cam")


def test_outside_the_calibrated_range_is_refused_clamped_kept_or_dropped(fitted):
    with pytest.raises(ValueError, match="calibrated range"):
        fitted.bias_m(1.7)
    with pytest.raises(ValueError, match="calibrated range"):
        fitted.bias_m([1.0, 0.55])
    far, near = np.array([1.8]), np.array([0.5])
    clamp = fitted  # the default policy
    assert clamp.outside == "clamp"
    assert clamp.correct_m(far)[0] == pytest.approx(1.8 - fitted.bias_m(1.6), abs=1e-9)
    assert clamp.correct_m(near)[0] == pytest.approx(0.5 - fitted.bias_m(0.6), abs=1e-9)
    assert fitted.with_outside("raw").correct_m(far)[0] == 1.8
    assert fitted.with_outside("drop").correct_m(far)[0] == 0.0
    img = np.array([[0, 500, 1000, 1800]], np.uint16)
    assert fitted.with_outside("raw").apply_mm(img)[0, 3] == 1800
    np.testing.assert_array_equal(fitted.with_outside("drop").apply_mm(img)[0, [0, 1, 3]], 0)
    assert fitted.apply_mm(img)[0, 0] == 0  # no measurement stays none
    assert np.isnan(fitted.with_outside("drop").apply_m(np.array([1.8]))[0])
    with pytest.raises(ValueError, match="outside"):
        fitted.with_outside("extrapolate")


def test_lookup_table_is_dithered_so_a_patch_averages_to_the_exact_correction(fitted):
    raw = np.arange(900, 1300, 7)
    exact_mm = fitted.correct_m(raw * 1e-3) * 1e3
    for r, want in zip(raw, exact_mm, strict=True):
        patch = fitted.apply_mm(np.full((8, 8), r, np.uint16))
        assert abs(patch.mean() - want) <= 1 / 32 + 1e-9, (r, patch.mean(), want)
        # Rounded to the nearest mm instead, the error would be up to 0.5 mm:
        assert np.abs(patch.astype(float) - want).max() < 1.0
    # The pattern is fixed in the image: a rectangle at (u0, v0) gets the same values.
    img = np.full((12, 16), 1100, np.uint16)
    np.testing.assert_array_equal(fitted.apply_mm(img[5:, 3:], 3, 5), fitted.apply_mm(img)[5:, 3:])
    with pytest.raises(ValueError, match="uint16"):
        fitted.apply_mm(img.astype(np.int32))


def test_file_round_trip_keeps_camera_range_and_curve(tmp_path, fitted):
    path = save(tmp_path / "sub" / "depth.json", fitted)
    back = load(path)
    assert back.camera_id == "cam-7" and back.outside == "clamp" and back.fit == fitted.fit
    z = np.linspace(0.6, 1.6, 101)
    np.testing.assert_array_equal(back.bias_m(z), fitted.bias_m(z))
    (tmp_path / "other.json").write_text('{"format": "tmsbot-calibration", "format_version": 1}')
    with pytest.raises(ValueError, match="not a tmsbot-depth-correction"):
        load(tmp_path / "other.json")


def _board_view(noise, T, seed=5, frames=4):
    from tmsbot.services.calibrator import board as bd
    from tmsbot.sim.depth_calibration import DEPTH_BOARD
    from tmsbot.sim.kinect import DepthRenderer, Intrinsics

    cols, rows, sq, mg = DEPTH_BOARD
    r = DepthRenderer(Intrinsics(), noise, seed=seed)
    r.add_plane_board("board", cols, rows, sq, mg)
    r.set_pose("board", T)
    fr = [r.render(np.eye(4)) for _ in range(frames)]
    return fr, bd.Checkerboard(cols - 1, rows - 1, sq), Intrinsics().matrix()


def _facing(z, tilt_deg=(10.0, -15.0)):
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = np.diag([1.0, -1.0, -1.0]) @ Rotation.from_euler("xy", tilt_deg, True).as_matrix()
    T[:3, 3] = [0.03, -0.02, z]
    return T


def test_board_samples_give_true_depth_from_the_corners_alone():
    """On an exact sensor the board's true depth from its corners matches the renderer's truth
    to 1 mm at 1.05 m (the pose is from PnP on the corners: no depth); on ``nominal`` the
    samples' mean residual is the profile's wiggling at that depth."""
    from tmsbot.sim.kinect_noise import sensor_profile

    T = _facing(1.05)
    frames, board, K = _board_view("ideal", T)
    got = dc.board_depth_samples(
        np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames]), K, board
    )
    assert not isinstance(got, str), got
    truth = frames[0].truth_depth_m
    ir = np.mean([f.ir for f in frames], axis=0)
    uv = dc.refine_corners(ir, find_corners(ir, board))
    mask = dc.board_interior_mask(uv, board, truth.shape)
    assert mask.sum() > 5000 and np.all(truth[mask] > 0)
    assert len(got.measured_m) == 4 * mask.sum()  # every frame's every interior pixel
    np.testing.assert_allclose(got.true_m[: mask.sum()], truth[mask], atol=1e-3)
    frames, board, K = _board_view("nominal", T)
    got = dc.board_depth_samples(
        np.stack([f.ir for f in frames]), np.stack([f.depth_mm for f in frames]), K, board
    )
    want = sensor_profile("nominal").wiggle_m(got.true_m).mean()
    assert abs(want) > 1e-3  # this depth is near a crest of the 2 mm wiggling
    assert np.mean(got.measured_m - got.true_m) == pytest.approx(want, abs=6e-4)
    blank = dc.board_depth_samples(np.zeros((48, 64)), np.zeros((48, 64), np.uint16), K, board)
    assert isinstance(blank, str) and blank.startswith("not_found")


@pytest.mark.slow
def test_simulated_board_calibration_removes_most_of_the_wiggling():
    """A board rendered with ``nominal`` noise (2 mm wiggling) at 0.55-1.65 m gives a
    correction that, on new views of the board (another seed), leaves a systematic depth
    error far below the wiggling's amplitude."""
    from tmsbot.sim.depth_calibration import calibrate_depth_sim
    from tmsbot.sim.kinect_noise import sensor_profile

    corr, report = calibrate_depth_sim("nominal", n_views=60, frames_per_view=2, seed=77)
    assert report["views_used"] >= 55
    assert corr.z_min_m < 0.6 and corr.z_max_m > 1.6
    z = np.linspace(0.6, 1.6, 501)
    err = corr.bias_m(z) - sensor_profile("nominal").wiggle_m(z)
    assert np.sqrt(np.mean(err**2)) < 0.5e-3, np.sqrt(np.mean(err**2))  # of 2 mm amplitude
    for depth in (0.75, 1.0, 1.3, 1.5):
        frames, board, K = _board_view("nominal", _facing(depth, (-8.0, 12.0)), seed=123)
        truth = frames[0].truth_depth_m.astype(np.float64)
        raw, fixed = [], []
        for f in frames:
            ok = (f.depth_mm > 0) & (f.object_ids == 0)
            raw.append(f.depth_mm[ok] * 1e-3 - truth[ok])
            fixed.append(corr.apply_mm(f.depth_mm)[ok] * 1e-3 - truth[ok])
        before, after = np.mean(np.concatenate(raw)), np.mean(np.concatenate(fixed))
        wig = np.mean(sensor_profile("nominal").wiggle_m(truth[truth > 0]))
        assert before == pytest.approx(wig, abs=3e-4)
        assert abs(after) < 0.5e-3, (depth, before, after)


def test_cli_depth_sim_writes_a_file_the_camera_reads(tmp_path):
    import json

    from typer.testing import CliRunner

    from tmsbot.services.calibrator.cli import calibrate_app
    from tmsbot.services.camera.node import load_correction

    out = tmp_path / "depth.json"
    args = ["depth-sim", str(out), "--views", "16", "--frames", "1", "--z-min-m", "0.8"]
    res = CliRunner().invoke(calibrate_app, [*args, "--z-max-m", "1.2", "--camera-id", "k2"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout[res.stdout.index("{") :])
    assert summary["views_used"] >= 14 and summary["camera_id"] == "k2"
    corr = load_correction(out)
    assert corr.camera_id == "k2" and corr.z_min_m < 0.8 < 1.2 < corr.z_max_m
    bad = ["depth-sim", str(tmp_path / "x.json"), "--views", "1", "--outside", "extrapolate"]
    res = CliRunner().invoke(calibrate_app, bad)
    assert res.exit_code == 1 and "depth calibration failed" in res.output
    assert not (tmp_path / "x.json").exists()


def test_live_depth_command_calibrates_from_camera_frames(
    tmp_path, listen_settings, port, processes
):
    """``tmsbot calibrate depth`` on camera/ir and camera/depth: a board held still at one of
    six distances (0.8-1.3 m, 1.2 s each in turn; rendered with ``nominal`` noise, published
    as a camera would) gives a file for the frames' camera whose curve follows the wiggling
    over the range its views spanned."""
    import asyncio
    import json

    from tmsbot.schemas import CameraIntrinsics, DepthFrame, Header, InfraredFrame, now_ns
    from tmsbot.services.bus import Bus
    from tmsbot.sim.kinect_noise import sensor_profile

    intr = CameraIntrinsics(
        width=512, height=424, fx=365.0, fy=365.0, cx=255.5, cy=211.5, camera_id="live-k2"
    )
    steps = []
    for i, z in enumerate(np.linspace(0.8, 1.3, 6)):
        frames, _, _ = _board_view("nominal", _facing(z, (12.0 - 5 * i, 8.0)), seed=i, frames=2)
        steps.append([(f.ir, f.depth_mm) for f in frames])
    out = tmp_path / "live.json"

    async def main():
        async with Bus(listen_settings, "test") as bus:
            ir_pub = bus.publisher("camera/ir")
            depth_pub = bus.publisher("camera/depth")
            proc = processes.tmsbot(
                "calibrate", "depth", str(out), "--views", "6", "--frames", "2",
                "--interval-s", "0.6", "--knot-spacing-m", "0.1",
                "--set", "board_cols_inner=8", "--set", "board_rows_inner=6",
                "--set", "board_square_m=0.06", "-e", f"tcp/127.0.0.1:{port}",
            )  # fmt: skip
            seq, t0 = 0, asyncio.get_running_loop().time()
            while proc.poll() is None and asyncio.get_running_loop().time() - t0 < 60:
                step = steps[int((asyncio.get_running_loop().time() - t0) / 1.2) % 6]
                ir, depth = step[seq % 2]
                header = Header(stamp_ns=now_ns(), seq=seq, frame_id="cam")
                ir_pub.put_raw(InfraredFrame.from_array(header, ir).to_json())
                depth_pub.put_raw(DepthFrame.from_array(header, depth, intrinsics=intr).to_json())
                seq += 1
                await asyncio.sleep(0.033)
            return proc

    proc = asyncio.run(main())
    log = proc.stdout.read().decode()
    assert proc.wait(timeout=10) == 0, log
    summary = json.loads(log[log.index("{") :])
    assert summary["camera_id"] == "live-k2" and summary["views_used"] == 6
    corr = load(out)
    assert corr.z_max_m - corr.z_min_m > 0.25  # 6 views of 6 distances (a few seen twice)
    z = np.linspace(corr.z_min_m, corr.z_max_m, 41)
    err = corr.bias_m(z) - sensor_profile("nominal").wiggle_m(z)
    assert np.sqrt(np.mean((err - err.mean()) ** 2)) < 0.6e-3, err
