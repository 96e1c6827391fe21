"""The clinic's seeded dimensions: ``clinic_layout(seed)`` draws every size and place of the
patient's torso, neck, chair, headrest, walls, floor, door, cabinet and cart, and the torso's
breathing and drift, in the seat frame S of ``sim.clinic``.

What it draws: the back wall 0.35-1.3 m behind the head, a side wall, the floor, a door frame
in the back wall, a cabinet whose front face is 1.5-1.7 m from the camera (the far edge of the
head tracker's depth band) and which the image border cuts, a cart beside the patient inside
the band, the torso's size and lean, the chair's, the breathing and drift. The walls stand
behind the cabinet (pushed back if needed). With the default camera and head pose, over seeds
0-199: walls 1.1-3.2 m from the camera, the cabinet cut by the border in every one, not one head
pixel hidden by the scene (head at rest).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ClinicLayout:
    """Every seeded dimension of the clinic; lengths in metres in the seat frame S (head frame
    at rest), angles in radians, frequencies in hertz.

    Attributes
    ----------
    torso_half_m : (3,) float
        Torso semi-axes: half depth (x), half shoulder width (y), half height (z).
    torso_top_m : float
        z of the shoulders' top (below the head centre, so negative).
    chest_front_m : float
        x of the chest's front at rest.
    torso_lean_rad : float
        Backward lean of the torso about S's y axis (positive: top toward -x).
    breath_hz, breath_phase_rad : float
        Breathing frequency and phase.
    breath_chest_m, breath_shoulder_m : float
        Breathing amplitude of the chest (forward) and of the shoulders (up).
    drift_m : (3,) float, drift_rad : (3,) float
        Amplitudes of the torso's slow drift (translation, rotation vector).
    drift_hz : (2,) float, drift_phase_rad : (2, 6) float
        The drift's two frequencies and each component's phases.
    neck_radii_m : (2,) float
        Neck half depth (x) and half width (y).
    chair_half_width_m, backrest_thickness_m : float
        The backrest's half width and thickness.
    headrest_size_m : (3,) float
        Headrest pad thickness (x), width (y), height (z).
    headrest_z_m : float
        Height of the pad's centre (S z).
    back_wall_m : float
        Back wall at x = -back_wall_m.
    side_wall_m : float
        Side wall (patient's right) at y = -side_wall_m.
    floor_m : float
        Floor at z = -floor_m.
    door_y_m, door_width_m : float
        Door centre along the back wall (y) and clear width.
    cabinet_depth_m : float
        Camera depth (m) of the cabinet's front face centre.
    cabinet_side : int
        +1: the cabinet is cut by the image's right border, -1: the left.
    cabinet_size_m : (3,) float
        Cabinet depth, width, height above the floor.
    cart_xy_m : (2,) float
        Cart centre (x, y) beside the patient.
    cart_height_m : float
        Height of the cart top above the floor.
    """

    torso_half_m: tuple[float, float, float]
    torso_top_m: float
    chest_front_m: float
    torso_lean_rad: float
    breath_hz: float
    breath_phase_rad: float
    breath_chest_m: float
    breath_shoulder_m: float
    drift_m: tuple[float, float, float]
    drift_rad: tuple[float, float, float]
    drift_hz: tuple[float, float]
    drift_phase_rad: tuple[tuple[float, ...], tuple[float, ...]]
    neck_radii_m: tuple[float, float]
    chair_half_width_m: float
    backrest_thickness_m: float
    headrest_size_m: tuple[float, float, float]
    headrest_z_m: float
    back_wall_m: float
    side_wall_m: float
    floor_m: float
    door_y_m: float
    door_width_m: float
    cabinet_depth_m: float
    cabinet_side: int
    cabinet_size_m: tuple[float, float, float]
    cart_xy_m: tuple[float, float]
    cart_height_m: float


def clinic_layout(seed: int = 0) -> ClinicLayout:
    """The clinic's dimensions drawn from ``seed`` (any int; the same seed, the same room)."""
    rng = np.random.default_rng([int(seed), 0xC11])
    u = rng.uniform

    def t(*pairs):
        return tuple(float(u(lo, hi)) for lo, hi in pairs)

    half = t((0.10, 0.13), (0.19, 0.23), (0.30, 0.36))
    return ClinicLayout(
        torso_half_m=half,
        torso_top_m=float(u(-0.215, -0.185)),
        chest_front_m=float(u(0.055, 0.085)),
        torso_lean_rad=float(np.radians(u(-3.0, 8.0))),
        breath_hz=float(u(0.2, 0.3)),
        breath_phase_rad=float(u(0.0, 2.0 * np.pi)),
        breath_chest_m=float(u(0.0015, 0.003)),
        breath_shoulder_m=float(u(0.0008, 0.002)),
        drift_m=t((0.001, 0.003), (0.001, 0.003), (0.0005, 0.0015)),
        drift_rad=tuple(np.radians(t((0.1, 0.4), (0.1, 0.4), (0.2, 0.6))).tolist()),
        drift_hz=t((1 / 60.0, 1 / 30.0), (1 / 25.0, 1 / 15.0)),
        drift_phase_rad=(
            tuple(rng.uniform(0.0, 2.0 * np.pi, 6).tolist()),
            tuple(rng.uniform(0.0, 2.0 * np.pi, 6).tolist()),
        ),
        neck_radii_m=t((0.048, 0.056), (0.043, 0.050)),
        chair_half_width_m=float(half[1] + u(0.03, 0.07)),
        backrest_thickness_m=float(u(0.05, 0.08)),
        headrest_size_m=t((0.05, 0.07), (0.20, 0.28), (0.11, 0.15)),
        headrest_z_m=float(u(-0.02, 0.03)),
        back_wall_m=float(u(0.35, 1.3)),
        side_wall_m=float(u(0.8, 1.8)),
        floor_m=float(u(1.1, 1.25)),
        door_y_m=float(u(-0.9, 0.9)),
        door_width_m=float(u(0.8, 1.0)),
        cabinet_depth_m=float(u(1.5, 1.7)),
        cabinet_side=int(rng.choice([-1, 1])),
        cabinet_size_m=t((0.4, 0.6), (0.5, 0.9), (0.9, 1.9)),
        cart_xy_m=t((-0.25, 0.15), (-0.75, -0.5)),
        cart_height_m=float(u(0.75, 0.95)),
    )
