"""Head motion profiles: pure functions of time giving the head's pose relative to its base pose.

A profile's ``pose(t_s)`` returns ``T_head0_head(t)``, a (4, 4) transform relative to the base
pose, so the world places the head at ``T_world_head(t) = T_world_head0 @ profile.pose(t)``.
Rotations are about the head-frame origin (the head centre). Every profile honours a maximum
linear speed of the head origin (m/s) and a maximum angular speed (rad/s): amplitudes (or, for
turns and recorded files, the time scale) are reduced when the nominal motion would exceed them.
``peak_speeds`` measures both numerically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

DEFAULT_MAX_SPEED_M_S = 0.030
DEFAULT_MAX_ANGULAR_SPEED_RAD_S = np.radians(30.0)


class Profile(Protocol):
    """Anything with ``pose(t_s) -> (4, 4)`` relative head pose."""

    def pose(self, t_s: float) -> np.ndarray: ...


def _transform(rotvec: np.ndarray, translation: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


def _check_limits(max_speed_m_s: float, max_angular_speed_rad_s: float) -> None:
    if not (np.isfinite(max_speed_m_s) and max_speed_m_s >= 0.0):
        raise ValueError(f"max_speed_m_s must be finite and >= 0, got {max_speed_m_s}")
    if not (np.isfinite(max_angular_speed_rad_s) and max_angular_speed_rad_s >= 0.0):
        raise ValueError(
            f"max_angular_speed_rad_s must be finite and >= 0, got {max_angular_speed_rad_s}"
        )


def peak_speeds(profile: Profile, t_end_s: float, dt_s: float = 1e-3) -> tuple[float, float]:
    """Peak linear (m/s) and angular (rad/s) speed of a profile on [0, t_end_s], by differences.

    The linear speed is that of the head origin; the angular speed is the rotation angle of
    ``R(t)^T R(t + dt)`` over ``dt``.
    """
    ts = np.arange(0.0, t_end_s + dt_s, dt_s)
    poses = np.stack([profile.pose(float(t)) for t in ts])
    v = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1) / dt_s
    rel = np.einsum("nji,njk->nik", poses[:-1, :3, :3], poses[1:, :3, :3])
    cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    w = np.arccos(cos) / dt_s
    return float(v.max()), float(w.max())


@dataclass(frozen=True)
class Still:
    """No motion."""

    def pose(self, t_s: float) -> np.ndarray:
        return np.eye(4)


@dataclass(frozen=True)
class Drift:
    """Constant slow velocity: translation ``velocity_m_s`` (3,) and rotation ``omega_rad_s`` (3,).

    Speeds above the limits are scaled down to them.
    """

    velocity_m_s: tuple[float, float, float] = (0.0010, 0.0006, -0.0004)
    omega_rad_s: tuple[float, float, float] = (0.0, 0.0, float(np.radians(0.3)))
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)

    def _scaled(self) -> tuple[np.ndarray, np.ndarray]:
        v = np.asarray(self.velocity_m_s, dtype=float)
        w = np.asarray(self.omega_rad_s, dtype=float)
        if np.linalg.norm(v) > self.max_speed_m_s:
            v = v * self.max_speed_m_s / np.linalg.norm(v)
        if np.linalg.norm(w) > self.max_angular_speed_rad_s:
            w = w * self.max_angular_speed_rad_s / np.linalg.norm(w)
        return v, w

    def pose(self, t_s: float) -> np.ndarray:
        v, w = self._scaled()
        return _transform(w * t_s, v * t_s)


@dataclass(frozen=True)
class Breathing:
    """Breathing sway: sinusoidal translation (mostly up/down) plus a small nod.

    Parameters are the frequency (Hz), the translation amplitude vector (m) and the pitch
    amplitude (rad, about the head's y axis).
    """

    frequency_hz: float = 0.25
    amplitude_m: tuple[float, float, float] = (0.0008, 0.0, 0.0025)
    pitch_amplitude_rad: float = float(np.radians(0.3))
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)

    def pose(self, t_s: float) -> np.ndarray:
        w = 2.0 * np.pi * self.frequency_hz
        a = np.asarray(self.amplitude_m, dtype=float)
        pitch = self.pitch_amplitude_rad
        a_scale = min(1.0, self.max_speed_m_s / max(w * np.linalg.norm(a), 1e-300))
        p_scale = min(1.0, self.max_angular_speed_rad_s / max(w * abs(pitch), 1e-300))
        s = np.sin(w * t_s)
        return _transform(np.array([0.0, pitch * p_scale * s, 0.0]), a * a_scale * s)


def _smootherstep(x: np.ndarray | float) -> np.ndarray | float:
    """Quintic 0->1 ease with zero velocity and acceleration at both ends; peak slope 15/8."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


_PEAK_SLOPE = 15.0 / 8.0


@dataclass(frozen=True)
class Shift:
    """One move of the head by ``(dx_m, dy_m, dz_m)`` (head frame) over ``duration_s``, a
    quintic ease, then still: a patient who settles elsewhere (e.g. while the camera stalls).

    The duration is stretched when the move would exceed the speed limit.
    """

    dx_m: float = 0.04
    dy_m: float = 0.0
    dz_m: float = 0.0
    duration_s: float = 4.0
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)
        if not (np.isfinite(self.duration_s) and self.duration_s > 0):
            raise ValueError(f"duration_s must be finite and > 0, got {self.duration_s}")

    def pose(self, t_s: float) -> np.ndarray:
        d = np.array([self.dx_m, self.dy_m, self.dz_m], dtype=float)
        duration_s = max(self.duration_s, _PEAK_SLOPE * np.linalg.norm(d) / self.max_speed_m_s)
        return _transform(np.zeros(3), d * _smootherstep(t_s / duration_s))


