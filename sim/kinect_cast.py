"""Casting a camera's rays at the renderer's objects: the pixel rectangle an object may cover, a
mesh's nearest hits over such a rectangle, a checkerboard plate's analytic hits and its IR albedo
super-sampled at the squares' edges.

``k`` is the camera's ``sim.kinect.Intrinsics``; rectangles are ``(u0, u1, v0, v1)`` pixels with
exclusive ends.
"""

from __future__ import annotations

import numpy as np

from tmsbot.sim.kinect_scene import Board, Mesh


def intersect(a, b) -> tuple[int, int, int, int] | None:
    """The overlap of pixel rectangles ``a`` and ``b`` (u0, u1, v0, v1), None if empty."""
    u0, u1, v0, v1 = max(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), min(a[3], b[3])
    return None if u0 >= u1 or v0 >= v1 else (u0, u1, v0, v1)


def sphere_bbox(k, centre_cam: np.ndarray, radius: float) -> tuple[int, int, int, int] | None:
    """Conservative pixel rectangle (u0, u1, v0, v1) (exclusive ends) of a sphere."""
    x, y, z = centre_cam
    if z + radius <= 1e-6:
        return None  # entirely behind the camera
    if z - radius <= 1e-3:
        return 0, k.width, 0, k.height
    zs = np.array([z - radius, z + radius])
    xs = np.array([x - radius, x + radius])
    ys = np.array([y - radius, y + radius])
    ratio_x = (xs[:, None] / zs[None, :]).ravel()
    ratio_y = (ys[:, None] / zs[None, :]).ravel()
    u0 = int(np.floor(k.cx + k.fx * ratio_x.min()))
    u1 = int(np.ceil(k.cx + k.fx * ratio_x.max())) + 1
    v0 = int(np.floor(k.cy + k.fy * ratio_y.min()))
    v1 = int(np.ceil(k.cy + k.fy * ratio_y.max())) + 1
    u0, v0 = max(u0, 0), max(v0, 0)
    u1, v1 = min(u1, k.width), min(v1, k.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def corners_bbox(k, corners: np.ndarray, T_cam_obj: np.ndarray):
    """Pixel rectangle of the convex hull of ``corners`` (object frame); ``"sphere"`` when
    some corner is not in front of the camera (the caller falls back), None when all are
    behind it."""
    pc = corners @ T_cam_obj[:3, :3].T + T_cam_obj[:3, 3]
    if np.all(pc[:, 2] <= 1e-6):
        return None
    if np.any(pc[:, 2] <= 1e-3):
        return "sphere"
    u = k.cx + k.fx * pc[:, 0] / pc[:, 2]
    v = k.cy + k.fy * pc[:, 1] / pc[:, 2]
    u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, k.width)
    v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, k.height)
    if u0 >= u1 or v0 >= v1:
        return None
    return u0, u1, v0, v1


def board_bbox(k, board: Board, T_cam_obj: np.ndarray):
    """Pixel rectangle of ``board``'s plate, None when behind the camera."""
    hx, hy = board.half_size
    corners = np.array([[-hx, -hy, 0.0], [hx, -hy, 0.0], [hx, hy, 0.0], [-hx, hy, 0.0]])
    box = corners_bbox(k, corners, T_cam_obj)
    if box == "sphere":
        return 0, k.width, 0, k.height
    return box


def cast_mesh(o3d, k, dirs_z1_f32, nthreads, index, mesh: Mesh, T_cam_obj, box, buffers) -> bool:
    """Cast mesh ``mesh``'s parts over pixel rectangle ``box`` and keep the nearer hits in
    ``buffers`` (depth, normal_cam, albedo, ids, absorbing); True if any pixel was won. The
    rays are ``dirs_z1_f32`` (H, W, 3) float32, camera frame, z = 1; ``nthreads`` open3d's."""
    depth, normal_cam, albedo, ids, absorbing = buffers
    T_obj_cam = np.linalg.inv(T_cam_obj)
    R_obj_cam = T_obj_cam[:3, :3].T.astype(np.float32)
    won = False
    for part in mesh.parts:
        u0, u1, v0, v1 = box
        if len(mesh.parts) > 1:
            sub = corners_bbox(k, part.corners, T_cam_obj)
            if sub is None:
                continue
            if sub != "sphere":
                u0, u1 = max(u0, sub[0]), min(u1, sub[1])
                v0, v1 = max(v0, sub[2]), min(v1, sub[3])
                if u0 >= u1 or v0 >= v1:
                    continue
        rays = np.empty((v1 - v0, u1 - u0, 6), dtype=np.float32)
        rays[..., :3] = T_obj_cam[:3, 3]
        rays[..., 3:] = dirs_z1_f32[v0:v1, u0:u1] @ R_obj_cam
        hit = part.scene.cast_rays(o3d.core.Tensor(rays), nthreads=nthreads)
        t = hit["t_hit"].numpy()  # in units of the z = 1 ray: depth directly
        win = depth[v0:v1, u0:u1]
        closer = t < win
        if not closer.any():
            continue
        won = True
        win[closer] = t[closer]
        n_obj = hit["primitive_normals"].numpy()[closer]
        normal_cam[v0:v1, u0:u1][closer] = n_obj @ T_cam_obj[:3, :3].T
        albedo[v0:v1, u0:u1][closer] = mesh.albedo
        ids[v0:v1, u0:u1][closer] = index
        if mesh.absorbing is not None:
            prim = hit["primitive_ids"].numpy()[closer].astype(np.int64)
            if part.triangle_index is not None:
                prim = part.triangle_index[prim]
            absorbing[v0:v1, u0:u1][closer] = mesh.absorbing[prim]
        else:
            absorbing[v0:v1, u0:u1][closer] = False
    return won


