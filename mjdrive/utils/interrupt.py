"""SIGTERM ends a command the way Ctrl-C does: as an exception, so that its `finally` blocks run
(the time a stage has spent, actor shutdown, removal of half-written files) before it exits.
Python's default SIGTERM action ends the process at once and skips them.

An exception raised from a signal handler surfaces wherever the main thread happens to be, and
two such places do not let it through as it is: a weakref callback or a `__del__` prints it and
drops it (the command would carry on), and a ctypes call converting its arguments wraps it in a
ctypes.ArgumentError. So a dropped one is raised again 10 ms later, and `stop_signal` recognises
the signal behind whatever exception reached the command's top.
"""

from __future__ import annotations

import contextlib
import signal
import sys
import threading

from mjdrive.utils.errors import Terminated

RETRY_S = 0.01


class _State:
    raised = False  # a SIGTERM has been raised as Terminated in this command


def _raise(signum, frame):
    _State.raised = True
    raise Terminated()


def _dropped(unraisable, previous):
    if isinstance(unraisable.exc_value, Terminated):
        signal.setitimer(signal.ITIMER_REAL, RETRY_S)  # SIGALRM, handled by _raise: try again elsewhere
    else:
        previous(unraisable)


@contextlib.contextmanager
def sigterm_raises():
    """Within: SIGTERM raises `Terminated` (a KeyboardInterrupt) in the main thread. Elsewhere, where
    Python cannot set signal handlers, it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous_hook = sys.unraisablehook
    previous = {s: signal.signal(s, _raise) for s in (signal.SIGTERM, signal.SIGALRM)}
    sys.unraisablehook = lambda u: _dropped(u, previous_hook)
    _State.raised = False
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        for s, handler in previous.items():
            signal.signal(s, handler)
        sys.unraisablehook = previous_hook
        _State.raised = False


def raise_if_stopping() -> None:
    """For an `except Exception:` that carries on: a SIGTERM that arrived wrapped by ctypes must
    not be swallowed with the error it was mistaken for."""
    if _State.raised:
        raise Terminated()


def stop_signal(exc: BaseException) -> signal.Signals | None:
    """The signal that stopped the command, when `exc` is what it became on its way up: SIGTERM once
    one has been raised (it may arrive wrapped, as a ctypes.ArgumentError), SIGINT for Ctrl-C."""
    if _State.raised or isinstance(exc, Terminated):
        return signal.SIGTERM
    return signal.SIGINT if isinstance(exc, KeyboardInterrupt) else None
