"""One writer per run folder: a second training or reproduce process is refused, never let both
overwrite one folder's checkpoints; the lock goes with its process, kill -9 included."""

import os
import signal
import subprocess
import sys

import pytest

from mjdrive.utils import atomic
from mjdrive.agents.bc_config import BCConfig
from mjdrive.agents.ppo import PPOConfig
from mjdrive.utils.errors import UsageError

HOLD = "import sys, time; from mjdrive.utils import atomic\nwith atomic.exclusive(sys.argv[1]):\n    print('held', flush=True); time.sleep(120)"


@pytest.fixture
def held(tmp_path):
    """A real other process holding tmp_path/run."""
    folder = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", HOLD, str(folder)], stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == "held"
    yield folder, proc
    proc.kill()
    proc.wait()


def test_a_second_training_into_a_held_folder_is_refused_with_the_holders_pid(held, tmp_path):
    from mjdrive.agents.bc import train_bc
    from mjdrive.agents.learner import train
    from mjdrive.bench.reproduce import reproduce
    from mjdrive.bench.reproduce_plan import ReproduceConfig

    folder, proc = held
    before = sorted(p.name for p in folder.iterdir())
    with pytest.raises(UsageError, match=f"in use by another mjdrive .*pid {proc.pid}"):
        train(PPOConfig(out=str(folder), preset="state", actors=1, interactions=10, timesteps_per_update=10),
              progress=False)
    dataset = tmp_path / "demos.h5"
    from mjdrive.data.dataset import record

    record("short_route", 1, dataset, camera_size=(96, 54), progress=False)
    with pytest.raises(UsageError, match=f"pid {proc.pid}"):
        train_bc(BCConfig(dataset=str(dataset), out=str(folder), epochs=1), progress=False)
    with pytest.raises(UsageError, match=f"pid {proc.pid}"):
        reproduce(ReproduceConfig(out=str(folder), seeds=1, interactions=10))
    assert sorted(p.name for p in folder.iterdir()) == before  # nothing written beside the holder


def test_the_lock_goes_with_a_killed_holder(held):
    folder, proc = held
    with pytest.raises(UsageError):
        with atomic.exclusive(folder):
            pass
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    with atomic.exclusive(folder) as f:  # no stale lock to delete
        assert (f / atomic.LOCK_NAME).read_text() == str(os.getpid())
