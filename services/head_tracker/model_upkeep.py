"""The head tracker's model kept current: registration to the fused model (through its frame
M), each accepted frame fused into it, H_track re-anchored to the initial reference, and the
pixels that stay still while the head moves segmented out."""

from __future__ import annotations

import numpy as np

from tmsbot.schemas.geometry import invert

from .register import Registration


class ModelUpkeep:
    """The model's part of :class:`~tmsbot.services.head_tracker.tracker.HeadTracker`: it reads
    and keeps the state the tracker's ``__init__`` and reference build set (the model, the
    registrar, the anchor, the segmenter and background, ``T_model_head``)."""

    def _register(self, p: np.ndarray, T_cam_head: np.ndarray, **kw) -> Registration:
        """Register ``p`` to the model from a guess of T_cam_head; the result is T_cam_head."""
        reg = self._registrar.register(p, T_cam_head @ self._T_head_model, **kw)
        return Registration(
            reg.T_cam_head @ self.T_model_head,
            reg.fitness,
            reg.inlier_rmse_m,
            reg.iterations,
            reg.n_points,
            reg.cov_head,
        )

    def fuse_pending(self) -> None:
        """Fuse the last accepted frame into the model (a no-op when it is done already).

        :meth:`update` leaves the fusion of the frame it tracked pending, so that a caller on a
        latency-critical path publishes the pose first and fuses after (the node does); the
        next :meth:`update` fuses whatever is still pending before it registers, so the poses
        are the same either way.
        """
        pending, self._pending_fusion = self._pending_fusion, None
        if pending is not None:
            self._fuse(*pending)
        camera, self._pending_camera = self._pending_camera, None
        if camera is not None and self._camera is not None and self._camera.ready:
            centre = None if self._last is None else self._last[1][:3, 3]
            self._camera.check(camera[0], centre, self.reference.radius_m, camera[1])

    def _fuse(self, p: np.ndarray, T_cam_head: np.ndarray, depth_mm: np.ndarray) -> None:
        """Fuse an accepted frame into the model; refresh the registrar and the anchor."""
        model, f = self.model, self.s.fusion
        self._tracked += 1
        if self._tracked % f.fuse_every:
            return
        self._segment(depth_mm, T_cam_head)
        if model is None:
            return
        T_cam_model = T_cam_head @ self._T_head_model
        model.fuse(p, invert(T_cam_model))
        if model.frames_fused % f.refresh_every == 0:
            model.refresh()
            self._registrar.set_surface(model.depth_grid_m, model.normal_grid, model.rigid_weight)
        if model.frames_fused % f.anchor_every == 0:
            # The initial reference's points (H_track) registered to the model give T_model_head.
            anchor = self._anchor_points
            if self.not_head is not None:
                anchor = anchor[~self.not_head.ravel()[self._anchor_px]]
            reg = self._registrar.register(anchor, self._T_head_model, max_iterations=5)
            self._T_head_model = reg.T_cam_head  # "camera" = H_track here: T_head_model
            self.T_model_head = invert(self._T_head_model)

    def _segment(self, depth_mm: np.ndarray, T_cam_head: np.ndarray) -> None:
        """Weigh the frame's evidence of which model pixels stay still while the head moves;
        drop those found still from the model, the registrar's surface and the anchor, and
        make them background (segment.MotionSegmenter)."""
        seg = self._segmenter
        if seg is None:
            return
        ref = self.reference
        model_z = ref.depth_grid_m if self.model is None else self.model.depth_grid_m
        if self.not_head is not None and self.model is None:
            model_z = np.where(self.not_head, 0.0, model_z)
        T_model_cam0 = np.eye(4)
        T_model_cam0[:3, 3] = -ref.T_cam_head0[:3, 3]
        drop = seg.update(depth_mm, model_z, T_cam_head @ self._T_head_model, T_model_cam0)
        if self.not_head is not None:
            drop &= ~self.not_head
        if not drop.any():
            return
        self.not_head = drop if self.not_head is None else self.not_head | drop
        self._background[drop] = model_z[drop]  # still: its depth in the camera is the model's
        if self.model is not None:
            self.model.drop(drop)
            m = self.model
            self._registrar.set_surface(m.depth_grid_m, m.normal_grid, m.rigid_weight)
        else:
            keep = ~self.not_head
            self._registrar.set_surface(
                np.where(keep, ref.depth_grid_m, 0.0), ref.normal_grid * keep[..., None]
            )
