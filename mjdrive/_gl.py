"""Choosing the off-screen OpenGL backend before MuJoCo rendering is imported.

MuJoCo picks its GL backend once, at import, from MUJOCO_GL. mjdrive honours a value the user
set; otherwise it takes EGL (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU) and falls back
to OSMesa when no EGL library is installed.
"""

from __future__ import annotations

import ctypes.util
import os

FIX = (
    "Install an off-screen OpenGL backend: Mesa EGL (apt-get install libegl1 libgl1-mesa-dri) "
    "or OSMesa (apt-get install libosmesa6, then MUJOCO_GL=osmesa); or create the task with "
    "cameras=False for state-only observations."
)


def _available(backend: str) -> bool:
    lib = {"egl": "EGL", "osmesa": "OSMesa"}.get(backend)
    return lib is None or ctypes.util.find_library(lib) is not None


def choose_backend() -> str:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM to match) and return the backend chosen."""
    backend = os.environ.get("MUJOCO_GL")
    if backend is None:
        backend = "egl" if _available("egl") or not _available("osmesa") else "osmesa"
        os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        if not _available(backend):
            # MuJoCo itself fails to import in this case, with an obscure PyOpenGL error.
            raise RenderingUnavailable(
                f"MUJOCO_GL={backend} but no {backend.upper()} library is installed. {FIX}")
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


class RenderingUnavailable(RuntimeError):
    """No off-screen OpenGL context could be created."""


def rendering_error(exc: BaseException) -> RenderingUnavailable:
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    try:
        from mujoco.rendering.classic import gl_context

        loaded = getattr(gl_context.GLContext, "__module__", "")
    except ImportError:
        loaded = ""
    if backend in ("egl", "osmesa") and backend not in loaded:
        return RenderingUnavailable(
            f"off-screen rendering failed: MuJoCo was imported before MUJOCO_GL was set, so it "
            f"loaded {loaded or 'no'} GL backend instead of {backend}. Fix: export MUJOCO_GL={backend} "
            f"before starting Python, or import mjdrive before mujoco/dm_control. ({exc})")
    return RenderingUnavailable(f"off-screen rendering failed with MUJOCO_GL={backend}: {exc}. {FIX}")
