"""The PyBullet cell: one DIRECT client with the floor, the table, the Panda and the objects.

World-internal. Robot, camera, workspace and oracle all act on one
:class:`Scene`; the pipeline never sees it. PyBullet's world frame is the robot
base frame (see :mod:`selfpose.world.config`).

Object bodies have their inertial frame at the mesh's centre of mass, so
PyBullet's base pose is the COM pose; :meth:`Scene.object_pose` converts it back
to the object-model frame ``T_base_obj``, which is what everybody else uses.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data

from selfpose.geometry import make_transform
from selfpose.objects.model import ObjectModel
from selfpose.rotations import matrix_to_quaternion, quaternion_to_matrix
from selfpose.world.assets import WorldAssets, floor_texture, wood_texture
from selfpose.world.config import WorldConfig

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
HAND_LINK = 8
GRASP_LINK = 11


def pose_to_matrix(position, quaternion_xyzw) -> np.ndarray:
    """PyBullet (position, quaternion x y z w) → 4×4 transform."""
    return make_transform(quaternion_to_matrix(quaternion_xyzw), np.asarray(position, dtype=np.float64))


def matrix_to_pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    """4×4 transform → PyBullet (position, quaternion x y z w)."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].tolist(), matrix_to_quaternion(T[:3, :3]).tolist()


@dataclass
class SpawnedObject:
    """One object instance in the scene.

    Attributes:
        instance_id: 1, 2, … in order of spawning; never reused within a scene.
        name: catalog name.
        model: the object model (its geometry; the body shows ``model.physical``).
        body: PyBullet body id.
        center_of_mass: (3,) metres in the object frame (PyBullet's inertial frame origin).
        metallic, specular, shininess: physical surface facts for the sensor model.
    """

    instance_id: int
    name: str
    model: ObjectModel
    body: int
    center_of_mass: np.ndarray
    metallic: bool
    specular: float
    shininess: float


@dataclass(frozen=True)
class CaptureRecord:
    """Ground truth of one capture, kept for the oracle.

    Attributes:
        frame_id, timestamp: as in the :class:`~selfpose.interfaces.Frame` it belongs to.
        T_base_cam: (4, 4) true camera pose at exposure.
        K: (3, 3) intrinsics.
        labels: (H, W) uint8/uint16 instance id of the visible surface per pixel, 0 = none.
        T_base_obj: true object poses (4, 4) at exposure, by instance id.
        names: catalog names by instance id.
    """

    frame_id: int
    timestamp: float
    T_base_cam: np.ndarray
    K: np.ndarray
    labels: np.ndarray
    T_base_obj: dict[int, np.ndarray]
    names: dict[int, str]


