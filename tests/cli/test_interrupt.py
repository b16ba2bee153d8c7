"""SIGTERM becomes an exception that reaches the command's top, also where Python would drop or wrap it."""

import ctypes
import os
import signal
import time
import weakref

import pytest

from mjdrive.utils.errors import Terminated
from mjdrive.utils.interrupt import raise_if_stopping, sigterm_raises, stop_signal


def _sigterm_self():
    os.kill(os.getpid(), signal.SIGTERM)
    for _ in range(100_000):  # the handler runs at one of these steps, inside the caller's context
        pass


def _busy(seconds):
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        time.sleep(0.001)


def test_sigterm_raises_terminated_and_the_handler_is_restored():
    before = signal.getsignal(signal.SIGTERM)
    with sigterm_raises(), pytest.raises(Terminated) as exc:
        _sigterm_self()
        _busy(1.0)
    assert stop_signal(exc.value) == signal.SIGTERM
    assert signal.getsignal(signal.SIGTERM) is before


def test_a_sigterm_dropped_by_a_weakref_callback_is_raised_again():
    class Thing:
        pass

    with sigterm_raises(), pytest.raises(Terminated):
        thing = Thing()
        ref = weakref.ref(thing, lambda r: _sigterm_self())  # Python prints and drops what a callback raises
        del thing
        assert ref() is None
        _busy(1.0)  # the retry lands here


def test_a_sigterm_wrapped_by_ctypes_is_still_recognised():
    class Argument:
        @property
        def _as_parameter_(self):  # runs while ctypes converts the argument
            _sigterm_self()
            return 0

    labs = ctypes.CDLL(None).labs
    labs.argtypes = [ctypes.c_long]
    with sigterm_raises():
        with pytest.raises(ctypes.ArgumentError) as exc:
            labs(Argument())
        assert stop_signal(exc.value) == signal.SIGTERM
        with pytest.raises(Terminated):  # where an `except Exception:` would have carried on
            raise_if_stopping()
    raise_if_stopping()  # the next command starts afresh


def test_ctrl_c_and_ordinary_errors_are_told_apart():
    with sigterm_raises():
        assert stop_signal(KeyboardInterrupt()) == signal.SIGINT
        assert stop_signal(ValueError("x")) is None
