"""Tests for sim/kinect_noise.py: every effect of the Kinect v2 model, measured in real
ray-cast frames of planes and heads rendered by sim/kinect.py's DepthRenderer."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.sim.head_library import head_shape
from tmsbot.sim.head_model import head_mesh
from tmsbot.sim.kinect import KINECT_V2, DepthRenderer, KinectNoise
from tmsbot.sim.kinect_fields import field_common_mode_rms_m
from tmsbot.sim.kinect_noise import PROFILE_NAMES, SensorProfile, sensor_profile

IDEAL = sensor_profile("ideal")
NOMINAL = sensor_profile("nominal")
HARSH = sensor_profile("harsh")
#: Quantisation to 1 mm adds a uniform error of variance (1 mm)^2 / 12.
QUANT_VAR_M2 = 1e-6 / 12.0
# Head facing the camera (head +x -> camera -z, +y -> camera +x, +z -> camera -y).
R_CAM_FACING = np.column_stack([[0.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def plane(size_m: float = 3.0):
    """A square (size_m x size_m) in its z = 0 plane, normal +z, 2 triangles."""
    h = 0.5 * size_m
    v = np.array([[-h, -h, 0.0], [h, -h, 0.0], [h, h, 0.0], [-h, h, 0.0]])
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def T_plane(distance_m: float, tilt_deg: float = 0.0) -> np.ndarray:
    """Plane facing the camera at ``distance_m`` on the optical axis, tilted about camera y."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("y", tilt_deg, degrees=True).as_matrix()
    T[2, 3] = distance_m
    return T


def plane_frames(profile, distance_m, tilt_deg=0.0, n=1, seed=0, size_m=3.0):
    r = DepthRenderer(KINECT_V2, profile, seed=seed)
    r.add_mesh("plane", *plane(size_m))
    r.set_pose("plane", T_plane(distance_m, tilt_deg))
    return [r.render(np.eye(4), with_ir=False) for _ in range(n)]


def errors_m(frame, mask=None):
    valid = (frame.depth_mm > 0) & (frame.truth_depth_m > 0)
    if mask is not None:
        valid &= mask
    return frame.depth_mm[valid] / 1000.0 - frame.truth_depth_m[valid]


def centre_mask(half_px: int = 40):
    m = np.zeros((KINECT_V2.height, KINECT_V2.width), dtype=bool)
    cv, cu = int(KINECT_V2.cy), int(KINECT_V2.cx)
    m[cv - half_px : cv + half_px, cu - half_px : cu + half_px] = True
    return m


def only_axial(profile: SensorProfile) -> SensorProfile:
    """The profile's axial noise alone, white (no lateral, wiggling, field, edges, holes)."""
    return profile.with_(
        lateral_px=0.0,
        correlated_fraction=0.0,
        short_fraction=0.0,
        mid_fraction=0.0,
        wiggle_amplitude_m=0.0,
        flying_pixel_prob=0.0,
        edge_drop_prob=0.0,
        dropout_prob=0.0,
        max_incidence_deg=90.0,
    )


def test_named_profiles_and_their_axial_noise():
    assert PROFILE_NAMES == ("ideal", "nominal", "harsh")
    z = np.linspace(0.7, 1.5, 9)
    assert np.all(IDEAL.axial_sigma_m(z) == 0.0)
    nominal = NOMINAL.axial_sigma_m(z)
    # Fankhauser et al. 2015's fit: ~1.3 mm over 0.7-1.2 m, frontal, image centre
    assert np.all((nominal > 1.2e-3) & (nominal < 1.5e-3))
    assert np.all(HARSH.axial_sigma_m(z) > nominal)
    assert HARSH.head_distance_m == 1.5 and HARSH.hair and HARSH.head_yaw_deg > 20.0
    with pytest.raises(ValueError, match="unknown sensor profile"):
        sensor_profile("perfect")
    with pytest.raises(ValueError, match="correlated_fraction"):
        SensorProfile(correlated_fraction=1.5)


