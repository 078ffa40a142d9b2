"""Headless OpenGL: one standalone EGL context (Mesa llvmpipe on a CPU machine, the GPU elsewhere)."""

from __future__ import annotations

import moderngl
import numpy as np

from ..camera import PinholeCamera


class GLUnavailable(RuntimeError):
    """No EGL/OpenGL 3.3 context can be created on this machine."""


def create_context() -> moderngl.Context:
    """A standalone EGL context; GLUnavailable says what is missing."""
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:  # moderngl raises plain Exception subclasses from glcontext
        raise GLUnavailable(f"cannot create a headless EGL OpenGL 3.3 context ({e}); on Debian install "
                            "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (make setup does)") from None


def gl_projection(cam: PinholeCamera, near: float, far: float) -> np.ndarray:
    """OpenGL clip matrix for the optical frame (x right, y down, z forward), pixel centres at integers;
    image row 0 lands on framebuffer row 0, so read-backs need no flip."""
    w, h = cam.width, cam.height
    return np.array([
        [2 * cam.fx / w, 0.0, 2 * (cam.cx + 0.5) / w - 1, 0.0],
        [0.0, 2 * cam.fy / h, 2 * (cam.cy + 0.5) / h - 1, 0.0],
        [0.0, 0.0, (far + near) / (far - near), -2 * far * near / (far - near)],
        [0.0, 0.0, 1.0, 0.0]])
