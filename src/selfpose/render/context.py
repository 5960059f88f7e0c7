"""Headless OpenGL contexts through EGL: Mesa llvmpipe on a CPU, the vendor's EGL on a GPU.

The renderer needs no display: ``moderngl`` creates a standalone context with
glcontext's EGL backend, which enumerates EGL devices (``EGL_EXT_device_enumeration``)
through the vendor-neutral ``libEGL`` (glvnd). On a machine with an NVIDIA GPU
the NVIDIA device is listed besides Mesa's software device; we take the first
device that is not a software rasterizer unless told otherwise.
"""

from __future__ import annotations

import re

INSTALL_HINT = (
    "The renderer needs OpenGL >= 3.3 through EGL (headless). On Debian/Ubuntu install "
    "`apt-get install libegl1 libgl1-mesa-dri` (Mesa; renders on the CPU). On an NVIDIA GPU "
    "the driver's EGL library (libEGL_nvidia.so.0, registered with glvnd) must be present; in a "
    "container, start it with NVIDIA_DRIVER_CAPABILITIES including 'graphics'. "
    "GLCONTEXT_DEVICE_INDEX selects an EGL device by number."
)

_SOFTWARE_RENDERERS = ("llvmpipe", "softpipe", "swrast", "software rasterizer", "lavapipe")

# glcontext reports an out-of-range device as "requested device index 1, but found 1 devices"
_DEVICE_COUNT = re.compile(r"found (\d+) devices")


class RendererUnavailable(RuntimeError):
    """No usable OpenGL context could be created. The message says what to install and why it failed."""


def is_software_renderer(renderer: str) -> bool:
    """True when a ``GL_RENDERER`` string names a CPU rasterizer (Mesa llvmpipe and kin)."""
    low = renderer.lower()
    return any(name in low for name in _SOFTWARE_RENDERERS)


def _create(device_index: int | None, require: int):
    import moderngl

    kwargs = {} if device_index is None else {"device_index": device_index}
    return moderngl.create_context(standalone=True, backend="egl", require=require, **kwargs)


def create_context(device_index: int | None = None, *, prefer_hardware: bool = True, require: int = 330):
    """Create a standalone headless ``moderngl.Context`` (OpenGL ``require``, e.g. 330 = 3.3 core).

    ``device_index`` picks an EGL device; ``None`` takes device 0, or, when that
    is a software rasterizer and ``prefer_hardware`` is set, the first hardware
    device after it. Raises :class:`RendererUnavailable` (with the install hint
    and the original error) when no context can be made.
    """
    try:
        import moderngl  # noqa: F401
    except ImportError as err:  # pragma: no cover - moderngl is a hard dependency
        raise RendererUnavailable(f"moderngl is not importable ({err}). {INSTALL_HINT}") from err

    try:
        ctx = _create(device_index, require)
    except Exception as err:
        reason = f"{type(err).__name__}: {err}"
        raise RendererUnavailable(f"could not create an EGL OpenGL context ({reason}). {INSTALL_HINT}") from err

    if device_index is not None or not prefer_hardware or not is_software_renderer(ctx.info["GL_RENDERER"]):
        return ctx

    # Device 0 is a software rasterizer: look for a GPU further down the list.
    index = 1
    while True:
        try:
            other = _create(index, require)
        except Exception as err:
            match = _DEVICE_COUNT.search(str(err))
            if match is None or index >= int(match.group(1)):
                return ctx  # no more devices (or a device we cannot open): keep the software one
            index += 1
            continue
        if not is_software_renderer(other.info["GL_RENDERER"]):
            ctx.release()
            return other
        other.release()
        index += 1
