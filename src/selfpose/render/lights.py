"""Lights for the system's renderer, given in the camera frame.

Lights live in the camera frame (OpenCV: x right, y down, z forward, metres)
because the renderer always draws from a camera: a headlight is then a fixed
point near the origin, whatever the pose of the camera in the world.

Shading is Phong in linear light: texture and vertex colours are sRGB and are
decoded before shading and encoded again afterwards. With ``ambient = 1`` and
no lights a surface shows exactly its albedo.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MAX_LIGHTS = 8
"""Most lights one draw takes (the shader's fixed array size)."""


def _rgb(value: float | tuple[float, float, float] | np.ndarray, what: str) -> tuple[float, float, float]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = np.full(3, float(arr))
    if arr.shape != (3,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise ValueError(f"{what} must be a non-negative scalar or RGB triple, got {value!r}")
    return (float(arr[0]), float(arr[1]), float(arr[2]))


@dataclass(frozen=True)
class Light:
    """One light: a point light at ``position`` or a directional light shining along ``direction``.

    Exactly one of the two is set, both in the camera frame: ``position`` (3,)
    in metres, ``direction`` (3,) the direction the light travels (towards the
    scene; it is normalized). The light's radiance is ``color × intensity`` in
    linear RGB; point lights do not fall off with distance, so a scene's
    brightness does not depend on its scale.
    """

    position: tuple[float, float, float] | None = None
    direction: tuple[float, float, float] | None = None
    color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    intensity: float = 1.0

    def __post_init__(self) -> None:
        if (self.position is None) == (self.direction is None):
            raise ValueError("Light needs exactly one of position or direction")
        if self.position is not None:
            p = np.asarray(self.position, dtype=np.float64)
            if p.shape != (3,) or not np.all(np.isfinite(p)):
                raise ValueError(f"Light position must be 3 finite numbers, got {self.position!r}")
            object.__setattr__(self, "position", tuple(float(x) for x in p))
        else:
            d = np.asarray(self.direction, dtype=np.float64)
            n = np.linalg.norm(d) if d.shape == (3,) else 0.0
            if not np.isfinite(n) or n < 1e-12:
                raise ValueError(f"Light direction must be a non-zero 3-vector, got {self.direction!r}")
            object.__setattr__(self, "direction", tuple(float(x) for x in d / n))
        object.__setattr__(self, "color", _rgb(self.color, "Light color"))
        if not np.isfinite(self.intensity) or self.intensity < 0:
            raise ValueError(f"Light intensity must be >= 0, got {self.intensity!r}")
        object.__setattr__(self, "intensity", float(self.intensity))

    @property
    def radiance(self) -> tuple[float, float, float]:
        """Linear RGB colour × intensity."""
        return tuple(c * self.intensity for c in self.color)  # type: ignore[return-value]


def headlight(intensity: float = 0.7, offset: tuple[float, float, float] = (0.0, -0.05, 0.0)) -> Light:
    """A point light just above the camera (5 cm along −y), like a ring light on a wrist camera."""
    return Light(position=offset, intensity=intensity)


@dataclass(frozen=True)
class Lighting:
    """The lights of one rendering plus an ambient term.

    ``ambient`` is a linear-RGB multiplier of the albedo (scalar or RGB). The
    default is a headlight of intensity 0.7 plus ambient 0.3, so a surface that
    faces the camera shows about its albedo, and grazing surfaces darken.
    """

    lights: tuple[Light, ...] = field(default_factory=lambda: (headlight(),))
    ambient: float | tuple[float, float, float] = 0.3

    def __post_init__(self) -> None:
        lights = tuple(self.lights)
        if len(lights) > MAX_LIGHTS:
            raise ValueError(f"at most {MAX_LIGHTS} lights, got {len(lights)}")
        if not all(isinstance(light, Light) for light in lights):
            raise TypeError("Lighting.lights must be Light instances")
        object.__setattr__(self, "lights", lights)
        object.__setattr__(self, "ambient", _rgb(self.ambient, "ambient"))

    @classmethod
    def flat(cls) -> Lighting:
        """No lights and ambient 1: every pixel shows its albedo (for checks and masks-with-colour)."""
        return cls(lights=(), ambient=1.0)
