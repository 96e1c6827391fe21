"""TMS protocols: a small file or a few flags in, the planned pulse times and their checks out.

A protocol is trains of bursts of pulses: ``pulses_per_burst`` pulses at ``pulse_rate_hz``
make a burst, ``bursts_per_train`` bursts at ``burst_rate_hz`` a train, ``n_trains`` trains
start ``train_interval_s`` apart. Single pulses, rTMS and theta burst are special cases:

- single pulses every 5 s: 1 pulse a burst, bursts at 0.2 Hz, one train;
- rTMS 10 Hz, 4 s on, 26 s off: 1 pulse a burst, 40 bursts at 10 Hz, trains 30 s apart;
- iTBS (Huang et al. 2005): 3 pulses at 50 Hz a burst, bursts at 5 Hz (every 200 ms),
  10 bursts (2 s on), trains 10 s apart (8 s off), 20 trains: 600 pulses.

:func:`check_device` refuses a protocol the device cannot deliver (rate, recharge time at
the protocol's intensity, intensity) with an error naming the figure and the device's limit.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class Protocol(BaseModel):
    """One stimulation protocol (times in seconds, rates in Hz, intensity in % of the
    stimulator's maximum output, %MSO)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    name: str = Field(min_length=1, max_length=64)
    intensity_pct_mso: float = Field(gt=0.0, le=100.0)
    pulses_per_burst: int = Field(default=1, ge=1, le=10)
    #: Rate of the pulses inside a burst (unused for one pulse a burst).
    pulse_rate_hz: float = Field(default=50.0, gt=0.0, le=1000.0)
    bursts_per_train: int = Field(default=1, ge=1, le=100_000)
    burst_rate_hz: float = Field(default=1.0, gt=0.0, le=1000.0)
    n_trains: int = Field(default=1, ge=1, le=10_000)
    #: Start of one train to the start of the next (on + off time); unused for one train.
    train_interval_s: float = Field(default=0.0, ge=0.0, le=3600.0)

    @model_validator(mode="after")
    def _fits(self) -> Protocol:
        if self.pulses_per_burst > 1:
            burst_s = (self.pulses_per_burst - 1) / self.pulse_rate_hz
            if burst_s >= 1.0 / self.burst_rate_hz:
                raise ValueError(
                    f"a burst of {self.pulses_per_burst} pulses at {self.pulse_rate_hz:g} Hz "
                    f"lasts {burst_s * 1e3:.0f} ms, not shorter than the "
                    f"{1e3 / self.burst_rate_hz:.0f} ms between bursts"
                )
        if self.n_trains > 1:
            on_s = self.bursts_per_train / self.burst_rate_hz
            if self.train_interval_s < on_s:
                raise ValueError(
                    f"train_interval_s {self.train_interval_s:g} s is shorter than a train "
                    f"({self.bursts_per_train} bursts at {self.burst_rate_hz:g} Hz = {on_s:g} s)"
                )
        return self

    @property
    def n_pulses(self) -> int:
        return self.pulses_per_burst * self.bursts_per_train * self.n_trains

    @property
    def peak_rate_hz(self) -> float:
        """The fastest rate the protocol asks of the device (1 / its shortest interval)."""
        return self.pulse_rate_hz if self.pulses_per_burst > 1 else self.burst_rate_hz

    def planned_offsets_ns(self) -> np.ndarray:
        """Planned pulse times from the protocol's start, (n_pulses,) int64 ns, ascending."""
        p = np.arange(self.pulses_per_burst) * (1e9 / self.pulse_rate_hz)
        b = np.arange(self.bursts_per_train) * (1e9 / self.burst_rate_hz)
        t = np.arange(self.n_trains) * (self.train_interval_s * 1e9)
        offsets = t[:, None, None] + b[None, :, None] + p[None, None, :]
        return np.rint(offsets.ravel()).astype(np.int64)

    def position(self, index: int) -> tuple[int, int, int]:
        """(train, burst in train, pulse in burst) of pulse ``index``."""
        per_train = self.pulses_per_burst * self.bursts_per_train
        train, rest = divmod(index, per_train)
        burst, pulse = divmod(rest, self.pulses_per_burst)
        return train, burst, pulse


def single_pulses(interval_s: float, n: int, intensity_pct_mso: float) -> Protocol:
    """``n`` single pulses ``interval_s`` apart."""
    return Protocol(
        name="single",
        intensity_pct_mso=intensity_pct_mso,
        bursts_per_train=n,
        burst_rate_hz=1.0 / interval_s,
    )


def rtms(
    rate_hz: float, on_s: float, off_s: float, n_trains: int, intensity_pct_mso: float
) -> Protocol:
    """rTMS trains: pulses at ``rate_hz`` for ``on_s``, then ``off_s`` of rest."""
    return Protocol(
        name=f"rtms_{rate_hz:g}hz",
        intensity_pct_mso=intensity_pct_mso,
        bursts_per_train=round(rate_hz * on_s),
        burst_rate_hz=rate_hz,
        n_trains=n_trains,
        train_interval_s=on_s + off_s,
    )


def itbs(intensity_pct_mso: float, n_trains: int = 20) -> Protocol:
    """Intermittent theta burst: 3 pulses at 50 Hz every 200 ms, 2 s on, 8 s off (600 pulses
    with the default 20 trains)."""
    return Protocol(
        name="itbs",
        intensity_pct_mso=intensity_pct_mso,
        pulses_per_burst=3,
        pulse_rate_hz=50.0,
        bursts_per_train=10,
        burst_rate_hz=5.0,
        n_trains=n_trains,
        train_interval_s=10.0,
    )


#: Named protocols a flag can ask for (``--protocol itbs``); a file gives any other.
def named(name: str, intensity_pct_mso: float) -> Protocol:
    """A protocol by name: ``itbs``, ``rtms10`` (10 Hz, 4 s on, 26 s off, 75 trains: 3000
    pulses), ``single`` (every 5 s, 60 pulses)."""
    if name == "itbs":
        return itbs(intensity_pct_mso)
    if name == "rtms10":
        return rtms(10.0, 4.0, 26.0, 75, intensity_pct_mso)
    if name == "single":
        return single_pulses(5.0, 60, intensity_pct_mso)
    raise ValueError(f"unknown protocol {name!r}; known: itbs, rtms10, single (or a file)")


def load_protocol(path: str | Path) -> Protocol:
    """A protocol from a ``.toml`` or ``.json`` file holding :class:`Protocol`'s fields.

    Raises
    ------
    ValueError
        For another suffix, or fields that fail validation (pydantic's message).
    """
    path = Path(path)
    if path.suffix == ".toml":
        data = tomllib.loads(path.read_text())
    elif path.suffix == ".json":
        data = json.loads(path.read_text())
    else:
        raise ValueError(f"protocol file must be .toml or .json, got {path.name!r}")
    return Protocol.model_validate(data)


@dataclass(frozen=True)
class DeviceLimits:
    """What a stimulator can deliver.

    The capacitor's recharge time grows with the stored energy, which goes as the square of
    the voltage, i.e. of the intensity: ``recharge_s(I) = recharge_full_s * (I / 100)^2``.
    A pulse is possible ``max(1 / max_rate_hz, recharge_s(I))`` after the previous one.
    Intensity changes take ``intensity_up_s_per_pct`` per %MSO up and
    ``intensity_down_s_per_pct`` down (the capacitor is charged, or dumped through a
    resistor; magpy's Magstim docs: 10 ms a unit up, 100 ms a unit down).
    """

    name: str
    max_rate_hz: float
    recharge_full_s: float
    max_intensity_pct_mso: float = 100.0
    arm_delay_s: float = 1.0
    intensity_up_s_per_pct: float = 0.01
    intensity_down_s_per_pct: float = 0.1

    def min_interval_s(self, intensity_pct_mso: float) -> float:
        """Shortest interval (s) between two pulses at ``intensity_pct_mso``."""
        recharge_s = self.recharge_full_s * (intensity_pct_mso / 100.0) ** 2
        return max(1.0 / self.max_rate_hz, recharge_s)

    def intensity_change_s(self, from_pct: float, to_pct: float) -> float:
        """Time (s) the device takes to go from one intensity to another."""
        step = to_pct - from_pct
        return (
            step * self.intensity_up_s_per_pct
            if step >= 0
            else -step * (self.intensity_down_s_per_pct)
        )


def check_device(protocol: Protocol, limits: DeviceLimits) -> None:
    """Refuse a protocol the device cannot deliver.

    Raises
    ------
    ValueError
        Naming the protocol's intensity or rate and the device's limit.
    """
    p, d = protocol, limits
    if p.intensity_pct_mso > d.max_intensity_pct_mso:
        raise ValueError(
            f"protocol {p.name!r} asks {p.intensity_pct_mso:g} %MSO; {d.name} allows at most "
            f"{d.max_intensity_pct_mso:g} %MSO"
        )
    if p.peak_rate_hz > d.max_rate_hz:
        raise ValueError(
            f"protocol {p.name!r} asks {p.peak_rate_hz:g} Hz; {d.name} fires at most "
            f"{d.max_rate_hz:g} Hz"
        )
    interval_s = 1.0 / p.peak_rate_hz
    need_s = d.min_interval_s(p.intensity_pct_mso)
    if interval_s < need_s:
        raise ValueError(
            f"protocol {p.name!r} asks a pulse every {interval_s * 1e3:.1f} ms at "
            f"{p.intensity_pct_mso:g} %MSO; {d.name} recharges in {need_s * 1e3:.1f} ms at "
            f"that intensity (at most {1.0 / need_s:.1f} Hz)"
        )