@dataclass(frozen=True)
class SuddenTurns:
    """Hold, then turn quickly to the next orientation in a repeating cycle.

    The cycle visits ``angles_deg`` about ``axes`` (head-frame axis per step, e.g. yaw = z) with
    a quintic ease of ``turn_s`` seconds, holding ``hold_s`` between turns; every orientation is
    an absolute rotation from the base pose. A small forward shift (``lean_m`` per radian of the
    rotation) mimics the neck pivot. If a turn's peak angular (or linear) speed would exceed
    the limit its duration is stretched until it does not.
    """

    angles_deg: tuple[float, ...] = (18.0, 0.0, -18.0, 0.0, 15.0, 0.0)
    axes: tuple[str, ...] = ("z", "z", "z", "z", "y", "y")
    turn_s: float = 0.7
    hold_s: float = 1.5
    lean_m: float = 0.02
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S
    _rotvecs: np.ndarray = field(init=False, repr=False, compare=False)
    _durations: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)
        if len(self.angles_deg) != len(self.axes) or not self.angles_deg:
            raise ValueError("angles_deg and axes must be non-empty and of equal length")
        unit = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}
        for a in self.axes:
            if a not in unit:
                raise ValueError(f"axes must be 'x', 'y' or 'z', got {a!r}")
        rv = np.array(
            [
                np.radians(g) * np.asarray(unit[a])
                for g, a in zip(self.angles_deg, self.axes, strict=True)
            ]
        )
        durations = []
        for i, b in enumerate(rv):
            # The first turn starts from the base pose in the first cycle, from the last
            # orientation afterwards: size it for both.
            starts = (np.zeros(3), rv[-1]) if i == 0 else (rv[i - 1],)
            need = 0.0
            for a in starts:
                angle = (Rotation.from_rotvec(a).inv() * Rotation.from_rotvec(b)).magnitude()
                lin = self.lean_m * abs(np.linalg.norm(b) - np.linalg.norm(a))
                need = max(
                    need,
                    _PEAK_SLOPE * angle / max(self.max_angular_speed_rad_s, 1e-300),
                    _PEAK_SLOPE * lin / max(self.max_speed_m_s, 1e-300),
                )
            # 2 % margin for the discrete peak of the eased slerp.
            durations.append(max(self.turn_s, 1.02 * need))
        object.__setattr__(self, "_rotvecs", rv)
        object.__setattr__(self, "_durations", np.array(durations))

    def pose(self, t_s: float) -> np.ndarray:
        n = len(self._rotvecs)
        period = float(np.sum(self._durations)) + n * self.hold_s
        t = float(t_s) % period if t_s >= 0.0 else 0.0
        start = np.zeros(3) if t_s < period else self._rotvecs[-1]
        for i in range(n):
            if t < self.hold_s:
                return self._at(start, start, 0.0)
            t -= self.hold_s
            if t < self._durations[i]:
                return self._at(
                    start, self._rotvecs[i], float(_smootherstep(t / self._durations[i]))
                )
            t -= self._durations[i]
            start = self._rotvecs[i]
        return self._at(start, start, 0.0)

    def _at(self, a: np.ndarray, b: np.ndarray, s: float) -> np.ndarray:
        ra, rb = Rotation.from_rotvec(a), Rotation.from_rotvec(b)
        r = ra * Rotation.from_rotvec(s * (ra.inv() * rb).as_rotvec())
        magnitude = (1.0 - s) * np.linalg.norm(a) + s * np.linalg.norm(b)
        T = np.eye(4)
        T[:3, :3] = r.as_matrix()
        T[:3, 3] = [self.lean_m * magnitude, 0.0, 0.0]
        return T


