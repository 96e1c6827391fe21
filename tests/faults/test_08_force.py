"""Contact-mode faults on the live stack: a sensor that freezes, a bias step, the head pushing
into the coil. Its own stack (compliant scalp, F/T sensor, compensator in contact mode at 3 N),
not the suite's hover stack.
"""

from __future__ import annotations

import threading
import time

import pytest
from fault_stack import FaultStack, now_ns, stop_running_stacks

from tmsbot.schemas import Wrench
from tmsbot.services.motion_compensator.config import MotionCompensatorSettings
from tmsbot.sim.config import SimSettings

pytestmark = [pytest.mark.faults, pytest.mark.slow]

#: The rig's configured force limit (below the product's 10 N default, so the test judges
#: the configured value, not a constant) and the simulated sensor's noise (1 sigma, N).
LIMIT_N = 8.0
NOISE_N = SimSettings().ft_force_noise_n
#: The true force may pass the limit by the sensor's noise (3 sigma): a reading under the
#: limit can hide that much. Before, the test allowed the limit + 5 N.
ALLOWED_N = LIMIT_N + 3 * NOISE_N
assert MotionCompensatorSettings().force_limit_n > LIMIT_N


@pytest.fixture(scope="module")
def contact_rig(calibration_file, tmp_path_factory):
    stop_running_stacks()  # the suite's hover stack: two stacks would starve on two cores
    stack = FaultStack(tmp_path_factory.mktemp("force"), calibration_file, rig="faults_force")
    extra = {
        "sim": ["scalp=true"],
        "motion-compensator": [
            "target_mode=contact",
            "contact_force_n=3",
            f"force_limit_n={LIMIT_N:g}",
        ],  # fmt: skip
    }
    for spec in stack.stack.process:
        for item in extra.get(spec.name, []):
            spec.command += ["--set", item]
    forces: list[tuple[int, float]] = []
    lock = threading.Lock()

    def on_wrench(sample) -> None:
        try:
            m = Wrench.from_json(sample.payload.to_bytes())
        except Exception:  # noqa: BLE001 - never raise on zenoh's thread
            return
        with lock:
            forces.append((now_ns(), m.axial_force_n))

    try:
        stack.start()
        sub = stack.watch.session.declare_subscriber(
            f"tmsbot/{stack.rig}/sim/truth/wrench", on_wrench
        )
        stack.forces, stack.forces_lock = forces, lock
        yield stack
        sub.undeclare()
    finally:
        stack.stop()


def force_events(stack, t0_ns: int) -> list:
    return [
        e
        for _, e in stack.watch.since("safety", t0_ns)
        if e.kind == "force" and e.source == "motion_compensator"
    ]


def wait_in_contact(stack, timeout_s: float = 15.0) -> None:
    """Until the true force has been near the set force for 0.5 s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(0.5)
        t = now_ns() - int(0.5e9)
        with stack.forces_lock:
            recent = [f for s, f in stack.forces if s >= t]
        if recent and min(recent) > 1.5 and max(recent) < 4.5:
            return
    raise AssertionError("the coil did not settle on the scalp at 3 N")


def test_frozen_sensor_returns_the_coil_to_hover(contact_rig):
    stack = contact_rig
    wait_in_contact(stack)
    t0 = now_ns()
    stack.request("sensor_fault", "freeze")
    time.sleep(2.0)
    events = force_events(stack, t0)
    with stack.forces_lock:
        late = [f for s, f in stack.forces if s >= now_ns() - int(0.5e9)]
    t1 = now_ns()
    stack.request("sensor_fault", "clear")
    assert any("frozen" in e.detail and e.action == "retract" for e in events), events
    assert late and max(late) == 0.0, "the coil is still on the scalp"
    # The sensor is back: the loop re-zeroes in free air and touches again by itself.
    wait_in_contact(stack)
    resumes = [e for e in force_events(stack, t1) if e.action == "resume"]
    assert resumes and "frozen" in resumes[-1].detail, force_events(stack, t1)


def test_bias_step_returns_the_coil_to_hover(contact_rig):
    stack = contact_rig
    wait_in_contact(stack)
    t0 = now_ns()
    stack.request("sensor_fault", "bias=-4")  # reads as 4 N more push: the loop would press harder
    time.sleep(2.0)
    events = force_events(stack, t0)
    assert any("jump" in e.detail and e.action == "retract" for e in events), events
    with stack.forces_lock:
        during = [f for s, f in stack.forces if s >= t0]
    assert max(during) <= ALLOWED_N, f"true force reached {max(during):.1f} N"
    if max(during) > LIMIT_N:
        assert any("limit" in e.detail and e.action == "retract" for e in events), events
    # The new bias is zeroed away at hover: contact again at the true set force.
    wait_in_contact(stack)
    resumes = [e for e in force_events(stack, t0) if e.action == "resume"]
    assert resumes and "jump" in resumes[-1].detail, force_events(stack, t0)


def test_head_pushing_into_the_coil_backs_it_off_or_is_followed(contact_rig):
    """The head turns faster than the compensator may follow: in contact the refusal backs
    the coil off (held pressed, a head at 111 deg/s took it from 3 to 17 N in 50 ms, faster
    than the force limit can act), and the force limit is the second line: the simulated
    arm's 20 N (or bone-depth) stop must never come."""
    stack = contact_rig
    wait_in_contact(stack)
    t0 = now_ns()
    stack.request("head_motion", "sudden_turns turn_s=0.25")
    time.sleep(4.0)
    stack.request("head_motion", "breathing")
    time.sleep(1.0)
    with stack.forces_lock:
        during = [f for s, f in stack.forces if s >= t0]
    sim_stops = [
        e for _, e in stack.watch.since("safety", t0) if e.source == "sim" and e.kind == "force"
    ]
    events = force_events(stack, t0)
    assert not sim_stops, [e.detail for e in sim_stops]
    if max(during) > LIMIT_N:  # crossed: the limit's retract must have come
        assert any("limit" in e.detail and e.action == "retract" for e in events), events
    assert max(during) <= ALLOWED_N, f"true force reached {max(during):.1f} N"