class Scene:
    """Owns the PyBullet client and the bodies in it."""

    def __init__(self, config: WorldConfig, assets: WorldAssets):
        self.config = config
        self.assets = assets
        self.client = p.connect(p.DIRECT)
        self.time = 0.0
        self.objects: dict[int, SpawnedObject] = {}
        self.removed: dict[int, SpawnedObject] = {}  # taken off the table; old captures may still show them
        self._next_instance = 1
        self._textures: dict[str, int] = {}
        self._shapes: dict[str, tuple[int, int]] = {}
        self.captures: OrderedDict[int, CaptureRecord] = OrderedDict()
        self._next_frame = 0
        c = self.client
        p.setGravity(0, 0, -config.physics.gravity, physicsClientId=c)
        p.setTimeStep(config.physics.time_step, physicsClientId=c)
        p.setPhysicsEngineParameter(numSolverIterations=config.physics.solver_iterations, physicsClientId=c)
        self._load_cell()
        self.bin = self._load_bin() if config.bin.enabled else None
        self.robot = p.loadURDF(str(PANDA_URDF), basePosition=(0, 0, 0), useFixedBase=True,
                                flags=p.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c)
        rc = config.robot
        for j in FINGER_JOINTS:
            p.changeDynamics(self.robot, j, lateralFriction=rc.finger_friction, spinningFriction=0.001,
                             physicsClientId=c)
        for j, q in zip(ARM_JOINTS, rc.start_joints):
            p.resetJointState(self.robot, j, q, physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, 0.04, physicsClientId=c)

    # -- the cell ------------------------------------------------------------------------
    def _texture(self, png: Path) -> int:
        key = str(png)
        if key not in self._textures:
            self._textures[key] = p.loadTexture(key, physicsClientId=self.client)
        return self._textures[key]

    def _load_cell(self) -> None:
        c = self.client
        t = self.config.table
        depth, width = t.size
        table_size = (depth, width, t.thickness)
        centre = (t.x_min + depth / 2, 0.0, -t.thickness / 2)
        key = f"{depth:.3f}x{width:.3f}x{t.thickness:.3f}"
        obj, png = self.assets.slab("table", table_size, lambda: wood_texture(0), key=key)
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=(1, 1, 1, 1), physicsClientId=c)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in table_size], physicsClientId=c)
        self.table = p.createMultiBody(0, col, vis, basePosition=centre, physicsClientId=c)
        p.changeVisualShape(self.table, -1, textureUniqueId=self._texture(png), physicsClientId=c)
        p.changeDynamics(self.table, -1, lateralFriction=t.friction, physicsClientId=c)
        self.floor = None
        if not t.floor:
            return
        floor_size = (4.0, 4.0, 0.02)
        obj, png = self.assets.slab("floor", floor_size, lambda: floor_texture(0), key="4x4", sides=False)
        vis = p.createVisualShape(p.GEOM_MESH, fileName=str(obj), rgbaColor=(1, 1, 1, 1), physicsClientId=c)
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=[s / 2 for s in floor_size], physicsClientId=c)
        self.floor = p.createMultiBody(0, col, vis, basePosition=(t.x_min + depth / 2, 0, -t.height - 0.01),
                                       physicsClientId=c)
        p.changeVisualShape(self.floor, -1, textureUniqueId=self._texture(png), physicsClientId=c)

    def _load_bin(self) -> int:
        """The open box of :class:`~selfpose.world.config.BinConfig`: a floor plate and four walls, one static body."""
        c, b = self.client, self.config.bin
        (ix, iy), w, h = b.inner_size, b.wall, b.height
        ox, oy = ix + 2 * w, iy + 2 * w
        # (half extents, centre) of each plate in the bin's frame, whose origin is the middle of its bottom
        plates = [((ox / 2, oy / 2, w / 2), (0.0, 0.0, w / 2)),
                  ((w / 2, oy / 2, h / 2), ((ox - w) / 2, 0.0, h / 2)),
                  ((w / 2, oy / 2, h / 2), (-(ox - w) / 2, 0.0, h / 2)),
                  ((ix / 2, w / 2, h / 2), (0.0, (oy - w) / 2, h / 2)),
                  ((ix / 2, w / 2, h / 2), (0.0, -(oy - w) / 2, h / 2))]
        half = [list(e) for e, _ in plates]
        centres = [list(t) for _, t in plates]
        col = p.createCollisionShapeArray([p.GEOM_BOX] * len(plates), halfExtents=half, collisionFramePositions=centres,
                                          physicsClientId=c)
        vis = p.createVisualShapeArray([p.GEOM_BOX] * len(plates), halfExtents=half, visualFramePositions=centres,
                                       rgbaColors=[list(b.color)] * len(plates), physicsClientId=c)
        body = p.createMultiBody(0, col, vis, basePosition=(b.centre[0], b.centre[1], 0.0), physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=self.config.table.friction, physicsClientId=c)
        return body

    # -- time ----------------------------------------------------------------------------
    def step(self, n: int = 1) -> None:
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self.time += n * self.config.physics.time_step

    # -- robot state (truth) ---------------------------------------------------------------
    def true_joint_positions(self) -> np.ndarray:
        """(7,) true arm joint angles, radians."""
        states = p.getJointStates(self.robot, ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in states], dtype=np.float64)

    def true_joint_velocities(self) -> np.ndarray:
        states = p.getJointStates(self.robot, ARM_JOINTS, physicsClientId=self.client)
        return np.array([s[1] for s in states], dtype=np.float64)

    def finger_positions(self) -> np.ndarray:
        states = p.getJointStates(self.robot, FINGER_JOINTS, physicsClientId=self.client)
        return np.array([s[0] for s in states], dtype=np.float64)

    def link_pose(self, link: int) -> np.ndarray:
        """True ``T_base_link`` (4, 4) of a Panda link's URDF frame."""
        s = p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
        return pose_to_matrix(s[4], s[5])

    # -- objects -------------------------------------------------------------------------
    def spawn(self, name: str, model: ObjectModel, T_base_obj: np.ndarray) -> SpawnedObject:
        """Add a dynamic body for ``model`` at pose ``T_base_obj`` (at rest)."""
        c = self.client
        a = self.assets.object_assets(model)
        key = model.content_hash
        if key not in self._shapes:
            vis = p.createVisualShape(p.GEOM_MESH, fileName=str(a.visual_obj), rgbaColor=(1, 1, 1, 1),
                                      specularColor=[a.specular] * 3, physicsClientId=c)
            col = p.createCollisionShape(p.GEOM_MESH, fileName=str(a.collision_obj), physicsClientId=c)
            if vis < 0 or col < 0:
                from selfpose.world.errors import WorldError

                raise WorldError(f"PyBullet could not load the assets of {name!r} from {a.directory}")
            self._shapes[key] = (vis, col)
        vis, col = self._shapes[key]
        T_base_com = np.asarray(T_base_obj, dtype=np.float64) @ make_transform(np.eye(3), a.center_of_mass)
        pos, quat = matrix_to_pose(T_base_com)
        body = p.createMultiBody(baseMass=float(model.mass), baseCollisionShapeIndex=col, baseVisualShapeIndex=vis,
                                 basePosition=pos, baseOrientation=quat,
                                 baseInertialFramePosition=a.center_of_mass.tolist(),
                                 physicsClientId=c)
        p.changeVisualShape(body, -1, textureUniqueId=self._texture(a.texture_png), rgbaColor=(1, 1, 1, 1),
                            physicsClientId=c)
        p.changeDynamics(body, -1, lateralFriction=self.config.workspace.object_friction,
                         spinningFriction=0.002, rollingFriction=0.0005, restitution=0.0, physicsClientId=c)
        obj = SpawnedObject(self._next_instance, name, model, body, a.center_of_mass, a.metallic, a.specular,
                            a.shininess)
        self._next_instance += 1
        self.objects[obj.instance_id] = obj
        return obj

    def remove(self, instance_id: int) -> None:
        obj = self.objects.pop(instance_id)
        p.removeBody(obj.body, physicsClientId=self.client)
        self.removed[instance_id] = obj

    def object_pose(self, instance_id: int) -> np.ndarray:
        """True ``T_base_obj`` (4, 4) of an object instance (model frame, not the COM)."""
        obj = self.objects[instance_id]
        pos, quat = p.getBasePositionAndOrientation(obj.body, physicsClientId=self.client)
        return pose_to_matrix(pos, quat) @ make_transform(np.eye(3), -obj.center_of_mass)

    def set_object_pose(self, instance_id: int, T_base_obj: np.ndarray) -> None:
        """Put an object at ``T_base_obj`` at rest (a human hand placing it, not physics)."""
        obj = self.objects[instance_id]
        T_base_com = np.asarray(T_base_obj, dtype=np.float64) @ make_transform(np.eye(3), obj.center_of_mass)
        pos, quat = matrix_to_pose(T_base_com)
        p.resetBasePositionAndOrientation(obj.body, pos, quat, physicsClientId=self.client)
        p.resetBaseVelocity(obj.body, (0, 0, 0), (0, 0, 0), physicsClientId=self.client)

    def object_speed(self, instance_id: int) -> tuple[float, float]:
        """(linear m/s, angular rad/s) speed of an object."""
        lin, ang = p.getBaseVelocity(self.objects[instance_id].body, physicsClientId=self.client)
        return float(np.linalg.norm(lin)), float(np.linalg.norm(ang))

    def body_to_instance(self) -> dict[int, int]:
        return {o.body: i for i, o in self.objects.items()}

    # -- ground truth of captures ---------------------------------------------------------
    def record_capture(self, T_base_cam: np.ndarray, K: np.ndarray, body: np.ndarray) -> int:
        """Keep the truth of a capture (true camera pose, object poses, visible instances); returns its frame id."""
        b2i = self.body_to_instance()
        top = max(b2i.values(), default=0)
        dtype = np.uint8 if top < 256 else np.uint16
        lut = np.zeros(max(max(b2i, default=0), int(body.max(initial=-1))) + 2, dtype)
        for b, i in b2i.items():
            lut[b + 1] = i  # index 0 is "no body" (−1); table, floor and robot stay 0
        labels = lut[body + 1]
        frame_id = self._next_frame
        self._next_frame += 1
        self.captures[frame_id] = CaptureRecord(
            frame_id=frame_id, timestamp=float(self.time), T_base_cam=np.array(T_base_cam), K=np.array(K),
            labels=labels, T_base_obj={i: self.object_pose(i) for i in self.objects},
            names={i: o.name for i, o in self.objects.items()})
        while len(self.captures) > self.config.oracle_history:
            self.captures.popitem(last=False)
        return frame_id

    # -- lifetime ------------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass
