"""The fork rule: never create a GL context in a process forked from one that made one.

Once a process has created an off-screen context (EGL on Mesa llvmpipe, at least), a child made
by os.fork() -- multiprocessing's default "fork" start method, gymnasium's AsyncVectorEnv by
default -- deadlocks in mjr_makeContext when it makes its own: the driver's threads and locks
did not survive the fork. Closing the contexts first does not help (the display stays
initialised). So mjdrive remembers which process first made a context; a forked child sees the
parent's pid in its copy of this module and refuses with a clear error instead of hanging.
Processes started with "spawn" or "forkserver" import mjdrive afresh and render normally.
"""

from __future__ import annotations

from mjdrive.utils.errors import MjdriveError

import os

_GL_PID: int | None = None  # the process that created mjdrive's first GL context

FIX = ("start worker processes with the 'spawn' or 'forkserver' method instead of 'fork' "
       "(gymnasium.vector.AsyncVectorEnv(env_fns, context='spawn'), multiprocessing.get_context('spawn')), "
       "or create the environments with cameras=False")


class ForkedGLError(MjdriveError, RuntimeError):
    """A GL context was asked for where it would deadlock (see the module doc)."""


def note_gl_context() -> None:
    """Called before mjdrive creates a GL context."""
    global _GL_PID
    if _GL_PID is None:
        _GL_PID = os.getpid()


def gl_used() -> bool:
    """Whether this process has created a GL context (so forking it is unsafe for rendering)."""
    return _GL_PID == os.getpid()


def inherited_gl() -> bool:
    """Whether this process was forked from one that had created a GL context."""
    return _GL_PID is not None and _GL_PID != os.getpid()


def check_can_create_context() -> None:
    if inherited_gl():
        raise ForkedGLError(
            f"cannot create an OpenGL context in process {os.getpid()}: it was forked from process {_GL_PID}, "
            f"which had already created one, and the GL driver deadlocks in that case; {FIX}")


def check_can_fork(what: str = "worker processes") -> None:
    """For code about to fork children that will render: refuse if this process holds GL state."""
    if gl_used():
        raise ForkedGLError(f"cannot fork {what} from process {os.getpid()}: it has created an OpenGL context, "
                            f"and a forked child that renders would deadlock; {FIX}")


def safe_start_method() -> str:
    """A multiprocessing start method under which children can render: 'fork' only while this
    process has no GL state (it is the cheapest), else 'forkserver' where there is one."""
    import multiprocessing

    if not gl_used():
        return multiprocessing.get_start_method(allow_none=True) or "fork"
    return "forkserver" if "forkserver" in multiprocessing.get_all_start_methods() else "spawn"
