"""Headless OpenGL: one standalone EGL context (Mesa llvmpipe on a CPU machine, the GPU elsewhere)."""

from __future__ import annotations

import moderngl


class GLUnavailable(RuntimeError):
    """No EGL/OpenGL 3.3 context can be created on this machine."""


def create_context() -> moderngl.Context:
    """A standalone EGL context; GLUnavailable says what is missing."""
    try:
        return moderngl.create_standalone_context(backend="egl", require=330)
    except Exception as e:  # moderngl raises plain Exception subclasses from glcontext
        raise GLUnavailable(f"cannot create a headless EGL OpenGL 3.3 context ({e}); on Debian install "
                            "libegl1 libegl-mesa0 libgl1-mesa-dri libgbm1 (make setup does)") from None
