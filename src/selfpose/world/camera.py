"""The simulated wrist camera: PyBullet's TinyRenderer with shadows, then the sensor model.

The world renders with its own renderer (TinyRenderer, CPU, no OpenGL), never
with the system's, so that a sim-to-sim gap exists as a sim-to-real one does.
The camera sits where the hand truly is (true joints, true mount); the frame it
returns carries the pose the robot *believes* (forward kinematics of noisy
joint readings and the calibrated hand-eye transform).

OpenCV ↔ OpenGL: the view matrix is ``diag(1, −1, −1, 1) · T_cam_world`` (OpenGL
cameras look down −z with y up); the projection matrix is built from K so that
TinyRenderer's pixel (u, v) shows exactly the ray of OpenCV pixel centre (u, v).
TinyRenderer samples pixel corners, not centres, and fills rows bottom-up; the
offsets below were checked against ray casting to 1e-7 m (see tests).
Its depth buffer holds window z in [0, 1], converted to metric z by
z = near·far / (far − (far − near)·d).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pybullet as p

from selfpose.geometry import invert
from selfpose.interfaces import Camera, Frame
from selfpose.world import sensor
from selfpose.world.config import WorldConfig
from selfpose.world.robot import SimRobot, camera_mount
from selfpose.world.scene import HAND_LINK, Scene

_GL_FROM_CV = np.diag([1.0, -1.0, -1.0, 1.0])


def opengl_view_matrix(T_world_cam: np.ndarray) -> list[float]:
    """PyBullet view matrix (16 floats, column-major) of an OpenCV camera pose ``T_world_cam`` (4, 4)."""
    V = _GL_FROM_CV @ invert(T_world_cam)
    return V.T.reshape(-1).tolist()


def opengl_projection_matrix(K: np.ndarray, width: int, height: int, near: float, far: float) -> list[float]:
    """PyBullet projection matrix (16 floats, column-major) for intrinsics K (3, 3) at ``width``×``height``.

    The x offset uses cx (TinyRenderer samples at pixel corners), the y offset cy + 1
    (its rows are flipped after sampling); with these, rendered pixel (u, v) shows
    OpenCV pixel centre (u, v).
    """
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    P = np.array([
        [2 * fx / width, 0.0, 1.0 - 2 * cx / width, 0.0],
        [0.0, 2 * fy / height, 2 * (cy + 1.0) / height - 1.0, 0.0],
        [0.0, 0.0, -(far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, -1.0, 0.0],
    ])
    return P.T.reshape(-1).tolist()


def linearize_depth(buffer: np.ndarray, near: float, far: float) -> np.ndarray:
    """Metric z (H, W) metres from an OpenGL depth buffer (H, W) in [0, 1]; the far plane (nothing) → 0."""
    d = np.asarray(buffer, dtype=np.float64)
    z = near * far / (far - (far - near) * d)
    return np.where(d < 1.0 - 1e-7, z, 0.0)


@dataclass
class Rendering:
    """A clean rendering. rgb (H, W, 3) uint8; depth (H, W) float64 metres, 0 = nothing; body (H, W) int32 ids, −1 = none."""

    rgb: np.ndarray
    depth: np.ndarray
    body: np.ndarray


class SimCamera(Camera):
    """A D415-like camera on the Panda's hand, behind the :class:`~selfpose.interfaces.Camera` interface."""

    def __init__(self, scene: Scene, robot: SimRobot, config: WorldConfig):
        self._scene = scene
        self._robot = robot
        self._cam = config.camera
        self._sensor = config.sensor
        self._light = config.light
        self._K = self._cam.K()
        self._T_hand_cam = camera_mount(config.camera)
        self._rng = config.rng("sensor")
        self._gains = sensor.initial_white_balance(self._sensor, self._rng)
        self._last_capture: float | None = None

    @property
    def K(self) -> np.ndarray:
        return self._K.copy()

    @property
    def resolution(self) -> tuple[int, int]:
        return self._cam.width, self._cam.height

    # world-internal: the oracle and the tour use these
    def _true_pose(self) -> np.ndarray:
        return self._scene.link_pose(HAND_LINK) @ self._T_hand_cam

    def _render(self, T_base_cam: np.ndarray) -> Rendering:
        w, h = self.resolution
        c, lt = self._cam, self._light
        light = np.asarray(lt.direction, dtype=np.float64)
        light = light / np.linalg.norm(light)
        _, _, rgba, depth, seg = p.getCameraImage(
            w, h, viewMatrix=opengl_view_matrix(T_base_cam),
            projectionMatrix=opengl_projection_matrix(self._K, w, h, c.near, c.far),
            lightDirection=light.tolist(), lightColor=list(lt.color), lightDistance=lt.distance,
            shadow=1 if lt.shadows else 0, lightAmbientCoeff=lt.ambient, lightDiffuseCoeff=lt.diffuse,
            lightSpecularCoeff=lt.specular, renderer=p.ER_TINY_RENDERER, physicsClientId=self._scene.client)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
        z = linearize_depth(np.asarray(depth, dtype=np.float64).reshape(h, w), c.near, c.far)
        body = np.asarray(seg, dtype=np.int64).reshape(h, w)
        body = np.where(body >= 0, body & ((1 << 24) - 1), -1).astype(np.int32)
        return Rendering(rgb, z, body)

    def capture(self) -> Frame:
        """Wait for the next frame time (the arm holds still meanwhile), render, apply the sensor model."""
        interval = self._cam.frame_interval
        if self._last_capture is not None:
            remaining = self._last_capture + interval - self._scene.time
            if remaining > 0:
                self._scene.step(int(np.ceil(remaining / self._scene.config.physics.time_step - 1e-9)))
        self._last_capture = self._scene.time
        T_true = self._true_pose()
        r = self._render(T_true)
        rgb, depth = self._apply_sensor(r, T_true)
        q = self._robot.joint_positions()
        frame = Frame(rgb=rgb, depth=depth, K=self.K, T_base_cam=self._robot.forward_kinematics(q, "camera"),
                      timestamp=float(self._scene.time), joint_positions=q,
                      frame_id=self._scene.record_capture(T_true, self._K, r.body))
        return frame

    def _apply_sensor(self, r: Rendering, T_base_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cfg = self._sensor
        if not cfg.enabled:
            return r.rgb, r.depth.astype(np.float32)
        metallic = np.zeros(r.body.shape, bool)
        shininess = np.ones(r.body.shape)
        for obj in self._scene.objects.values():
            if obj.metallic:
                m = r.body == obj.body
                metallic |= m
                shininess[m] = float(np.clip(obj.shininess, 2.0, cfg.glare_shininess))
        highlight = None
        if metallic.any():
            # only metallic pixels shine: work on their bounding box (a shifted principal point)
            vs, us = np.nonzero(metallic)
            v0, v1 = max(vs.min() - 2, 0), min(vs.max() + 3, metallic.shape[0])
            u0, u1 = max(us.min() - 2, 0), min(us.max() + 3, metallic.shape[1])
            K_crop = self._K.copy()
            K_crop[0, 2] -= u0
            K_crop[1, 2] -= v0
            light_cam = T_base_cam[:3, :3].T @ np.asarray(self._light.direction, dtype=np.float64)
            highlight = np.zeros(metallic.shape)
            highlight[v0:v1, u0:u1] = sensor.specular_highlight(r.depth[v0:v1, u0:u1], K_crop, light_cam,
                                                                shininess[v0:v1, u0:u1])
        self._gains = sensor.drift_white_balance(self._gains, cfg, self._rng)
        rgb = sensor.noisy_color(r.rgb, cfg, self._rng, self._gains, highlight, metallic,
                                 np.asarray(self._light.color))
        depth = sensor.noisy_depth(r.depth, self._K, cfg, self._rng, metallic, highlight)
        return rgb, depth