@dataclass(frozen=True)
class RandomSmooth:
    """Bounded smooth random motion: per axis a sum of sinusoids with random frequencies/phases.

    Translation per axis is bounded by ``translation_m`` and the rotation vector per axis by
    ``rotation_rad``; amplitudes are then scaled so that an analytic bound on the speed (sum of
    amplitude * angular frequency, and ``|omega| <= |d rotvec / dt|``) stays within the limits.
    """

    seed: int = 0
    translation_m: float = 0.010
    rotation_rad: float = float(np.radians(8.0))
    frequency_range_hz: tuple[float, float] = (0.05, 0.4)
    n_components: int = 4
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S
    _amp: np.ndarray = field(init=False, repr=False, compare=False)
    _omega: np.ndarray = field(init=False, repr=False, compare=False)
    _phase: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)
        if self.n_components < 1:
            raise ValueError(f"n_components must be >= 1, got {self.n_components}")
        lo, hi = self.frequency_range_hz
        if not 0.0 < lo <= hi:
            raise ValueError(f"frequency_range_hz must satisfy 0 < lo <= hi, got {(lo, hi)}")
        rng = np.random.default_rng(self.seed)
        k = self.n_components
        omega = 2.0 * np.pi * rng.uniform(lo, hi, size=(6, k))
        phase = rng.uniform(0.0, 2.0 * np.pi, size=(6, k))
        w = rng.uniform(0.3, 1.0, size=(6, k))
        # |sin(a) - sin(b)| <= 2, so halving keeps each axis within its bound after the offset.
        amp = 0.5 * w / w.sum(axis=1, keepdims=True)
        amp[:3] *= self.translation_m
        amp[3:] *= self.rotation_rad
        for block, limit in (
            (slice(0, 3), self.max_speed_m_s),
            (slice(3, 6), self.max_angular_speed_rad_s),
        ):
            bound = np.linalg.norm(np.sum(amp[block] * omega[block], axis=1))
            if bound > limit:
                amp[block] *= limit / bound
        object.__setattr__(self, "_amp", amp)
        object.__setattr__(self, "_omega", omega)
        object.__setattr__(self, "_phase", phase)

    def pose(self, t_s: float) -> np.ndarray:
        # Offset by the value at t = 0 so the profile starts at the base pose (pose(0) = I).
        x = np.sum(
            self._amp * (np.sin(self._omega * t_s + self._phase) - np.sin(self._phase)), axis=1
        )
        return _transform(x[3:], x[:3])


@dataclass(frozen=True)
class FromFile:
    """Recorded poses, linearly interpolated in translation and slerped in rotation.

    File formats: CSV with header ``t_s,x,y,z,qx,qy,qz,qw`` (metres, scalar-last unit
    quaternion) or JSON ``[{"t_s": .., "T": [[4x4]]}, ...]`` or
    ``[{"t_s": .., "xyz": [..], "quat_xyzw": [..]}, ...]``. Poses are taken relative to the
    first one (so ``pose(0) = I``) unless ``relative=False``. Time is clamped to the recording.
    If a segment moves faster than the limits, playback is slowed uniformly until none does.
    """

    path: str
    relative: bool = True
    max_speed_m_s: float = DEFAULT_MAX_SPEED_M_S
    max_angular_speed_rad_s: float = DEFAULT_MAX_ANGULAR_SPEED_RAD_S
    time_scale: float = field(init=False, compare=False)
    _t: np.ndarray = field(init=False, repr=False, compare=False)
    _p: np.ndarray = field(init=False, repr=False, compare=False)
    _slerp: Slerp = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _check_limits(self.max_speed_m_s, self.max_angular_speed_rad_s)
        t, p, r = _load_poses(Path(self.path))
        if self.relative:
            r0_inv = r[0].inv()
            p = r0_inv.apply(p - p[0])
            r = r0_inv * r
        t = t - t[0]
        dt = np.diff(t)
        v = np.linalg.norm(np.diff(p, axis=0), axis=1) / dt
        w = (r[:-1].inv() * r[1:]).magnitude() / dt
        scale = max(
            1.0,
            float(v.max(initial=0.0)) / max(self.max_speed_m_s, 1e-300),
            float(w.max(initial=0.0)) / max(self.max_angular_speed_rad_s, 1e-300),
        )
        t = t * scale
        object.__setattr__(self, "time_scale", scale)
        object.__setattr__(self, "_t", t)
        object.__setattr__(self, "_p", p)
        object.__setattr__(self, "_slerp", Slerp(t, r) if len(t) > 1 else None)
        object.__setattr__(self, "_r0", r[0])

    @property
    def duration_s(self) -> float:
        """Playback duration (s) after any slow-down."""
        return float(self._t[-1])

    def pose(self, t_s: float) -> np.ndarray:
        t = float(np.clip(t_s, self._t[0], self._t[-1]))
        T = np.eye(4)
        if self._slerp is None:
            T[:3, :3] = self._r0.as_matrix()
            T[:3, 3] = self._p[0]
            return T
        T[:3, :3] = self._slerp([t]).as_matrix()[0]
        T[:3, 3] = [np.interp(t, self._t, self._p[:, i]) for i in range(3)]
        return T


