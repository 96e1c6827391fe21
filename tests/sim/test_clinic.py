"""Tests for sim/clinic.py: every element of the clinic in rendered frames at a plausible depth,
the face never hidden, a torso that stays while the head turns, breathing, seeded layouts, and
the scene in SimWorld and the simulator's settings."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from tmsbot.schemas.geometry import invert
from tmsbot.sim.clinic import ELEMENTS, PREFIX
from tmsbot.sim.clinic_layout import clinic_layout
from tmsbot.sim.clinic_meshes import box_mesh
from tmsbot.sim.clinic_rig import ClinicRig, render_clinic_frame
from tmsbot.sim.config import SimSettings
from tmsbot.sim.kinect import KINECT_V2, KinectNoise
from tmsbot.sim.world import T_BASE_CAM, T_BASE_HEAD0, SimWorld

#: Plausible depth (m) of each element's pixels from the default camera (5th-95th percentile).
DEPTH_RANGE_M = {
    "head": (0.95, 1.25),
    "torso": (1.0, 1.6),
    "neck": (1.05, 1.35),
    "chair": (1.0, 2.0),
    "headrest": (1.1, 1.7),
    "wall": (1.0, 3.2),
    "floor": (1.2, 3.5),
    "door": (1.3, 3.2),
    "cabinet": (1.4, 2.6),
    "cart": (0.9, 1.8),
}


def head_turned(yaw_deg: float, pitch_deg: float) -> np.ndarray:
    """The head at rest turned about its own z (yaw) and y (nod) axes."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("zy", [yaw_deg, pitch_deg], degrees=True).as_matrix()
    return T_BASE_HEAD0 @ T


@pytest.fixture(scope="module")
def frame0():
    return render_clinic_frame(0, noise="ideal")


def test_every_element_is_in_the_frame_at_a_plausible_depth(frame0):
    depth_m = frame0.depth_mm / 1000.0
    assert frame0.depth_mm.shape == (KINECT_V2.height, KINECT_V2.width)
    assert frame0.depth_mm.dtype == np.uint16
    assert set(frame0.masks) == {"head", *ELEMENTS}
    for name, (lo, hi) in DEPTH_RANGE_M.items():
        m = frame0.masks[name] & (frame0.depth_mm > 0)
        assert m.sum() > 300, name
        z5, z95 = np.percentile(depth_m[m], [5, 95])
        assert lo <= z5 and z95 <= hi, (name, z5, z95)
    # Walls 1-3 m from the camera, the room fills the frame, the border cuts objects.
    wall = depth_m[frame0.masks["wall"] & (frame0.depth_mm > 0)]
    assert wall.min() >= 1.0 and wall.max() <= 3.2
    assert (frame0.depth_mm > 0).mean() > 0.9
    cab = frame0.masks["cabinet"]
    assert cab[:, 0].any() or cab[:, -1].any()
    assert (frame0.masks["torso"] | frame0.masks["chair"])[-1].any()  # the patient's too
    np.testing.assert_allclose(frame0.T_cam_head, invert(T_BASE_CAM) @ T_BASE_HEAD0, atol=1e-12)


def test_cabinet_front_at_the_depth_band_edge_and_walls_in_range_over_seeds():
    for seed in range(4):
        rig = ClinicRig(seed, noise="ideal")
        f = rig.frame()
        L = rig.scene.layout
        u = KINECT_V2.width - 15 if L.cabinet_side > 0 else 15
        v = KINECT_V2.height // 2
        assert 1.5 <= L.cabinet_depth_m <= 1.7
        assert f.masks["cabinet"][v, u]
        assert f.depth_mm[v, u] / 1000.0 == pytest.approx(L.cabinet_depth_m, abs=0.002)
        z = f.depth_mm[f.masks["wall"] & (f.depth_mm > 0)] / 1000.0
        assert z.min() >= 1.0 and z.max() <= 3.2, (seed, z.min(), z.max())
        for name in ("torso", "chair", "headrest", "wall", "floor", "cabinet"):
            assert f.masks[name].sum() > 300, (seed, name)