def board_hits(board: Board, T_cam_obj: np.ndarray, d: np.ndarray):
    """Depth (inf = miss), camera-frame normal (3,) and centre albedo for rays ``d``."""
    n = T_cam_obj[:3, 2]
    p0 = T_cam_obj[:3, 3]
    denom = d @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (p0 @ n) / denom  # depth, since rays have z = 1
    ok = np.isfinite(t) & (t > 1e-6)
    pts = d * np.where(ok, t, 0.0)[..., None] - p0
    lx = pts @ T_cam_obj[:3, 0]
    ly = pts @ T_cam_obj[:3, 1]
    hx, hy = board.half_size
    ok &= (np.abs(lx) <= hx) & (np.abs(ly) <= hy)
    # The camera on the printed (+z) side sees the squares, else the uniform back.
    a = board_albedo(board, lx, ly) if p0 @ n < 0.0 else np.full(t.shape, board.albedo_back)
    return np.where(ok, t, np.inf), n, a


def board_albedo(board: Board, lx: np.ndarray, ly: np.ndarray) -> np.ndarray:
    """Printed albedo at plate coordinates ``lx``, ``ly`` (m, board frame), any shape."""
    ix = np.floor((lx + 0.5 * board.cols * board.square_m) / board.square_m)
    iy = np.floor((ly + 0.5 * board.rows * board.square_m) / board.square_m)
    inside = (ix >= 0) & (ix < board.cols) & (iy >= 0) & (iy < board.rows)
    black = inside & ((ix + iy) % 2 == 0)
    return np.where(black, board.albedo_black, board.albedo_white)


def supersample_board_albedo(k, s, index, board, T_cam_obj, box, ids, albedo):
    """Replace the albedo of board pixels near an albedo edge by a s x s sub-ray mean (``s``
    sub-rays per pixel side; ``ids`` and ``albedo`` the frame's (H, W) buffers)."""
    n, p0 = T_cam_obj[:3, 2], T_cam_obj[:3, 3]
    if s <= 1 or p0 @ n >= 0.0:
        return  # back face towards the camera: uniform, nothing to anti-alias
    u0, u1, v0, v1 = box
    mask = ids[v0:v1, u0:u1] == index
    a = np.pad(albedo[v0:v1, u0:u1], 1, mode="edge")
    m = np.pad(mask, 1, constant_values=False)
    centre = a[1:-1, 1:-1]
    edge = np.zeros_like(mask)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            sl = (slice(1 + dv, a.shape[0] - 1 + dv), slice(1 + du, a.shape[1] - 1 + du))
            edge |= (a[sl] != centre) | ~m[sl]
    edge &= mask
    if not edge.any():
        return
    vs, us = np.nonzero(edge)
    vs, us = vs + v0, us + u0
    offs = (np.arange(s) + 0.5) / s - 0.5
    ou, ov = np.meshgrid(offs, offs)
    uu = us[:, None] + ou.ravel()[None, :]
    vv = vs[:, None] + ov.ravel()[None, :]
    d = np.stack([(uu - k.cx) / k.fx, (vv - k.cy) / k.fy, np.ones_like(uu)], -1)
    t = (p0 @ n) / (d @ n)
    pts = d * t[..., None] - p0
    lx = pts @ T_cam_obj[:3, 0]
    ly = pts @ T_cam_obj[:3, 1]
    hx, hy = board.half_size
    sub = board_albedo(board, lx, ly)
    # Sub-rays off the plate see whatever lies behind; approximate it by the background (0).
    sub = np.where((np.abs(lx) <= hx) & (np.abs(ly) <= hy), sub, 0.0)
    albedo[vs, us] = sub.mean(axis=1)
