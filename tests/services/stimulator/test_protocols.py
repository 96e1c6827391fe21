"""Tests of services/stimulator/protocols.py: schedules, files, device checks."""

import json

import numpy as np
import pytest
from pydantic import ValidationError

from tmsbot.services.stimulator import protocols
from tmsbot.services.stimulator.device import MAGSTIM_200, SIM
from tmsbot.services.stimulator.protocols import Protocol, check_device, load_protocol


def test_itbs_is_600_pulses_in_bursts_of_three_at_50_hz():
    p = protocols.itbs(50.0)
    t_s = p.planned_offsets_ns() / 1e9
    assert p.n_pulses == 600 and t_s.size == 600
    np.testing.assert_allclose(t_s[:4], [0.0, 0.02, 0.04, 0.2], atol=1e-9)
    # 10 bursts of 3 in a train: the 30th pulse is the last of the first train (1.84 s).
    np.testing.assert_allclose(t_s[29], 1.84, atol=1e-9)
    np.testing.assert_allclose(t_s[30], 10.0, atol=1e-9)
    np.testing.assert_allclose(t_s[-1], 190.0 + 1.84, atol=1e-9)
    assert p.position(31) == (1, 0, 1)
    assert np.all(np.diff(t_s) > 0)


def test_rtms_and_single_pulses():
    r = protocols.rtms(10.0, 4.0, 26.0, 3, 60.0)
    t_s = r.planned_offsets_ns() / 1e9
    assert r.n_pulses == 120
    np.testing.assert_allclose(np.diff(t_s[:40]), 0.1, atol=1e-9)
    np.testing.assert_allclose(t_s[40] - t_s[39], 26.1, atol=1e-9)  # 3.9 s + 26.1 s = 30 s
    s = protocols.single_pulses(5.0, 4, 40.0)
    np.testing.assert_allclose(s.planned_offsets_ns() / 1e9, [0, 5, 10, 15], atol=1e-9)


def test_protocol_refuses_a_burst_longer_than_its_period_and_overlapping_trains():
    with pytest.raises(ValidationError, match="not shorter than"):
        Protocol(
            name="x", intensity_pct_mso=50, pulses_per_burst=5, pulse_rate_hz=20, burst_rate_hz=5
        )
    with pytest.raises(ValidationError, match="shorter than a train"):
        Protocol(
            name="x",
            intensity_pct_mso=50,
            bursts_per_train=40,
            burst_rate_hz=10,
            n_trains=2,
            train_interval_s=3.0,
        )
    with pytest.raises(ValidationError, match="less than or equal to 100"):
        Protocol(name="x", intensity_pct_mso=120)


def test_protocol_files_load_from_toml_and_json(tmp_path):
    toml = tmp_path / "p.toml"
    toml.write_text(
        'name = "tbs"\nintensity_pct_mso = 45\npulses_per_burst = 3\npulse_rate_hz = 50\n'
        "bursts_per_train = 10\nburst_rate_hz = 5\nn_trains = 20\ntrain_interval_s = 10\n"
    )
    assert load_protocol(toml).model_dump() == {**protocols.itbs(45).model_dump(), "name": "tbs"}
    js = tmp_path / "p.json"
    js.write_text(json.dumps(protocols.rtms(10, 4, 26, 2, 60).model_dump()))
    assert load_protocol(js) == protocols.rtms(10, 4, 26, 2, 60)
    with pytest.raises(ValueError, match=r"\.toml or \.json"):
        load_protocol(tmp_path / "p.yaml")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"name": "x", "intensity_pct_mso": 50, "rate": 3}))
    with pytest.raises(ValidationError, match="rate"):
        load_protocol(bad)


def test_device_check_refuses_rate_recharge_and_intensity_with_figures():
    check_device(protocols.itbs(60.0), SIM)  # 20 ms at 60 %MSO: 9 ms recharge
    with pytest.raises(ValueError, match=r"recharges in 22\.6 ms at that intensity"):
        check_device(protocols.itbs(95.0), SIM)
    with pytest.raises(ValueError, match="asks 50 Hz; Magstim 200.* at most 1 Hz"):
        check_device(protocols.itbs(50.0), MAGSTIM_200)
    fast = Protocol(name="fast", intensity_pct_mso=10, bursts_per_train=10, burst_rate_hz=200)
    with pytest.raises(ValueError, match="asks 200 Hz"):
        check_device(fast, SIM)
    low_cap = protocols.DeviceLimits(
        "capped", max_rate_hz=100, recharge_full_s=0.01, max_intensity_pct_mso=80
    )
    with pytest.raises(ValueError, match="asks 90 %MSO; capped allows at most 80"):
        check_device(protocols.single_pulses(5, 3, 90), low_cap)


def test_named_protocols():
    assert protocols.named("itbs", 50).n_pulses == 600
    assert protocols.named("rtms10", 50).n_pulses == 3000
    with pytest.raises(ValueError, match="unknown protocol 'ctbs'"):
        protocols.named("ctbs", 50)