def test_the_scene_never_hides_the_face():
    # Default layout and several seeds, head at rest and turned: the head's pixels are those it
    # has with every clinic object hidden.
    for seed in (0, 1, 2):
        rig = ClinicRig(seed, noise="ideal")
        for T in (T_BASE_HEAD0, head_turned(20.0, 10.0), head_turned(-20.0, -8.0)):
            with_scene = rig.frame(0.0, T).masks["head"]
            for name in rig.renderer.names:
                if name.startswith(PREFIX):
                    rig.renderer.set_visible(name, False)
            alone = rig.frame(0.0, T).masks["head"]
            for name in rig.renderer.names:
                rig.renderer.set_visible(name, True)
            lost = alone & ~with_scene
            assert alone.sum() > 2500
            # Only where the neck meets the underside of the jaw, a few pixels at most.
            assert lost.sum() <= 0.01 * alone.sum(), (seed, lost.sum())


def test_headrest_touches_the_back_of_the_head_at_rest():
    rig = ClinicRig(3, noise="ideal")
    v = rig.head_vertices
    lo = rig.scene.meshes["headrest"][0].min(axis=0)
    hi = rig.scene.meshes["headrest"][0].max(axis=0)
    over = (v[:, 1] >= lo[1]) & (v[:, 1] <= hi[1]) & (v[:, 2] >= lo[2]) & (v[:, 2] <= hi[2])
    # The pad's front is the head's rearmost point over it: in contact, not inside.
    assert hi[0] == pytest.approx(v[over, 0].min(), abs=1e-12)
    assert hi[0] < 0.0
    # It stays there when the head moves: it is static.
    f0 = rig.frame(0.0)
    f1 = rig.frame(0.0, head_turned(25.0, 0.0))
    both = f0.masks["headrest"] & f1.masks["headrest"]
    assert both.sum() > 300


