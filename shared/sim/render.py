"""RGB and metric depth of several fixed cameras, rendered side by side in one offscreen pass.

One `mjv_updateScene` per frame (the geometry is the same for every camera), one `mjr_render` per
camera into its own viewport of a (S, n*S) buffer, and a single `mjr_readPixels` for colour and depth
together. That is cheaper than `mujoco.Renderer`, which updates the scene and reads the buffer once per
camera and per modality.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Sequence

import mujoco
import numpy as np
from numpy.typing import NDArray


class MultiViewRenderer:
    """Renders `cameras` (ids of fixed cameras) of whatever model is bound, each `size` x `size` pixels.

    The GL context lives as long as the renderer; `bind` swaps the model (a new scene is compiled for
    every episode) and only rebuilds the cheap MuJoCo rendering context.
    """

    def __init__(self, size: int, n_views: int) -> None:
        if size <= 0 or n_views <= 0:
            raise ValueError(f"size and n_views must be positive, got {size}, {n_views}")
        self.size = size
        self.n_views = n_views
        self._gl: mujoco.GLContext | None = mujoco.GLContext(size * n_views, size)
        self._gl.make_current()
        self._ctx: mujoco.MjrContext | None = None
        self._scene: mujoco.MjvScene | None = None
        self._model: mujoco.MjModel | None = None
        self._cams: list[mujoco.MjvCamera] = []
        self._option = mujoco.MjvOption()
        self._rgb = np.empty((size, size * n_views, 3), np.uint8)
        self._depth = np.empty((size, size * n_views), np.float32)
        self._full = mujoco.MjrRect(0, 0, size * n_views, size)
        self._rects = [mujoco.MjrRect(i * size, 0, size, size) for i in range(n_views)]

    def bind(self, model: mujoco.MjModel, cameras: Sequence[int]) -> None:
        """Render `model` from `cameras` from now on (their count must equal `n_views`)."""
        if len(cameras) != self.n_views:
            raise ValueError(f"expected {self.n_views} cameras, got {len(cameras)}")
        need = self.size * self.n_views
        if model.vis.global_.offwidth < need or model.vis.global_.offheight < self.size:
            raise ValueError(
                f"model offscreen buffer {model.vis.global_.offwidth}x{model.vis.global_.offheight} "
                f"is smaller than {need}x{self.size}; set visual/global offwidth, offheight"
            )
        self._gl.make_current()
        self._free_context()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=max(256, 2 * model.ngeom))
        self._model = model
        self._cams = []
        for cam_id in cameras:
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = int(cam_id)
            self._cams.append(cam)
        near = model.vis.map.znear * model.stat.extent
        far = model.vis.map.zfar * model.stat.extent
        # Inverse of the perspective depth mapping used with mjDEPTH_ZEROFAR (as in mujoco.Renderer).
        self._c = np.float32(0.5 * (far + near) / (far - near) - 0.5)
        self._d = np.float32(far * near / (far - near))

    def render(self, data: mujoco.MjData) -> tuple[NDArray[np.uint8], NDArray[np.float32]]:
        """(n, S, S, 3) uint8 colour and (n, S, S) float32 depth in metres along the optical axis.

        The returned arrays are views into reused buffers: copy them to keep them past the next call.
        """
        if self._ctx is None or self._scene is None or self._model is None:
            raise RuntimeError("MultiViewRenderer.render called before bind")
        self._gl.make_current()
        mujoco.mjv_updateScene(
            self._model, data, self._option, None, self._cams[0], mujoco.mjtCatBit.mjCAT_ALL, self._scene
        )
        for i, (cam, rect) in enumerate(zip(self._cams, self._rects, strict=True)):
            if i:
                mujoco.mjv_updateCamera(self._model, data, cam, self._scene)
            mujoco.mjr_render(rect, self._scene, self._ctx)
        mujoco.mjr_readPixels(self._rgb, self._depth, self._full, self._ctx)
        s = self.size
        # OpenGL rows start at the bottom.
        rgb = self._rgb[::-1].reshape(s, self.n_views, s, 3).transpose(1, 0, 2, 3)
        depth = self._d / (self._depth[::-1] + self._c)
        return np.ascontiguousarray(rgb), depth.reshape(s, self.n_views, s).transpose(1, 0, 2)

    def _free_context(self) -> None:
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None

    def close(self) -> None:
        if self._gl is None:
            return
        self._gl.make_current()
        self._free_context()
        self._gl.free()
        self._gl = None