def test_renderer_takes_profile_objects_or_names():
    r = DepthRenderer(KINECT_V2, "harsh", seed=1)
    assert r.noise is HARSH and r.sensor_model is not None
    assert DepthRenderer(KINECT_V2, KinectNoise(), seed=1).sensor_model is None
    with pytest.raises(ValueError, match="unknown sensor profile"):
        DepthRenderer(KINECT_V2, "bogus")


def test_ideal_profile_is_exact_up_to_quantisation():
    (f,) = plane_frames(IDEAL, 1.0)
    e = errors_m(f)
    assert (f.depth_mm > 0).sum() == (f.truth_depth_m > 0).sum()
    assert np.abs(e).max() <= 0.0005 + 1e-6


@pytest.mark.parametrize("distance_m", [0.8, 1.2])
def test_axial_noise_has_the_model_sigma_on_a_frontal_plane(distance_m):
    profile = only_axial(NOMINAL).with_(radial_gain=0.0)
    (f,) = plane_frames(profile, distance_m, seed=2)
    e = errors_m(f, centre_mask())
    want = np.sqrt(profile.axial_sigma_m(distance_m) ** 2 + QUANT_VAR_M2)
    assert abs(np.mean(e)) < 0.1 * want
    np.testing.assert_allclose(np.std(e), want, rtol=0.08)


def test_incidence_raises_noise_as_modelled():
    profile = only_axial(NOMINAL).with_(radial_gain=0.0)
    stds = {}
    for tilt in (0.0, 65.0):
        (f,) = plane_frames(profile, 1.0, tilt_deg=tilt, seed=3)
        stds[tilt] = np.std(errors_m(f, centre_mask(20)))
    theta = np.radians(65.0)
    # depth varies across the tilted window; take the model at its mean depth, 1 m
    want = np.sqrt(profile.axial_sigma_m(1.0, theta) ** 2 + QUANT_VAR_M2)
    assert stds[65.0] > 1.5 * stds[0.0]
    np.testing.assert_allclose(stds[65.0], want, rtol=0.15)


def test_noise_grows_toward_the_image_corners():
    profile = only_axial(HARSH)  # radial gain 0.6
    (f,) = plane_frames(profile, 1.0, seed=4)
    u, v = np.meshgrid(np.arange(KINECT_V2.width), np.arange(KINECT_V2.height))
    r2 = ((u - KINECT_V2.cx) ** 2 + (v - KINECT_V2.cy) ** 2) / (KINECT_V2.cx**2 + KINECT_V2.cy**2)
    centre, corner = r2 < 0.02, r2 > 0.8
    s_centre, s_corner = np.std(errors_m(f, centre)), np.std(errors_m(f, corner))
    ratio_model = profile.axial_sigma_m(1.0, 0.0, np.sqrt(0.9)) / profile.axial_sigma_m(1.0)
    assert s_corner > 1.3 * s_centre
    np.testing.assert_allclose(s_corner / s_centre, ratio_model, rtol=0.15)


def test_lateral_noise_shows_on_slopes_only():
    profile = IDEAL.with_(lateral_px=1.0)
    (flat,) = plane_frames(profile, 1.0, seed=5)
    (slope,) = plane_frames(profile, 1.0, tilt_deg=60.0, seed=5)
    assert np.std(errors_m(flat, centre_mask())) < 0.0004  # quantisation only
    # on the slope the depth changes by |dz/du| per pixel: the error is that times 1 px
    m = centre_mask(20) & (slope.truth_depth_m > 0)
    gu = np.gradient(slope.truth_depth_m.astype(np.float64), axis=1)[m]
    want = np.sqrt(np.mean(gu**2) * profile.lateral_px**2 + QUANT_VAR_M2)
    np.testing.assert_allclose(np.std(errors_m(slope, m)), want, rtol=0.15)


