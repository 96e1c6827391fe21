"""camera service: one frame source (sim keys, an MCAP replay, a real device) onto the camera keys.

``camera/depth`` (DepthFrame with intrinsics), ``camera/ir`` and ``camera/intrinsics`` (~1 Hz and
on change), with optional temporal and depth-edge filters (off by default).
"""
