"""A 6-axis force/torque sensor at the flange: the true wrench plus bias, noise and a rate.

Stands for an external sensor (ATI Mini45 class) or a UR e-Series' built-in one read through
``getActualTCPForce``, with the payload (the coil's weight) compensated by the controller as a
UR does with its payload set: what remains is the contact wrench, a constant bias that the
consumer zeroes in free air, and white noise. Defaults: 125 Hz (the RTDE rate of a CB3 rig),
noise 0.05 N / 0.002 N m per axis (1 sigma), a bias drawn per sensor up to 2 N / 0.1 N m per
axis. Faults for the fault suite: ``freeze`` (the same sample repeated, as a dead driver
thread does), ``bias_step`` (a sudden offset, as a knocked cable or a temperature jump does).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorSpec:
    """Rate (Hz), noise (1 sigma per axis: N, N m) and the largest bias per axis (N, N m)."""

    rate_hz: float = 125.0
    force_noise_n: float = 0.05
    torque_noise_n_m: float = 0.002
    max_force_bias_n: float = 2.0
    max_torque_bias_n_m: float = 0.1


class ForceTorqueSensor:
    """Samples the true wrench at ``spec.rate_hz``.

    Parameters
    ----------
    spec : SensorSpec
    seed : int
        Seeds the bias and the noise.
    """

    def __init__(self, spec: SensorSpec | None = None, seed: int = 0) -> None:
        self.spec = spec or SensorSpec()
        if not self.spec.rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {self.spec.rate_hz}")
        self.rng = np.random.default_rng(seed)
        s = self.spec
        limits = np.array([s.max_force_bias_n] * 3 + [s.max_torque_bias_n_m] * 3)
        #: The sensor's offset (6,): force N, torque N m, flange frame.
        self.bias = self.rng.uniform(-1.0, 1.0, 6) * limits
        self._sigma = np.array([s.force_noise_n] * 3 + [s.torque_noise_n_m] * 3)
        self.frozen = False
        self._reading: np.ndarray | None = None
        self._next_t_s: float | None = None
        self.samples = 0

    def sample(self, wrench_flange: np.ndarray, t_s: float) -> np.ndarray | None:
        """A reading (6,) of the true ``wrench_flange`` (6,) at ``t_s`` (s) if a sample is due
        (one per period), else None. A frozen sensor repeats its last reading."""
        period = 1.0 / self.spec.rate_hz
        if self._next_t_s is not None and t_s < self._next_t_s - period - 1e-9:
            # The clock restarted (the simulator rebuilds its world, time from 0, on a tool
            # swap): a new schedule. Waiting for the old one left the sensor silent as long as
            # the simulator had run before the coil was mounted (6.5 s stale in a demo).
            self._next_t_s = None
        if self._next_t_s is not None and t_s < self._next_t_s - 1e-9:
            return None
        late = self._next_t_s is None or t_s > self._next_t_s + period
        self._next_t_s = t_s + period if late else self._next_t_s + period
        if not (self.frozen and self._reading is not None):
            true = np.asarray(wrench_flange, dtype=np.float64)
            self._reading = true + self.bias + self.rng.normal(0.0, 1.0, 6) * self._sigma
        self.samples += 1
        return self._reading.copy()

    def fault(self, spec: str) -> None:
        """Apply a fault: ``freeze``, ``bias=<N>`` (a step of that many newtons along the
        flange z, added to the bias) or ``clear`` (unfreeze; a bias step stays, as it would)."""
        spec = spec.strip()
        if spec == "freeze":
            self.frozen = True
        elif spec == "clear":
            self.frozen = False
        elif spec.startswith("bias="):
            try:
                step = float(spec.split("=", 1)[1])
            except ValueError:
                raise ValueError(f"bias step must be a number of newtons, got {spec!r}") from None
            if not np.isfinite(step) or abs(step) > 100:
                raise ValueError(f"bias step must be within +-100 N, got {step}")
            self.bias[2] += step
        else:
            raise ValueError(f"sensor fault must be freeze, bias=<N> or clear, got {spec!r}")
