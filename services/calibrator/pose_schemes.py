"""Target flange poses for hand-eye data collection: the seed's narrow scheme and a wide one.

Pure numpy. Reachability and collisions are not checked here; the caller filters the poses
through inverse kinematics.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _check_T(T: np.ndarray, name: str) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be (4, 4), got {T.shape}")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} has NaN or inf entries")
    return T


def seed_scheme(
    T_base_flange_start: np.ndarray,
    n: int,
    rng: np.random.Generator,
    max_offset_m: float = 0.01,
    max_angle_rad: float = np.radians(10.0),
) -> np.ndarray:
    """The seed project's poses: small random offsets around a start pose.

    Each pose is T_start @ [exp(w), d] with every component of the rotation vector w uniform in
    +-max_angle_rad and every component of the offset d uniform in +-max_offset_m, both in the
    flange frame.

    Parameters
    ----------
    T_base_flange_start : (4, 4)
    n : int
    rng : np.random.Generator
    max_offset_m, max_angle_rad : float

    Returns
    -------
    (n, 4, 4) T_base_flange.
    """
    T0 = _check_T(T_base_flange_start, "T_base_flange_start")
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    w = rng.uniform(-max_angle_rad, max_angle_rad, size=(n, 3))
    d = rng.uniform(-max_offset_m, max_offset_m, size=(n, 3))
    D = np.tile(np.eye(4), (n, 1, 1))
    D[:, :3, :3] = Rotation.from_rotvec(w).as_matrix()
    D[:, :3, 3] = d
    return T0[None] @ D


def view_angle_rad(
    T_base_flange: np.ndarray,
    T_base_cam: np.ndarray,
    board_center_flange_m: np.ndarray,
    board_normal_flange: np.ndarray,
) -> np.ndarray:
    """Angle between the board's front normal and the ray from the board centre to the camera.

    Parameters
    ----------
    T_base_flange : (n, 4, 4)
    T_base_cam : (4, 4)
    board_center_flange_m : (3,) board centre in the flange frame, metres.
    board_normal_flange : (3,) normal of the board's printed face in the flange frame.

    Returns
    -------
    (n,) radians; 0 means the board faces the camera squarely, > pi/2 means it faces away.
    """
    c = (
        np.einsum("nij,j->ni", T_base_flange[:, :3, :3], board_center_flange_m)
        + T_base_flange[:, :3, 3]
    )
    nrm = np.einsum("nij,j->ni", T_base_flange[:, :3, :3], board_normal_flange)
    ray = T_base_cam[:3, 3][None] - c
    cos = np.sum(nrm * ray, axis=1) / (np.linalg.norm(nrm, axis=1) * np.linalg.norm(ray, axis=1))
    return np.arccos(np.clip(cos, -1.0, 1.0))


def spread_scheme(
    T_base_flange_start: np.ndarray,
    T_base_cam_guess: np.ndarray,
    n: int,
    rng: np.random.Generator,
    max_angle_rad: float = np.radians(45.0),
    *,
    board_center_flange_m: np.ndarray = (0.0, 0.0, 0.0),
    board_normal_flange: np.ndarray = (0.0, 0.0, 1.0),
    max_offset_m: float = 0.05,
    max_view_angle_rad: float = np.radians(50.0),
    max_spin_rad: float = 0.0,
    max_tries: int = 10000,
) -> np.ndarray:
    """Poses with widely spread rotations that keep the board in view of the camera.

    Each pose rotates the start pose about the board centre (so the board stays near where the
    camera looks) by a rotation vector drawn uniformly from the ball of radius max_angle_rad,
    then shifts it by an offset uniform in +-max_offset_m per base axis. Optionally the board is
    first spun about its own normal by an angle uniform in +-max_spin_rad: that spin never turns
    the board away from the camera, and it decouples the rotations of X and Y further (keep it
    below 90 deg so the corner detector cannot confuse the board's ends). Candidates whose board
    normal is more than max_view_angle_rad from the ray to the camera are redrawn.

    Parameters
    ----------
    T_base_flange_start : (4, 4)
        Start pose; the board must face the camera in it.
    T_base_cam_guess : (4, 4)
        Rough camera pose (only its position is used).
    n : int
    rng : np.random.Generator
    max_angle_rad : float
        Largest rotation away from the start orientation.
    board_center_flange_m : (3,)
        Board centre in the flange frame, metres (the rotation pivot).
    board_normal_flange : (3,)
        Normal of the board's printed face in the flange frame.
    max_offset_m : float
    max_view_angle_rad : float
    max_spin_rad : float
        Largest extra spin about the board normal; 0 disables it.
    max_tries : int
        Candidate draws allowed in total before giving up.

    Returns
    -------
    (n, 4, 4) T_base_flange.

    Raises
    ------
    ValueError
        The board does not face the camera at the start pose, or too few candidates passed.
    """
    T0 = _check_T(T_base_flange_start, "T_base_flange_start")
    Tc = _check_T(T_base_cam_guess, "T_base_cam_guess")
    pc = np.asarray(board_center_flange_m, dtype=np.float64).reshape(3)
    nf = np.asarray(board_normal_flange, dtype=np.float64).reshape(3)
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    a0 = view_angle_rad(T0[None], Tc, pc, nf)[0]
    if a0 > max_view_angle_rad:
        raise ValueError(
            f"board does not face the camera at the start pose: view angle {np.degrees(a0):.1f} "
            f"deg > {np.degrees(max_view_angle_rad):.1f} deg"
        )
    pivot = T0[:3, :3] @ pc + T0[:3, 3]
    n0 = T0[:3, :3] @ nf / np.linalg.norm(nf)
    out: list[np.ndarray] = []
    tries = 0
    while len(out) < n and tries < max_tries:
        k = min(4 * (n - len(out)), max_tries - tries)
        tries += k
        # uniform in the ball: direction uniform, radius ~ r^(1/3)
        u = rng.normal(size=(k, 3))
        u /= np.linalg.norm(u, axis=1, keepdims=True)
        w = u * (max_angle_rad * rng.uniform(0, 1, size=(k, 1)) ** (1.0 / 3.0))
        R = Rotation.from_rotvec(w).as_matrix()  # in base frame, about the pivot
        if max_spin_rad > 0:
            spin = rng.uniform(-max_spin_rad, max_spin_rad, size=(k, 1)) * n0[None]
            R = R @ Rotation.from_rotvec(spin).as_matrix()
        d = rng.uniform(-max_offset_m, max_offset_m, size=(k, 3))
        T = np.tile(np.eye(4), (k, 1, 1))
        T[:, :3, :3] = R @ T0[:3, :3]
        T[:, :3, 3] = np.einsum("kij,j->ki", R, T0[:3, 3] - pivot) + pivot + d
        ok = view_angle_rad(T, Tc, pc, nf) <= max_view_angle_rad
        out.extend(T[ok])
    if len(out) < n:
        raise ValueError(
            f"only {len(out)} of {n} poses kept the board within "
            f"{np.degrees(max_view_angle_rad):.0f} deg of the camera ray in {max_tries} draws; "
            "lower max_angle_rad or raise max_view_angle_rad"
        )
    return np.stack(out[:n])
