"""Tests for services/head_tracker/register.py: the reference border extended along its tangent
planes (RegisterSettings.extend_px) and the settings it checks."""

import numpy as np
import pytest

from tmsbot.services.head_tracker.reference import ReferenceModel
from tmsbot.services.head_tracker.register import HeadRegistrar, RegisterSettings

FX = FY = 365.0
CX, CY = 256.0, 212.0


def tilted_plane_reference(size: int = 40, tilt: float = 0.2) -> tuple[ReferenceModel, np.ndarray]:
    """A plane ``z = 1 + tilt x`` (m) seen on a (size, size) grid, only its inner half kept;
    returns the reference and the plane's depth on the whole grid."""
    u0, v0 = 236, 192
    u = (np.arange(size) + u0 - CX) / FX
    v = (np.arange(size) + v0 - CY) / FY
    rx, ry = np.meshgrid(u, v)
    z_full = 1.0 / (1.0 - tilt * rx)  # ray (rx, ry, 1) * z meets z = 1 + tilt * x
    keep = np.zeros((size, size), dtype=bool)
    keep[10:30, 10:30] = True
    n = np.array([tilt, 0.0, -1.0]) / np.hypot(tilt, 1.0)  # towards the camera
    normals = np.where(keep[..., None], n, 0.0)
    pts = np.stack([rx * z_full, ry * z_full, z_full], axis=-1)[keep]
    centre = pts.mean(axis=0)
    T = np.eye(4)
    T[:3, 3] = centre
    ref = ReferenceModel(
        points_head=pts - centre,
        normals_head=np.repeat(n[None], len(pts), axis=0),
        T_cam_head0=T,
        depth_grid_m=np.where(keep, z_full, 0.0),
        normal_grid=normals,
        origin_px=(u0, v0),
        intrinsics=(FX, FY, CX, CY),
        n_frames=8,
        radius_m=float(np.linalg.norm(pts - centre, axis=1).max()),
    )
    return ref, z_full


def test_the_border_is_extended_along_the_tangent_plane():
    ref, z_full = tilted_plane_reference()
    reg = HeadRegistrar(ref, RegisterSettings(extend_px=2, extend_max_below_m=1.0))
    z = reg._z[1:-1, 1:-1]  # unpadded
    inner = ref.depth_grid_m > 0
    grown = (z > 0) & ~inner
    # Two pixels along each side; at each corner only the diagonal pixel (1.4 px away).
    assert grown.sum() == 2 * 4 * 20 + 4
    # On the plane itself (a plane's tangent plane is the plane).
    np.testing.assert_allclose(z[grown], z_full[grown], atol=1e-12)
    np.testing.assert_array_equal(z[inner], ref.depth_grid_m[inner])
    off = HeadRegistrar(ref, RegisterSettings(extend_px=0))
    np.testing.assert_array_equal(off._z[1:-1, 1:-1], ref.depth_grid_m)


def test_a_grazing_border_and_the_lower_face_are_not_extended():
    # Steep enough that one pixel along x changes depth by more than 3 mm (~5.5 mm).
    ref, _ = tilted_plane_reference(tilt=2.0)
    reg = HeadRegistrar(ref, RegisterSettings(extend_px=2, extend_max_below_m=1.0))
    z = reg._z[1:-1, 1:-1]
    grown = (z > 0) & ~(ref.depth_grid_m > 0)
    cols = np.flatnonzero(grown.any(axis=0))
    assert grown.any() and np.all((cols >= 10) & (cols < 30)), cols  # not beside it in x
    # Nothing below the H_track origin by more than extend_max_below_m.
    ref, _ = tilted_plane_reference()
    reg = HeadRegistrar(ref, RegisterSettings(extend_px=2, extend_max_below_m=-1.0))
    np.testing.assert_array_equal(reg._z[1:-1, 1:-1], ref.depth_grid_m)


def test_registration_on_the_extended_plane_still_pins_the_depth():
    """Live points of the same plane, shifted 2 mm towards the camera, register to it."""
    ref, z_full = tilted_plane_reference()
    reg = HeadRegistrar(ref, RegisterSettings(extend_px=2, extend_max_below_m=1.0))
    u = (np.arange(40) + 236 - CX) / FX
    v = (np.arange(40) + 192 - CY) / FY
    rx, ry = np.meshgrid(u, v)
    p = np.stack([rx * z_full, ry * z_full, z_full], axis=-1)[6:34, 6:34].reshape(-1, 3)
    p = p - [0.0, 0.0, 0.002]
    T = ref.T_cam_head0.copy()
    res = reg.register(p, T)
    n = np.array([0.2, 0.0, -1.0]) / np.hypot(0.2, 1.0)
    # A plane pins only its normal's direction: the registered shift along it is the 2 mm.
    shift = res.T_cam_head[:3, 3] - T[:3, 3]
    assert abs(shift @ n - 0.002 * 1.0 / np.hypot(0.2, 1.0)) < 2e-4, shift


@pytest.mark.parametrize("kw", [{"extend_px": -1}, {"extend_max_step_m": 0.0}, {"max_corr_m": 0.0}])
def test_rejects_bad_settings(kw):
    with pytest.raises(ValueError, match="must be|need"):
        RegisterSettings(**kw)