def _load_poses(path: Path) -> tuple[np.ndarray, np.ndarray, Rotation]:
    if not path.exists():
        raise ValueError(f"pose file {path} does not exist")
    if path.suffix.lower() == ".json":
        records = json.loads(path.read_text())
        if not isinstance(records, list) or not records:
            raise ValueError(f"{path}: expected a non-empty JSON list of poses")
        t, p, q = [], [], []
        for rec in records:
            t.append(float(rec["t_s"]))
            if "T" in rec:
                T = np.asarray(rec["T"], dtype=float)
                if T.shape != (4, 4):
                    raise ValueError(f"{path}: T must be (4, 4), got {T.shape}")
                p.append(T[:3, 3])
                q.append(Rotation.from_matrix(T[:3, :3]).as_quat())
            else:
                p.append(np.asarray(rec["xyz"], dtype=float))
                q.append(np.asarray(rec["quat_xyzw"], dtype=float))
        t, p, q = np.array(t), np.array(p), np.array(q)
    elif path.suffix.lower() == ".csv":
        data = np.genfromtxt(path, delimiter=",", names=True)
        need = ("t_s", "x", "y", "z", "qx", "qy", "qz", "qw")
        if data.dtype.names is None or any(n not in data.dtype.names for n in need):
            raise ValueError(f"{path}: CSV header must contain {','.join(need)}")
        data = np.atleast_1d(data)
        t = np.asarray(data["t_s"], dtype=float)
        p = np.stack([data[n] for n in ("x", "y", "z")], axis=1)
        q = np.stack([data[n] for n in ("qx", "qy", "qz", "qw")], axis=1)
    else:
        raise ValueError(f"{path}: pose file must be .csv or .json")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise ValueError(f"{path}: poses must be finite")
    if np.any(np.abs(np.linalg.norm(q, axis=1) - 1.0) > 1e-3):
        raise ValueError(f"{path}: quaternions must be unit length")
    if np.any(np.diff(t) <= 0.0):
        raise ValueError(f"{path}: timestamps must strictly increase")
    return t, p, Rotation.from_quat(q)


def turn_12deg(**kw) -> SuddenTurns:
    """A 12 deg yaw turn within a second and back: hold 1 s, turn in 0.8 s (quintic ease,
    peak 28 deg/s, under the default 30 deg/s), hold 1 s, turn back, repeating. Keywords
    override ``SuddenTurns``'s (a lower speed limit stretches the turn beyond a second)."""
    return SuddenTurns(
        **({"angles_deg": (12.0, 0.0), "axes": ("z", "z"), "turn_s": 0.8, "hold_s": 1.0} | kw)
    )


def nod_8deg(**kw) -> SuddenTurns:
    """An 8 deg nod (pitch about the head's y axis, nose down) within a second and back: hold
    1 s, nod in 0.8 s (peak 19 deg/s), hold 1 s, back up, repeating."""
    return SuddenTurns(
        **({"angles_deg": (8.0, 0.0), "axes": ("y", "y"), "turn_s": 0.8, "hold_s": 1.0} | kw)
    )


_PROFILES = {
    "still": Still,
    "drift": Drift,
    "breathing": Breathing,
    "sudden_turns": SuddenTurns,
    "random_smooth": RandomSmooth,
    "from_file": FromFile,
    "shift": Shift,
    "turn_12deg": turn_12deg,
    "nod_8deg": nod_8deg,
}


def make_profile(name: str, **kw) -> Profile:
    """Build a profile by name: ``still``, ``drift``, ``breathing``, ``sudden_turns``,
    ``random_smooth`` (``seed=``), ``from_file`` (``path=``), ``turn_12deg``, ``nod_8deg``,
    ``shift`` (``dx_m=``, ``dy_m=``, ``dz_m=``, ``duration_s=``);
    keywords go to its constructor.

    Raises
    ------
    ValueError
        For an unknown name or unknown keywords.
    """
    if name not in _PROFILES:
        raise ValueError(f"unknown motion profile {name!r}; known: {sorted(_PROFILES)}")
    try:
        return _PROFILES[name](**kw)
    except TypeError as exc:
        raise ValueError(f"bad arguments for motion profile {name!r}: {exc}") from exc
