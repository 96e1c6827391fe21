"""Tests of services/calibrator/result_file.py: round trip, pairs files, version check."""

import json

import numpy as np
import pytest

from tmsbot.services.calibrator import handeye, result_file

from support import synthetic_pairs


def make_result(tmp_path):
    M, N, _, _ = synthetic_pairs()
    he = handeye.calibrate(M, N)
    msg = result_file.calibration_result(
        he,
        stamp_ns=1_700_000_000_000_000_000,
        created_iso="2023-11-14T22:13:20+00:00",
        robot_id="ur5-test",
        camera_id="kinect-test",
        version=3,
        data_file=str(tmp_path / "cal.json"),
    )
    pairs = result_file.PosePairs(
        M=M,
        N=N,
        diagnostics=[{"attempt": 0, "status": "ok", "rms_mm": None}],
        K=np.array([[365.0, 0, 255.5], [0, 365.0, 211.5], [0, 0, 1]]),
        dist=np.zeros(5),
        board={"cols_inner": 7, "rows_inner": 5, "square_m": 0.03},
        N_cov=np.broadcast_to(np.diag([0.1, 0.1, 1.0, 1e-6, 1e-6, 1e-7]), (20, 6, 6)),
    )
    return he, msg, pairs


def test_round_trip(tmp_path):
    he, msg, pairs = make_result(tmp_path)
    path = result_file.save(tmp_path / "sub" / "cal.json", msg, pairs)
    loaded, loaded_pairs = result_file.load(path)
    assert loaded == msg
    np.testing.assert_allclose(loaded.T_base_cam.to_matrix(), he.Y, atol=1e-12)
    np.testing.assert_array_equal(loaded_pairs.M, pairs.M)
    np.testing.assert_array_equal(loaded_pairs.N, pairs.N)
    np.testing.assert_array_equal(loaded_pairs.K, pairs.K)
    np.testing.assert_array_equal(loaded_pairs.N_cov, pairs.N_cov)
    assert loaded_pairs.diagnostics == pairs.diagnostics
    assert loaded_pairs.board == pairs.board
    assert loaded.version == 3 and loaded.n_poses == 20
    # fitted on all 20 poses; each of them held out once (k-fold)
    assert loaded.test.n == 20 and loaded.train.n == 20
    assert loaded.test.rms_mm > loaded.train.rms_mm
    assert loaded.method == f"qr24+ml({he.noise_family})"
    # the pairs of a calibration file can be read as pairs too
    np.testing.assert_array_equal(result_file.load_pairs(path).M, pairs.M)
    # no temporary file is left behind
    assert [p.name for p in path.parent.iterdir()] == ["cal.json"]


def test_pairs_file_round_trip(tmp_path):
    _, _, pairs = make_result(tmp_path)
    path = result_file.save_pairs(tmp_path / "run.pairs.json", pairs)
    back = result_file.load_pairs(path)
    np.testing.assert_array_equal(back.N, pairs.N)
    with pytest.raises(ValueError, match="not a tmsbot-calibration file"):
        result_file.load(path)


def test_unknown_version_is_refused(tmp_path):
    _, msg, pairs = make_result(tmp_path)
    path = result_file.save(tmp_path / "cal.json", msg, pairs)
    obj = json.loads(path.read_text())
    obj["format_version"] = 7
    path.write_text(json.dumps(obj))
    with pytest.raises(ValueError, match="format_version 7; this tmsbot reads format_version 1"):
        result_file.load(path)


def test_bad_files_say_what_is_wrong(tmp_path):
    _, msg, pairs = make_result(tmp_path)
    path = tmp_path / "x.json"
    path.write_text("{not json")
    with pytest.raises(ValueError, match="is not JSON"):
        result_file.load(path)
    path.write_text(json.dumps({"format": "something-else", "format_version": 1}))
    with pytest.raises(ValueError, match="format 'something-else'"):
        result_file.load(path)
    good = result_file.save(tmp_path / "cal.json", msg, pairs)
    obj = json.loads(good.read_text())
    obj["result"]["T_base_cam"]["orientation_xyzw"] = [0, 0, 0, 2.0]
    path.write_text(json.dumps(obj))
    with pytest.raises(ValueError, match="invalid calibration result"):
        result_file.load(path)
    with pytest.raises(FileNotFoundError):
        result_file.load(tmp_path / "missing.json")


def test_pose_pairs_validate_shapes():
    with pytest.raises(ValueError, match=r"M must be \(n, 4, 4\), got \(3, 3, 4\)"):
        result_file.PosePairs(M=np.zeros((3, 3, 4)), N=np.zeros((3, 4, 4)))
    with pytest.raises(ValueError, match="same shape"):
        result_file.PosePairs(M=np.zeros((3, 4, 4)), N=np.zeros((2, 4, 4)))
