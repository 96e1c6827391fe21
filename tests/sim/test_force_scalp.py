"""Tests of sim/scalp.py, sim/force_sensor.py and SimWorld.contact_wrench: the compliant scalp
under the coil and the flange F/T sensor."""

import numpy as np
import pytest

from tmsbot.robot import nearest
from tmsbot.schemas.force import wrench_in_frame
from tmsbot.sim.force_sensor import ForceTorqueSensor, SensorSpec
from tmsbot.sim.scalp import ScalpModel


def test_scalp_law_is_linear_then_bone_stiff_and_never_pulls():
    m = ScalpModel()
    assert m.force_n(-0.001, 0.0) == 0.0
    assert m.force_n(0.003, 0.0) == pytest.approx(3.0)
    assert m.force_n(0.003, 0.01) == pytest.approx(3.2)  # 20 N s/m at 10 mm/s
    assert m.force_n(0.007, 0.0) == pytest.approx(6.0 + 50.0)  # 1 mm into the bone
    assert m.force_n(0.0005, -0.1) == 0.0  # a fast withdrawal: the skin does not pull
    with pytest.raises(ValueError, match="stiffness_n_m"):
        ScalpModel(stiffness_n_m=-1.0)


@pytest.fixture(scope="module")
def world():
    from tmsbot.sim.world import SimWorld

    w = SimWorld(render_robot=False)
    w.enable_scalp(ScalpModel())
    yield w
    w.close()


def place_coil(world, dz_m: float) -> np.ndarray:
    """The coil on the world's target (C3, on the skin), moved ``dz_m`` along its axis."""
    T = world.T_base_head @ world.T_head_target
    T[:3, 3] += dz_m * T[:3, 2]
    world.robot.reset(nearest(T, world.robot.q(), T_flange_tool=world.T_flange_coil))
    return T


@pytest.mark.parametrize("dz_mm", [-5.0, 1.0, 3.0, 5.0])
def test_pressing_the_coil_into_the_scalp_gives_the_stated_stiffness(world, dz_mm):
    place_coil(world, dz_mm * 1e-3)
    world.scalp._last = None  # no rate from the previous placement
    c = world.contact_wrench()
    if dz_mm < 0:
        assert not c.contact and c.normal_force_n == 0.0
        np.testing.assert_allclose(c.wrench_flange, 0.0)
        return
    # The flat face on a curved scalp: the deepest point is the target's, within 0.1 mm.
    assert c.depth_m == pytest.approx(dz_mm * 1e-3, abs=1e-4)
    assert c.normal_force_n == pytest.approx(dz_mm, abs=0.1)  # 1 N/mm
    # Pushed back along the coil axis (normal within a few degrees of it).
    assert c.axial_force_n == pytest.approx(c.normal_force_n, rel=0.01)
    np.testing.assert_allclose(
        wrench_in_frame(c.wrench_flange, world.T_flange_coil), c.wrench_tool, atol=1e-9
    )


def test_the_head_moving_into_the_coil_adds_damping(world):
    place_coil(world, 0.002)
    world.scalp._last = None
    world.contact_wrench()
    world.scalp._last = (world.scalp._last[0] - 0.01, world.scalp._last[1] - 1e-4)
    c = world.contact_wrench()  # depth grew 0.1 mm in 10 ms: 10 mm/s, +0.2 N
    assert c.normal_force_n == pytest.approx(2.0 + 0.2, abs=0.1)


def test_sensor_rate_bias_noise_and_faults():
    spec = SensorSpec(rate_hz=125.0)
    sensor = ForceTorqueSensor(spec, seed=3)
    true = np.array([0.0, 0.0, -3.0, 0.01, 0.0, 0.0])
    readings = []
    for i in range(1000):  # 1 kHz polling for 1 s
        r = sensor.sample(true, i * 1e-3)
        if r is not None:
            readings.append(r)
    assert len(readings) == pytest.approx(125, abs=1)
    R = np.array(readings)
    assert np.all(np.abs(sensor.bias[:3]) <= spec.max_force_bias_n)
    np.testing.assert_allclose(R.mean(axis=0), true + sensor.bias, atol=0.02)
    assert R[:, :3].std(axis=0) == pytest.approx([spec.force_noise_n] * 3, rel=0.25)
    sensor.fault("freeze")
    a, b = sensor.sample(true, 1.0), sensor.sample(true * 2, 1.01)
    np.testing.assert_array_equal(a, b)
    sensor.fault("clear")
    before = sensor.bias[2]
    sensor.fault("bias=4")
    assert sensor.bias[2] == pytest.approx(before + 4.0)
    with pytest.raises(ValueError, match="sensor fault"):
        sensor.fault("explode")


def test_sensor_samples_on_after_its_clock_restarts():
    """The simulator's world time starts again from 0 when a tool is mounted."""
    sensor = ForceTorqueSensor(SensorSpec(rate_hz=125.0), seed=1)
    for i in range(1250):  # 10 s at 1 kHz
        sensor.sample(np.zeros(6), i * 1e-3)
    readings = [sensor.sample(np.zeros(6), i * 1e-3) for i in range(100)]  # 0.1 s, from 0
    assert sum(r is not None for r in readings) == pytest.approx(12.5, abs=1)


def test_the_contact_is_taken_with_head_and_arm_at_the_same_instant():
    """The arm steps in whole control periods, the head is posed at any time: a call between
    two periods sees both at the arm's last period (no depth error of the head's lead, no
    damping spike), and a second call at that instant keeps the damping rate."""
    from tmsbot.sim.motion import make_profile
    from tmsbot.sim.world import SimWorld

    w = SimWorld(render_robot=False, profile=make_profile("random_smooth", seed=1))
    try:
        w.enable_scalp(ScalpModel())
        place_coil(w, 0.003)
        dt = w.robot.dt
        depths = []
        for k in range(1, 40):
            w.step(k * dt)
            on_period = w.contact_wrench()
            w.step(k * dt + 0.6 * dt)  # the head moves on, the arm does not step
            between = w.contact_wrench()
            assert between.normal_force_n == pytest.approx(on_period.normal_force_n, abs=1e-12)
            depths.append(on_period.depth_m)
        assert np.ptp(depths) > 1e-5  # the head did move under the held coil
    finally:
        w.close()
