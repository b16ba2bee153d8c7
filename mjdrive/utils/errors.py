"""The errors mjdrive raises on purpose. The command line prints these as one line naming the
fix; anything else is a bug and keeps its traceback.

Each also derives from the built-in class a Python caller would expect (ValueError for a bad
value, KeyError for an unknown name, ...), so `except ValueError` keeps working.
"""

from __future__ import annotations


class MjdriveError(Exception):
    """Base of mjdrive's own errors."""


class UsageError(MjdriveError, ValueError):
    """A bad argument, option or input file; the message says what to do instead."""


class OptionError(MjdriveError, TypeError):
    """An unknown or misplaced option."""


class UnknownNameError(MjdriveError, KeyError):
    """An unknown task, domain or other registered name; the message lists the valid ones."""

    def __str__(self):  # KeyError would quote the message
        return str(self.args[0]) if self.args else ""


class MissingFileError(MjdriveError, FileNotFoundError):
    """A file that should be there is not."""


class StateError(MjdriveError, RuntimeError):
    """An operation asked at the wrong time, or a run that cannot go on (the message says why)."""


class DiskFullError(MjdriveError, OSError):
    """The file system ran out of space mid-write; the partial file is gone, the last good one kept."""

    def __str__(self):  # the message alone, without OSError's "[Errno 28]"
        return str(self.strerror)


class Terminated(KeyboardInterrupt):
    """SIGTERM, raised the way Ctrl-C is, so that `finally` blocks (stage timings, actor shutdown,
    temporary files) run before the process ends; the default SIGTERM action skips them."""

    def __init__(self, message: str = "stopped by SIGTERM"):
        super().__init__(message)
