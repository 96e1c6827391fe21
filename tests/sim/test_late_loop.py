"""The simulator's arm sees every servo set-point at the time it arrived, even when the
simulator's loop ran late (sim/node.py ``_advance``)."""

import time

import numpy as np

from tmsbot.schemas import Header, ServoCommand
from tmsbot.sim.config import SimSettings
from tmsbot.sim.node import SimService
from tmsbot.sim.world import Q_HOME

PERIOD_S = 0.008
SPEED = np.array([0.0, 0.0, 0.0, 0.3, 0.5, -0.4])  # rad/s, a wrist turning with the head


class Queued:
    """Stands for the bus's queued subscription: set-points with their receive times."""

    def __init__(self) -> None:
        self.items: list[tuple[ServoCommand, int]] = []

    def drain(self):
        items, self.items = self.items, []
        return items


def stream(sim: SimService, t0_s: float, k0: int, n: int, late_s: float) -> np.ndarray:
    """Queue set-points ``k0 .. k0 + n - 1`` of a stream moving at SPEED, set-point k received
    at world time ``t0_s + k * PERIOD_S``, then advance once ``late_s`` after the last: one
    late tick for them all. Returns the joint velocities then (6,) rad/s."""
    wall0 = time.time_ns() - int((sim._world_time() - t0_s) * 1e9)
    for k in range(k0, k0 + n):
        t = k * PERIOD_S
        sim.servo.items.append(
            (
                ServoCommand(
                    header=Header(stamp_ns=wall0 + int(t * 1e9), seq=k, frame_id="joints"),
                    position_rad=tuple(Q_HOME + SPEED * (t + PERIOD_S)),
                    velocity_rad_s=tuple(SPEED),
                ),
                wall0 + int(t * 1e9),
            )
        )
    end_s = t0_s + (k0 + n - 1) * PERIOD_S + late_s
    while sim._world_time() < end_s:
        time.sleep(0.001)
    sim._advance()
    return sim.world.robot.qd()


def test_a_late_loop_keeps_the_set_point_stream_moving():
    """Six set-points arrive while the loop is stalled 45 ms: applied at their arrival times the
    arm keeps moving with the stream. Applied at once (as the newest alone was before), the arm
    ran the stall's periods on one set-point, dropped its velocity and braked."""
    sim = SimService(SimSettings(), bus=None)
    sim.world = sim._build_world("coil", q0=Q_HOME)
    sim._origin = time.monotonic()
    sim.servo = Queued()
    # The stream for 0.2 s, advanced every period, then one stalled stretch of six set-points.
    t0 = sim._world_time()
    sim.world.step(t0)
    for k in range(25):
        stream(sim, t0, k, 1, late_s=0.0)
    qd = stream(sim, t0, 25, 6, late_s=0.005)
    q_expected = Q_HOME + SPEED * (31 * PERIOD_S)
    np.testing.assert_allclose(qd, SPEED, atol=0.05)
    # On the stream's path (within a period's travel and the feed-forward's lag).
    assert np.abs(sim.world.robot.q() - q_expected).max() < 0.02
    sim.world.close()
