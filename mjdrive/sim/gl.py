"""Choosing the off-screen OpenGL backend before MuJoCo rendering is imported.

MuJoCo picks its GL backend once, at import, from MUJOCO_GL. mjdrive honours a value the user
set; otherwise it takes EGL (Mesa llvmpipe on a CPU, the NVIDIA driver on a GPU) and falls back
to OSMesa when no EGL library is installed.
"""

from __future__ import annotations

from mjdrive.utils.errors import MjdriveError, UsageError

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


# MUJOCO_GL values that turn rendering off (MuJoCo's and dm_control's spellings)
DISABLED = ("disable", "disabled", "off", "false", "0")
# set when mjdrive turned rendering off because the backend asked for is missing, so that
# child processes (which inherit MUJOCO_GL=disable) still say what was asked for
REQUESTED_ENV = "MJDRIVE_GL_REQUESTED"
_problem: str | None = None  # why this process cannot render, when that is known at import


def choose_backend() -> str:
    """Set MUJOCO_GL (and PYOPENGL_PLATFORM to match) and return the backend chosen.

    Never raises: a backend that is missing leaves rendering disabled (MUJOCO_GL=disable), so
    that `mjdrive --help` and state-only tasks (cameras=False) work; the first camera raises
    RenderingUnavailable with the reason and the fix."""
    global _problem
    backend = os.environ.get("MUJOCO_GL")
    if backend is None:
        backend = "egl" if _available("egl") or not _available("osmesa") else "osmesa"
        os.environ["MUJOCO_GL"] = backend
    name = backend.lower().strip()
    if name in ("egl", "osmesa") and not _available(name):
        # left as is, importing MuJoCo or dm_control would fail with an obscure PyOpenGL error
        _problem = f"MUJOCO_GL={backend} but no {name.upper()} library is installed. {FIX}"
        os.environ[REQUESTED_ENV] = backend
        os.environ["MUJOCO_GL"] = "disable"
        return "disable"
    if name in DISABLED:
        requested = os.environ.get(REQUESTED_ENV)
        if requested:
            _problem = f"MUJOCO_GL={requested} but no {requested.upper()} library is installed. {FIX}"
        else:
            _problem = (f"rendering is disabled (MUJOCO_GL={backend}); unset MUJOCO_GL or set it to egl or "
                        f"osmesa to render cameras, or create the task with cameras=False for state-only "
                        f"observations")
        return "disable"
    if name in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", name)
    return backend


class RenderingUnavailable(MjdriveError, RuntimeError):
    """No off-screen OpenGL context could be created."""


class RenderSizeError(UsageError):
    """The GL backend works but cannot allocate an image this large."""


def check_rendering_possible() -> None:
    """Raise RenderingUnavailable now if this process cannot render at all."""
    if _problem is not None:
        raise RenderingUnavailable(_problem)


def rendering_error(exc: BaseException, width: int | None = None, height: int | None = None) -> Exception:
    backend = os.environ.get("MUJOCO_GL", "<unset>")
    if _problem is not None:
        return RenderingUnavailable(_problem)
    text = str(exc)
    if width is not None and ("framebuffer" in text.lower() or "0x8cd6" in text or "out of memory" in text.lower()):
        return RenderSizeError(
            f"an off-screen image of {width}x{height} pixels could not be allocated with MUJOCO_GL={backend} "
            f"({text}); use a smaller camera_size or render size (the paper's cameras are 256x144)")
    try:  # introspection only: it must not fail in place of the error it explains
        from mujoco.rendering.classic import gl_context

        loaded = getattr(getattr(gl_context, "GLContext", None), "__module__", "") or ""
    except Exception:
        loaded = ""
    if backend in ("egl", "osmesa") and backend not in loaded:
        return RenderingUnavailable(
            f"off-screen rendering failed: MuJoCo was imported before MUJOCO_GL was set, so it "
            f"loaded {loaded or 'no'} GL backend instead of {backend}. Fix: export MUJOCO_GL={backend} "
            f"before starting Python, or import mjdrive before mujoco/dm_control. ({exc})")
    return RenderingUnavailable(f"off-screen rendering failed with MUJOCO_GL={backend}: {exc}. {FIX}")
