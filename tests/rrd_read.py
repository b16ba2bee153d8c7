"""Reading rerun recordings back with rerun's own CLI, for the tests of every folder that writes
one (tests/ is on pytest's path: pyproject.toml)."""

import collections
import re
import shutil
import subprocess
import sys
from pathlib import Path

RERUN = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def rrd_rows(path) -> dict:
    """Rows per entity path in a recording, read back with rerun's own CLI."""
    out = subprocess.run([RERUN, "rrd", "print", str(path)], capture_output=True, text=True, check=True).stdout
    rows = collections.Counter()
    for n, entity in re.findall(r"with (\d+) rows .*? - (/\S+)", out):
        rows[entity] += int(n)
    return rows