def test_wiggling_bias_has_the_stated_amplitude():
    # white axial noise dithers the 1 mm quantisation, so the mean over pixels shows the bias
    profile = only_axial(NOMINAL).with_(
        wiggle_amplitude_m=NOMINAL.wiggle_amplitude_m, wiggle_period_m=NOMINAL.wiggle_period_m
    )
    distances = np.linspace(0.75, 1.25, 11)
    bias = np.array(
        [np.mean(errors_m(plane_frames(profile, d)[0], centre_mask())) for d in distances]
    )
    np.testing.assert_allclose(bias, profile.wiggle_m(distances), atol=0.0002)
    # over more than a period the bias swings through +-A
    assert np.ptp(bias) == pytest.approx(2.0 * profile.wiggle_amplitude_m, abs=0.0004)
    # and the full nominal model carries it too: the mean error over many pixels follows it
    full = [
        np.mean(errors_m(plane_frames(NOMINAL, d, seed=7)[0], centre_mask())) for d in (0.9, 1.1)
    ]
    np.testing.assert_allclose(full, NOMINAL.wiggle_m(np.array([0.9, 1.1])), atol=0.0005)


def test_noise_is_correlated_in_time_and_does_not_average_away():
    n = 30
    # The mechanism at a share that stands out of 30 frames' sampling noise (nominal has 5 %).
    profile = NOMINAL.with_(
        wiggle_amplitude_m=0.0, dropout_prob=0.0, radial_gain=0.0, correlated_fraction=0.3
    )
    mask = centre_mask(80)

    def stack(noise):
        frames = plane_frames(noise, 1.0, n=n, seed=8)
        return np.stack([f.depth_mm[mask] / 1000.0 - f.truth_depth_m[mask] for f in frames])

    ours, iid = stack(profile), stack(KinectNoise(dropout_prob=0.0))
    # i.i.d. noise: the mean of n frames has 1/sqrt(n) of the single-frame sigma
    assert np.std(iid.mean(0)) / np.std(iid[0]) < 1.5 / np.sqrt(n)
    # ours keeps about sqrt(correlated_fraction) of it (the field barely moves in 1 s)
    kept = np.std(ours.mean(0)) / np.std(ours[0])
    assert kept > 0.7 * np.sqrt(profile.correlated_fraction)
    # frame-to-frame: the errors of two successive frames correlate by ~ the fraction
    # (raw second moments: the errors have zero mean, the field need not within the window)
    lag1 = np.mean([np.mean(ours[k] * ours[k + 1]) / np.mean(ours[k] ** 2) for k in range(n - 1)])
    assert lag1 == pytest.approx(profile.correlated_fraction, abs=0.1)
    assert abs(np.mean([np.mean(iid[k] * iid[k + 1]) for k in range(n - 1)])) < 0.05 * np.mean(
        iid**2
    )
    # and in space: neighbouring pixels of the time-averaged error are alike
    avg = np.zeros(mask.shape)
    avg[mask] = ours.mean(0)
    a, b = avg[mask][:-1], np.roll(avg, -1, axis=1)[mask][:-1]
    assert np.corrcoef(a, b)[0, 1] > 0.5


def test_field_common_mode_floor_of_a_field_new_every_frame():
    # White in time: each frame's mean is independent, the reference averages 8 of them.
    profile = NOMINAL.with_(field_time_constant_s=1e-9)
    z = np.array([1.0])
    floor = field_common_mode_rms_m(profile, np.array([256]), np.array([212]), z, trials=100)
    sigma_c = float(profile.axial_sigma_m(z)[0]) * np.sqrt(profile.correlated_fraction)
    assert floor == pytest.approx(sigma_c * np.sqrt(1.0 + 1.0 / 8.0), rel=0.05)


def test_field_common_mode_floor_vanishes_without_a_field_or_a_change():
    u, v, z = np.arange(200, 260), np.full(60, 212), np.full(60, 1.0)
    assert field_common_mode_rms_m(NOMINAL.with_(correlated_fraction=0.0), u, v, z) == 0.0
    frozen = NOMINAL.with_(field_time_constant_s=1e9)
    sigma_c = float(NOMINAL.axial_sigma_m(1.0)) * np.sqrt(NOMINAL.correlated_fraction)
    assert field_common_mode_rms_m(frozen, u, v, z, trials=20) < 1e-3 * sigma_c


def test_field_common_mode_floor_matches_rendered_frames():
    """The floor's Monte Carlo against the renderer's own frames: the mean depth error over a
    patch of a tilted plane (tilted so that 1 mm quantisation dithers), relative to its
    first 8 frames, with the field alone at the nominal amplitude and a short time constant
    (50 ms: a few runs hold many independent samples)."""
    c = NOMINAL.correlated_fraction
    field_only = IDEAL.with_(
        axial_mm=NOMINAL.axial_mm, incidence_mm=0.0, axial_scale=np.sqrt(c),
        correlated_fraction=1.0, field_time_constant_s=0.05, radial_gain=0.0,
    )  # fmt: skip
    mask = centre_mask(30)
    n, runs, errs = 40, 6, []
    for seed in range(runs):
        frames = plane_frames(field_only, 1.0, tilt_deg=30.0, n=n, seed=100 + seed, size_m=0.3)
        m = np.array([np.mean(errors_m(f, mask)) for f in frames])
        errs.append(np.mean((m[8:] - m[:8].mean()) ** 2))
    rendered = float(np.sqrt(np.mean(errs)))
    vv, uu = np.nonzero(mask)
    z = frames[0].truth_depth_m[vv, uu]
    modelled = field_common_mode_rms_m(
        NOMINAL.with_(field_time_constant_s=0.05, radial_gain=0.0, incidence_mm=0.0), uu, vv, z,
        n_frames=n, trials=100,
    )  # fmt: skip
    print(f"rendered {rendered * 1e3:.3f} mm, modelled {modelled * 1e3:.3f} mm")
    assert rendered == pytest.approx(modelled, rel=0.2)


def head_in_front_of_wall(profile, seed=0):
    r = DepthRenderer(KINECT_V2, profile, seed=seed)
    v, f = head_mesh()
    r.add_mesh("head", v, f)
    r.add_mesh("wall", *plane(3.0))
    T = np.eye(4)
    T[:3, :3] = R_CAM_FACING
    T[2, 3] = 1.0
    r.set_pose("head", T)
    r.set_pose("wall", T_plane(1.4))
    return r.render(np.eye(4), with_ir=False)


def test_depth_edges_have_flying_pixels_between_foreground_and_background():
    head_max_m = 1.0 + 0.11  # the head's far side seen at its silhouette is nearer than this

    def flying(frame):
        z = frame.depth_mm / 1000.0
        return (z > head_max_m + 0.03) & (z < 1.4 - 0.03)

    assert not flying(head_in_front_of_wall(IDEAL)).any()
    frame = head_in_front_of_wall(NOMINAL, seed=1)
    fly = flying(frame)
    # the silhouette against the wall is a ring of ~500 pixels; about flying_pixel_prob fly
    head = frame.object_ids == 0
    ring = head & ~np.pad(head, 1)[2:, 1:-1] | head & ~np.pad(head, 1)[:-2, 1:-1]
    assert fly.sum() > 0.2 * NOMINAL.flying_pixel_prob * ring.sum()
    # and every flying pixel sits at a depth edge of the truth (within one pixel)
    t = frame.truth_depth_m
    pad = np.pad(t, 1, mode="edge")
    spread = np.max([pad[1 + dv : 1 + dv + t.shape[0], 1 + du : 1 + du + t.shape[1]]
                     for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=0) - np.min(
        [pad[1 + dv : 1 + dv + t.shape[0], 1 + du : 1 + du + t.shape[1]]
         for dv in (-1, 0, 1) for du in (-1, 0, 1)], axis=0)  # fmt: skip
    assert np.all(spread[fly] > NOMINAL.edge_jump_m)


def hair_frame(profile, seed=0):
    head = head_shape("average")
    r = DepthRenderer(KINECT_V2, profile, seed=seed)
    r.add_mesh("head", head.vertices, head.triangles, ir_absorbing=head.ir_absorbing)
    # seen from above the face, so the hair on the crown faces the camera
    T = np.eye(4)
    T[:3, :3] = R_CAM_FACING @ Rotation.from_euler("y", 40.0, degrees=True).as_matrix()
    T[2, 3] = 1.0
    r.set_pose("head", T)
    return r.render(np.eye(4), with_ir=True)


def test_hair_makes_holes_and_the_ir_image_dark():
    quiet = NOMINAL.with_(dropout_prob=0.0, flying_pixel_prob=0.0, edge_drop_prob=0.0)
    frame = hair_frame(quiet, seed=2)
    hair = frame.truth_absorbing & (frame.truth_depth_m > 0)
    skin = ~frame.truth_absorbing & (frame.truth_depth_m > 0)
    assert hair.sum() > 500 and skin.sum() > 500
    # against the same frame without hair holes (grazing incidence drops some hair anyway);
    # holes come in clumps, so the rate of one frame varies: average over seeds
    rates = []
    for seed in range(2, 8):
        f = hair_frame(quiet, seed=seed)
        base = hair_frame(quiet.with_(hair_hole_prob=0.0), seed=seed)
        rates.append(1.0 - (f.depth_mm[hair] > 0).sum() / (base.depth_mm[hair] > 0).sum())
        np.testing.assert_array_equal(f.depth_mm[skin] > 0, base.depth_mm[skin] > 0)
    assert np.mean(rates) == pytest.approx(quiet.hair_hole_prob, abs=0.08)
    # hair returns less IR than skin
    assert np.median(frame.ir[hair]) < 0.3 * np.median(frame.ir[skin])
    # no holes without a profile that makes them
    assert (hair_frame(IDEAL).depth_mm[hair] > 0).all()


def test_same_seed_same_frames_and_seeds_differ():
    a = plane_frames(NOMINAL, 1.0, n=3, seed=11)
    b = plane_frames(NOMINAL, 1.0, n=3, seed=11)
    c = plane_frames(NOMINAL, 1.0, n=3, seed=12)
    for fa, fb, fc in zip(a, b, c, strict=True):
        np.testing.assert_array_equal(fa.depth_mm, fb.depth_mm)
        assert np.any(fa.depth_mm != fc.depth_mm)


#: A real Kinect v2 frame's wall at 1.43 m (2nd-order fit residuals): the figures to reproduce.
REAL_WALL = {"std_mm": 1.375, "lag1": 0.71, "lag2": 0.445, "lag3": 0.21, "block8_mm": 0.71}


def wall_statistics(frame, half_px: int = 64) -> dict:
    """Residual statistics of a frontal wall's central (2 half_px)^2 patch after a 2nd-order
    surface fit, as measured on the real frame: std (mm), correlation at 1-3 px lags along rows
    and columns (valid pixel pairs only), std of 8 x 8 block means (mm)."""
    cv, cu = int(KINECT_V2.cy), int(KINECT_V2.cx)
    z = frame.depth_mm[cv - half_px : cv + half_px, cu - half_px : cu + half_px].astype(float)
    valid = z > 0
    v, u = np.nonzero(valid)
    A = np.stack([np.ones_like(u), u, v, u * u, v * v, u * v], 1).astype(float)
    coef, *_ = np.linalg.lstsq(A, z[valid], rcond=None)
    r = np.zeros_like(z)
    r[valid] = z[valid] - A @ coef
    out = {"std_mm": float(r[valid].std())}
    for lag in (1, 2, 3):
        for axis, name in ((1, "row"), (0, "col")):
            a = r[:, :-lag] if axis == 1 else r[:-lag]
            b = r[:, lag:] if axis == 1 else r[lag:]
            ok = (valid[:, :-lag] & valid[:, lag:]) if axis == 1 else (valid[:-lag] & valid[lag:])
            out[f"lag{lag}_{name}"] = float(np.corrcoef(a[ok], b[ok])[0, 1])
    n = 2 * half_px // 8
    blocks = r.reshape(n, 8, n, 8).sum(axis=(1, 3)) / valid.reshape(n, 8, n, 8).sum(axis=(1, 3))
    out["block8_mm"] = float(blocks.std())
    return out


@pytest.mark.parametrize("profile", [NOMINAL, HARSH], ids=["nominal", "harsh"])
def test_noise_has_the_short_range_spatial_correlation_of_a_real_frame(profile):
    frames = plane_frames(profile, 1.43, n=6, seed=11)
    stats = [wall_statistics(f) for f in frames]
    mean = {k: float(np.mean([s[k] for s in stats])) for k in stats[0]}
    # Correlations within 20 % of the real frame's, alike along rows and columns.
    for lag in (1, 2, 3):
        for name in ("row", "col"):
            assert mean[f"lag{lag}_{name}"] == pytest.approx(REAL_WALL[f"lag{lag}"], rel=0.2)
    # The std and the block-mean std scale with the profile's axial noise (harsh is x1.5).
    scale = profile.axial_scale
    assert mean["std_mm"] == pytest.approx(scale * REAL_WALL["std_mm"], rel=0.2)
    assert mean["block8_mm"] == pytest.approx(scale * REAL_WALL["block8_mm"], rel=0.2)
    # Independent pixels would have given std / 8 for the block mean: the real frame's is 4x.
    assert mean["block8_mm"] > 3.0 * mean["std_mm"] / 8.0
    print(profile.name, {k: round(v, 3) for k, v in mean.items()})


def test_ideal_profile_has_no_spatial_noise_and_shares_are_validated():
    assert IDEAL.short_fraction == 0.0 and IDEAL.mid_fraction == 0.0
    f = plane_frames(IDEAL, 1.43)[0]
    err = errors_m(f, centre_mask())
    assert np.abs(err).max() <= 0.0005 + 1e-9  # quantisation only
    with pytest.raises(ValueError, match="short_fraction \\+ mid_fraction"):
        SensorProfile(short_fraction=0.8, mid_fraction=0.3)
    with pytest.raises(ValueError, match="short_kernel_px"):
        SensorProfile(short_kernel_px=0)
    with pytest.raises(ValueError, match="mid_length_px"):
        SensorProfile(mid_length_px=0.0)


def test_cached_scene_terms_give_the_frames_a_fresh_model_gives():
    # A moving head in front of a static wall: the model reuses its scene terms where nothing
    # changed and recomputes them around the head; a model made to recompute everything each
    # frame must give the same frames, bit for bit.
    head_v, head_f = head_mesh()
    rs = []
    for _ in range(2):
        r = DepthRenderer(KINECT_V2, HARSH, seed=5)
        r.add_mesh("wall", *plane(4.0), static=True)
        r.set_pose("wall", T_plane(1.6, 20.0))
        r.add_mesh("head", head_v, head_f)
        rs.append(r)
    for k in range(4):
        T = np.eye(4)
        T[:3, :3] = R_CAM_FACING @ Rotation.from_euler("z", 8.0 * k, degrees=True).as_matrix()
        T[:3, 3] = [0.01 * k, 0.0, 0.9]
        frames = []
        for i, r in enumerate(rs):
            r.set_pose("head", T)
            if i == 1:
                r.sensor_model._cache = None
            frames.append(r.render(np.eye(4), with_ir=False))
        assert np.array_equal(frames[0].depth_mm, frames[1].depth_mm), k
        assert (frames[0].object_ids == 1).sum() > 2000