def test_torso_stays_still_while_the_head_turns_and_the_neck_follows_both():
    rig = ClinicRig(0, noise="ideal")
    rest = rig.frame(1.0)
    turned = rig.frame(1.0, head_turned(25.0, 12.0))
    # The head truth moved...
    angle = np.degrees(Rotation.from_matrix(
        (invert(rest.T_cam_head) @ turned.T_cam_head)[:3, :3]
    ).magnitude())  # fmt: skip
    assert angle == pytest.approx(np.hypot(25.0, 12.0), abs=1.0)
    # ...the torso's pixels did not (same time: same breath and drift), except where the head
    # or neck now covers or uncovers them.
    both = rest.masks["torso"] & turned.masks["torso"]
    near_head = rest.masks["head"] | turned.masks["head"] | rest.masks["neck"]
    near_head |= turned.masks["neck"]
    import cv2

    near_head = cv2.dilate(near_head.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
    far = both & ~near_head
    assert far.sum() > 10000
    assert np.array_equal(rest.depth_mm[far], turned.depth_mm[far])
    # The neck: its top rings are carried by the head, its bottom rings by the torso.
    scene = rig.scene
    T_head = head_turned(25.0, 12.0)
    nv = scene.neck_vertices(1.0, T_head)
    rest_seat = scene._neck_rest
    w = scene._neck_weight
    top, bottom = w == 1.0, w == 0.0
    assert top.any() and bottom.any()
    np.testing.assert_allclose(nv[top], rest_seat[top] @ T_head[:3, :3].T + T_head[:3, 3])
    T_torso = scene.T_world_seat @ scene.T_seat_torso(1.0) @ invert(scene.T_seat_torso0)
    np.testing.assert_allclose(nv[bottom], rest_seat[bottom] @ T_torso[:3, :3].T + T_torso[:3, 3])


def test_breathing_moves_the_chest_a_few_mm_at_its_frequency():
    rig = ClinicRig(0, noise="ideal")
    L = rig.scene.layout
    assert 0.2 <= L.breath_hz <= 0.3
    assert 0.0015 <= L.breath_chest_m <= 0.003
    # Geometry: the chest's vertices move by the amplitude, forward, at the frequency.
    d = rig.scene.torso_vertices(
        0.25 / L.breath_hz - L.breath_phase_rad / (2 * np.pi * L.breath_hz)
    )
    disp = d - rig.scene._torso_rest
    assert np.abs(disp).max() == pytest.approx(L.breath_chest_m, rel=0.02)
    # Rendered: the depth of the chest's pixels over 12 s (3 breaths) with the head still.
    first = rig.frame(0.0)
    chest = first.masks["torso"].copy()
    v, u = np.nonzero(chest)
    band = (v > v.min() + 40) & (v < v.min() + 90) & (np.abs(u - u.mean()) < 40)
    pick = (v[band], u[band])
    assert len(pick[0]) > 1000
    t = np.arange(0.0, 12.0, 0.2)
    z = np.array([rig.frame(ti).depth_mm[pick].astype(float).mean() for ti in t])
    z -= np.polyval(np.polyfit(t, z, 2), t)  # the slow drift out
    spectrum = np.abs(np.fft.rfft(z * np.hanning(len(z))))
    freqs = np.fft.rfftfreq(len(z), 0.2)
    f_peak = freqs[np.argmax(spectrum[1:]) + 1]
    assert f_peak == pytest.approx(L.breath_hz, abs=1.0 / 12.0)  # the FFT's resolution
    assert 1.0 <= z.max() - z.min() <= 8.0  # a few mm, peak to peak, seen from the camera


def test_the_torso_drifts_slowly_on_its_own():
    rig = ClinicRig(5, noise="ideal")
    s = rig.scene
    p = np.array([s.T_seat_torso(t)[:3, 3] for t in np.arange(0.0, 60.0, 0.5)])
    span = np.ptp(p, axis=0)
    assert np.all(span > 0.0005) and np.all(span < 0.008)  # mm-scale, every axis
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / 0.5
    assert speed.max() < 0.002  # slow: < 2 mm/s


def test_seeds_vary_the_layout_and_repeat_exactly():
    a, b = clinic_layout(0), clinic_layout(1)
    assert a == clinic_layout(0) and a != b
    differing = [k for k in a.__dataclass_fields__ if getattr(a, k) != getattr(b, k)]
    assert len(differing) > 20
    f0 = render_clinic_frame(0, noise="nominal")
    f0_again = render_clinic_frame(0, noise="nominal")
    f1 = render_clinic_frame(1, noise="nominal")
    assert np.array_equal(f0.depth_mm, f0_again.depth_mm)
    changed = np.abs(f0.depth_mm.astype(int) - f1.depth_mm.astype(int)) > 50
    assert changed.mean() > 0.2  # the room moved, not only the noise
    assert not np.array_equal(f0.masks["cabinet"], f1.masks["cabinet"])


def test_library_head_and_validation():
    f = render_clinic_frame(2, head="large_broad", noise="harsh")
    assert f.masks["head"].sum() > 2500 and f.masks["torso"].sum() > 5000
    with pytest.raises(ValueError, match="scene must be one of"):
        SimWorld(scene="garden", render_robot=False)
    with pytest.raises(ValueError, match="T_world_head"):
        ClinicRig(0).frame(0.0, np.eye(3))


def test_world_with_the_clinic_renders_the_arm_head_and_room_with_head_truth():
    # The same rig in both scenes: the clinic adds the room and keeps the head, the coil and
    # the arm's pixels (the arm is drawn where it can hide the head or coil, as before).
    frames = {}
    for scene in ("empty", "clinic"):
        w = SimWorld(noise=KinectNoise.off(), scene=scene, scene_seed=4)
        try:
            w.step(0.5)
            frames[scene] = (w.render(), w.renderer.names, w.truth(), w.T_base_seat)
        finally:
            w.close()
    f, names, truth, seat = frames["clinic"]
    ids = f.object_ids
    for element in ("torso", "headrest", "wall", "cabinet"):
        idx = [names.index(PREFIX + p) for p in ELEMENTS[element]]
        assert np.isin(ids, idx).sum() > 300, element
    f_empty, names_empty, truth_empty, _ = frames["empty"]
    for name in ("head", "coil"):
        here = ids == names.index(name)
        there = f_empty.object_ids == names_empty.index(name)
        assert here.sum() > 100 and np.array_equal(here, there), name
    links = np.isin(ids, [i for i, n in enumerate(names) if n.startswith("link:")])
    links_empty = np.isin(
        f_empty.object_ids, [i for i, n in enumerate(names_empty) if n.startswith("link:")]
    )
    assert np.array_equal(links, links_empty)
    np.testing.assert_allclose(truth["T_base_head"], truth_empty["T_base_head"])
    np.testing.assert_allclose(seat, T_BASE_HEAD0)


def test_world_view_around_the_head_keeps_the_room_and_follows_a_head_that_leaves_it():
    # The clinic's view (view_margin_m): the head, coil and headrest inside it, the whole
    # frame still showing the room (from the kept whole frames), the view moved with a head
    # that leaves it, none while the board is on.
    w = SimWorld(noise="nominal", scene="clinic", scene_seed=2, view_margin_m=0.15,
                 view_fill_frames=2)  # fmt: skip
    try:
        names = w.renderer.names
        for _ in range(4):
            f = w.render()
        u0, u1, v0, v1 = clip = w.renderer.clip
        inside = np.zeros(f.depth_mm.shape, dtype=bool)
        inside[v0:v1, u0:u1] = True
        for name in ("head", "coil"):
            assert (f.object_ids == names.index(name)).sum() > 100, name
        assert not (f.object_ids[~inside] >= 0).any()  # cast inside the view only
        headrest = [names.index(PREFIX + p) for p in ELEMENTS["headrest"]]
        assert np.isin(f.object_ids, headrest).sum() > 100
        assert (f.depth_mm[~inside] > 0).mean() > 0.9  # the room is still there
        assert inside.mean() < 0.2
        T_away = w.T_base_head.copy()
        T_away[:3, 3] += [0.15, 0.0, 0.0]
        w.T_base_head = T_away
        f = w.render()
        assert w.renderer.clip != clip
        assert (f.object_ids == names.index("head")).sum() > 100
    finally:
        w.close()
    board = SimWorld(tool="board", scene="clinic", view_margin_m=0.15)
    try:
        assert board.view_margin_m is None and board.renderer.clip is None
    finally:
        board.close()
    with pytest.raises(ValueError, match="view_margin_m must be >= 0"):
        SimWorld(scene="clinic", view_margin_m=-0.1)


def test_rig_head_may_talk():
    # deformable=True: the jaw moves in the frames, the room does not.
    from tmsbot.sim.head_library import head_shape

    head = head_shape("average")
    rig = ClinicRig(1, head, "ideal", deformable=True)
    f0 = rig.frame(0.0)
    rig.renderer.set_vertices("head", head.face_vertices("talk", 0.25))
    f1 = rig.frame(0.0)
    moved = f0.depth_mm != f1.depth_mm
    assert moved[f0.masks["head"]].sum() > 50
    assert not moved[f0.masks["wall"] & f1.masks["wall"]].any()
    with pytest.raises(ValueError, match="deformable needs a library head"):
        ClinicRig(1, None, "ideal", deformable=True)


def test_scene_setting_defaults_to_empty_and_takes_the_env(monkeypatch):
    assert SimSettings().scene == "empty"
    monkeypatch.setenv("TMSBOT_SIM_SCENE", "clinic")
    monkeypatch.setenv("TMSBOT_SIM_SCENE_SEED", "7")
    s = SimSettings()
    assert s.scene == "clinic" and s.scene_seed == 7
    with pytest.raises(ValueError, match="scene"):
        SimSettings(scene="garden")


def test_box_mesh_is_closed_and_outward():
    v, f = box_mesh(np.array([0.0, -1.0, 2.0]), np.array([0.5, 1.0, 2.25]))
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    # Signed volume by the divergence theorem: positive for outward triangles.
    volume = np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0
    assert volume == pytest.approx(0.5 * 2.0 * 0.25, rel=1e-12)
    normals = np.cross(b - a, c - a)
    centre = v.mean(axis=0)
    assert np.all(np.einsum("ij,ij->i", normals, (a + b + c) / 3.0 - centre) > 0.0)
    with pytest.raises(ValueError, match="hi > lo"):
        box_mesh(np.zeros(3), np.array([1.0, 0.0, 1.0]))
