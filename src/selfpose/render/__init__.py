"""The system's renderer: RGB, metric depth and instance masks of object models through K (moderngl + EGL)."""

from selfpose.render.context import INSTALL_HINT, RendererUnavailable, create_context, is_software_renderer
from selfpose.render.lights import MAX_LIGHTS, Light, Lighting, headlight
from selfpose.render.renderer import MaterialChoice, Renderer, RenderOutput, render_object_view

__all__ = [
    "INSTALL_HINT",
    "MAX_LIGHTS",
    "Light",
    "Lighting",
    "MaterialChoice",
    "RenderOutput",
    "Renderer",
    "RendererUnavailable",
    "create_context",
    "headlight",
    "is_software_renderer",
    "render_object_view",
]
