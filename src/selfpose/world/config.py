"""Settings of the simulated Panda cell: one typed tree, every value documented, one seed.

The defaults describe a Franka Panda on a table with a RealSense D415-like
camera on its hand, as in the paper's setup. Sensor and robot imperfections are
on by default, because the pipeline must cope with them; :func:`noiseless`
turns all of them off (for tests and for measuring their effect).

Frames: the PyBullet world frame *is* the robot base frame (``panda_link0``):
x points forward over the table, z up, origin at the bottom of the robot's base
plate, which stands on the table top. So the table top is the plane z = 0, and
the table stands ``TableConfig.height`` metres above the floor.

Randomness: ``WorldConfig.seed`` seeds independent streams (sensor noise,
robot imperfections, object layouts), so changing one setting does not shift
the random numbers of another.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from selfpose.geometry import intrinsics


@dataclass(frozen=True)
class CameraConfig:
    """The wrist RGB-D camera: D415-like intrinsics, mounted on ``panda_hand``.

    Intrinsics are given for 640×480 and scaled to ``width``×``height`` (which
    must keep the 4:3 aspect ratio); the colour and depth images are registered
    (the same K), as RealSense's "align depth to colour" gives them.

    Attributes:
        width, height: image size in pixels (default 640×480; 320×240 and 160×120 work too).
        fx, fy, cx, cy: pinhole intrinsics at 640×480, pixels (a D415 colour stream
            in its 640×480 mode: about 55°×43° field of view, principal point a few
            pixels off centre as on a real unit).
        near, far: render clip planes, metres.
        mount_translation: camera origin in the ``panda_hand`` frame, metres. The
            default sits 6 cm beside the gripper axis (hand +x) and 3 cm below the
            flange, looking along the gripper's approach axis (hand +z).
        mount_rpy: camera orientation in the hand frame (roll, pitch, yaw about the
            hand's x, y, z), radians; zero means camera axes = hand axes.
        frame_interval: seconds of robot time between two captures (30 Hz).
    """

    width: int = 640
    height: int = 480
    fx: float = 616.0
    fy: float = 616.0
    cx: float = 318.0
    cy: float = 243.0
    near: float = 0.05
    far: float = 4.0
    mount_translation: tuple[float, float, float] = (0.06, 0.0, 0.03)
    mount_rpy: tuple[float, float, float] = (0.0, 0.0, 0.0)
    frame_interval: float = 1.0 / 30.0

    def __post_init__(self) -> None:
        if self.width < 16 or self.height < 12:
            raise ValueError(f"camera resolution {self.width}x{self.height} is too small")
        if abs(self.width * 3 - self.height * 4) > 4:
            raise ValueError(f"camera resolution must be 4:3 like the D415's 640x480, got {self.width}x{self.height}")

    @property
    def scale(self) -> float:
        return self.width / 640.0

    def K(self) -> np.ndarray:
        """(3, 3) intrinsics at ``width``×``height``; pixel centres follow OpenCV (0 = centre of pixel 0)."""
        s = self.scale
        # scaling an image maps pixel edges, not centres: u' + 0.5 = s (u + 0.5)
        return intrinsics(self.fx * s, self.fy * s, (self.cx + 0.5) * s - 0.5, (self.cy + 0.5) * s - 0.5)


@dataclass(frozen=True)
class LightConfig:
    """The cell's lighting, for PyBullet's TinyRenderer (one directional light with shadows).

    Attributes:
        direction: base-frame direction from the scene towards the light (normalised internally).
        distance: light distance used for the shadow map, metres.
        color: RGB light colour, each in [0, 1].
        ambient, diffuse, specular: TinyRenderer's lighting coefficients.
        shadows: render shadows (TinyRenderer shadow map).
    """

    direction: tuple[float, float, float] = (0.35, 0.25, 1.0)
    distance: float = 2.5
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.55
    diffuse: float = 0.45
    specular: float = 0.05
    shadows: bool = True


@dataclass(frozen=True)
class SensorConfig:
    """How the camera's images differ from a perfect rendering (a stereo depth camera's flaws).

    Depth, in the order applied:

    - ``depth_noise_z2``: axial noise σ(z) = ``depth_noise_z2`` · z² (σ and z in metres, the
      coefficient in 1/m): 1 mm at 0.5 m, 4 mm at 1 m with the default 0.004. Stereo
      error grows with z² because depth is f·b/disparity.
    - ``depth_noise_correlated``: the fraction of that variance that is spatially
      correlated over ``depth_noise_corr_px`` pixels (at 640 px width), as stereo
      matching windows make it; the rest is per pixel.
    - ``stereo_occlusion``: invalidate pixels the second infrared camera cannot see
      (``baseline_m`` apart): the hole band beside every foreground edge.
    - ``edge_dropout``: probability that a pixel next to a depth jump larger than
      ``edge_jump_m`` is invalid (stereo matching fails on mixed windows).
    - ``metallic_dropout``: probability that a pixel on a metallic surface is invalid,
      and every metallic pixel whose specular highlight exceeds ``specular_hole_threshold``
      is invalid (the projector pattern is lost in the glare).
    - ``random_dropout``: probability of an isolated invalid pixel anywhere.
    - ``disparity_step_px``: subpixel disparity resolution; depth is quantized in
      disparity, so the steps grow with z² (0.9 mm at 0.5 m by default), then
    - ``depth_unit_m``: the z16 output unit (1 mm).
    - ``min_depth_m``, ``max_depth_m``: the measurable range; outside it depth is 0.

    Colour:

    - ``specular_strength``: brightness of the glare added to metallic surfaces
      (Blinn-Phong under the cell's light); ``glare_shininess`` caps its exponent: the
      cell is lit by a broad ceiling light, which makes wide highlights, not pin points.
    - ``rgb_noise_std``: per-pixel Gaussian noise σ in 8-bit levels.
    - ``white_balance_std``: spread of the per-channel gains at start-up;
      ``white_balance_drift``: their random-walk step per frame; both bounded by
      ``white_balance_max`` around 1 (auto white balance wandering).

    ``enabled=False`` returns the clean rendering (metric z, exact, no holes).
    """

    enabled: bool = True
    depth_noise_z2: float = 0.004
    depth_noise_correlated: float = 0.5
    depth_noise_corr_px: float = 4.0
    stereo_occlusion: bool = True
    baseline_m: float = 0.055
    edge_jump_m: float = 0.02
    edge_dropout: float = 0.5
    metallic_dropout: float = 0.25
    specular_hole_threshold: float = 0.5
    random_dropout: float = 0.001
    disparity_step_px: float = 0.125
    depth_unit_m: float = 0.001
    min_depth_m: float = 0.2
    max_depth_m: float = 3.0
    specular_strength: float = 0.9
    glare_shininess: float = 10.0
    rgb_noise_std: float = 2.0
    white_balance_std: float = 0.03
    white_balance_drift: float = 0.005
    white_balance_max: float = 0.08

    def depth_sigma(self, z: np.ndarray | float) -> np.ndarray | float:
        """Axial depth noise σ in metres at depth ``z`` metres (0 when disabled)."""
        return self.depth_noise_z2 * np.asarray(z) ** 2 if self.enabled else 0.0 * np.asarray(z)


@dataclass(frozen=True)
class RobotImperfections:
    """How the robot's belief about its own kinematics differs from the truth.

    Attributes:
        encoder_noise_rad: σ of the white noise on every joint reading, radians.
        joint_offset_rad: σ of a fixed per-joint offset of the readings (encoder
            zero calibration), drawn once per world, radians.
        hand_eye_translation_m: length of the error of the calibrated hand-eye
            translation, metres, in a direction drawn once per world.
        hand_eye_rotation_rad: angle of the error of the calibrated hand-eye
            rotation, radians, about an axis drawn once per world.

    With the defaults the camera pose from forward kinematics is off by about
    5 mm and 0.6° (≈ 5 mm at 0.5 m range): millimetres to a centimetre at the
    objects, as on a real hand-eye calibrated arm.
    """

    encoder_noise_rad: float = 1e-4
    joint_offset_rad: float = 2e-4
    hand_eye_translation_m: float = 0.005
    hand_eye_rotation_rad: float = 0.01


@dataclass(frozen=True)
class RobotConfig:
    """Control of the simulated Panda (position control through physics).

    Attributes:
        start_joints: arm joints at start-up, radians (the ready pose).
        joint_speed: default peak joint velocity of a move, rad/s (Panda's limit is 2.1–2.6).
        arm_forces: motor force limits per arm joint, N·m (the URDF's efforts).
        position_gain, velocity_gain: PyBullet position-control gains.
        settle_tolerance: joint error below which a move counts as reached, radians.
        settle_timeout: extra seconds a move may take to settle after its trajectory.
        finger_force: grasp force per finger, newtons.
        finger_friction: lateral friction of the finger pads.
        gripper_speed: finger speed, m/s.
        ik_position_tolerance, ik_rotation_tolerance: largest pose error (metres,
            radians) of an IK solution that still counts as reaching the target.
        ik_iterations: outer refinement iterations of the IK solver.
        ik_restarts: random restarts of the IK solver when the first attempt fails.
        table_clearance: smallest allowed distance between an IK solution's links
            and the table, metres (the robot knows its own table).
    """

    start_joints: tuple[float, ...] = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
    joint_speed: float = 1.0
    arm_forces: tuple[float, ...] = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
    position_gain: float = 0.3
    velocity_gain: float = 1.0
    settle_tolerance: float = 2e-3
    settle_timeout: float = 2.0
    finger_force: float = 60.0
    finger_friction: float = 1.5
    gripper_speed: float = 0.1
    ik_position_tolerance: float = 1e-3
    ik_rotation_tolerance: float = 0.01
    ik_iterations: int = 30
    ik_restarts: int = 6
    table_clearance: float = 0.01


@dataclass(frozen=True)
class TableConfig:
    """The table the robot stands on. Its top is the plane z = 0 of the base frame.

    Attributes:
        height: table top above the floor, metres (the floor is at z = −height).
        size: (depth along x, width along y), metres.
        x_min: x of the table's back edge in the base frame; the robot's base plate
            (about 0.1 m radius) stands just in front of it.
        thickness: table top thickness, metres.
        friction: lateral friction of the table top.
        floor: draw the floor around the table (seen only from low views; about
            60 ms of TinyRenderer time per 640×480 frame).
    """

    height: float = 0.75
    size: tuple[float, float] = (1.2, 1.6)
    x_min: float = -0.2
    thickness: float = 0.04
    friction: float = 0.8
    floor: bool = True


@dataclass(frozen=True)
class WorkspaceConfig:
    """Where and how objects are put out.

    Attributes:
        centre: (x, y) of the area where objects go, base frame, metres (0.5 m in front of the base).
        half_extent: (x, y) half sizes of that area, metres.
        gap: least horizontal gap between two objects' footprints when dropped, metres.
        lying_probability: chance that an object is put down on its side rather than upright.
        drop_height: gap between an object's lowest point and the table when released, metres.
        settle_time: most seconds of physics to let the objects come to rest.
        settle_speed: objects count as at rest below this speed, m/s (and 10× it in rad/s).
        placement_tries: random positions tried per object before giving up.
        object_friction: lateral friction of objects.
    """

    centre: tuple[float, float] = (0.5, 0.0)
    half_extent: tuple[float, float] = (0.17, 0.24)
    gap: float = 0.01
    lying_probability: float = 0.25
    drop_height: float = 0.01
    settle_time: float = 2.0
    settle_speed: float = 0.005
    placement_tries: int = 300
    object_friction: float = 1.0


@dataclass(frozen=True)
class BinConfig:
    """An open box on the table beside the workspace, where the grasping trials drop what they pick.

    Off by default, so that every cell measured before it existed stays the same
    (the grasping experiment turns it on). Sized so that every quick object fits
    lying in any way (the largest, cracker_box, is 16 × 6 × 21 cm), and placed
    where the Panda reaches above its middle holding a standing cracker box
    (its hand about 0.35 m above the table, 0.6 m from the base).

    Attributes:
        enabled: put the bin in the cell.
        centre: (x, y) of the bin's middle on the table top, base frame, metres.
        inner_size: (x, y) inside sizes, metres.
        height: rim above the table top, metres (the floor plate included).
        wall: thickness of the walls and of the floor plate, metres.
        color: RGBA of the bin, each in [0, 1].
    """

    enabled: bool = False
    centre: tuple[float, float] = (0.40, 0.48)
    inner_size: tuple[float, float] = (0.30, 0.30)
    height: float = 0.10
    wall: float = 0.01
    color: tuple[float, float, float, float] = (0.25, 0.35, 0.55, 1.0)


@dataclass(frozen=True)
class PhysicsConfig:
    """PyBullet stepping.

    Attributes:
        time_step: seconds per physics step (240 Hz, PyBullet's default).
        solver_iterations: constraint solver iterations per step.
        gravity: m/s², downwards.
    """

    time_step: float = 1.0 / 240.0
    solver_iterations: int = 100
    gravity: float = 9.81


@dataclass(frozen=True)
class WorldConfig:
    """The whole simulated cell. See the module docstring for frames and seeds.

    Attributes:
        seed: seeds every random stream of the world.
        oracle_history: number of recent captures whose ground truth the oracle keeps
            (about 0.3 MB each at 640×480).
    """

    camera: CameraConfig = field(default_factory=CameraConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    imperfections: RobotImperfections = field(default_factory=RobotImperfections)
    robot: RobotConfig = field(default_factory=RobotConfig)
    table: TableConfig = field(default_factory=TableConfig)
    workspace: WorkspaceConfig = field(default_factory=WorkspaceConfig)
    bin: BinConfig = field(default_factory=BinConfig)
    light: LightConfig = field(default_factory=LightConfig)
    physics: PhysicsConfig = field(default_factory=PhysicsConfig)
    seed: int = 0
    oracle_history: int = 128

    def with_resolution(self, width: int, height: int) -> WorldConfig:
        return dataclasses.replace(self, camera=dataclasses.replace(self.camera, width=width, height=height))

    def rng(self, stream: str) -> np.random.Generator:
        """An independent generator for one named stream (``"sensor"``, ``"robot"``, ``"layout"``…)."""
        key = [int(b) for b in stream.encode()]
        return np.random.default_rng(np.random.SeedSequence([self.seed, *key]))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> WorldConfig:
        """Build a config from nested dicts (e.g. YAML); missing keys keep their defaults."""
        return _from_dict(cls, data)


def _from_dict(cls, data: dict[str, Any]):
    hints = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in data.items():
        if key not in hints:
            raise ValueError(f"{cls.__name__} has no setting {key!r}")
        default = getattr(cls(), key)
        if dataclasses.is_dataclass(default):
            kwargs[key] = _from_dict(type(default), value)
        elif isinstance(default, tuple):
            kwargs[key] = tuple(value)
        else:
            kwargs[key] = value
    return cls(**kwargs)


def noiseless(config: WorldConfig | None = None) -> WorldConfig:
    """``config`` (default: the defaults) with a perfect sensor and a perfectly calibrated robot."""
    config = config or WorldConfig()
    return dataclasses.replace(
        config,
        sensor=dataclasses.replace(config.sensor, enabled=False),
        imperfections=RobotImperfections(0.0, 0.0, 0.0, 0.0),
    )
