import subprocess
import sys
import zipfile
from pathlib import Path

import mjdrive
import mjdrive.agents
import mjdrive.assets
import mjdrive.tasks

ROOT = Path(__file__).resolve().parents[1]


def test_subpackages_come_from_their_source_folders():
    assert Path(mjdrive.tasks.__file__).parent == ROOT / "tasks"
    assert Path(mjdrive.agents.__file__).parent == ROOT / "agents"
    assert (Path(mjdrive.assets.__file__).parent / "car.xml").exists()


def test_wheel_installs_nothing_generic_at_top_level(tmp_path):
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q",
                    "-w", str(tmp_path), str(ROOT)], check=True)
    wheel = next(tmp_path.glob("mjdrive-*.whl"))
    names = zipfile.ZipFile(wheel).namelist()
    tops = {n.split("/")[0] for n in names}
    assert tops <= {"mjdrive", f"mjdrive-{mjdrive.__version__}.dist-info"}, tops
    assert "mjdrive/tasks/route_following.py" in names
    assert "mjdrive/agents/__init__.py" in names
    assert "mjdrive/assets/car.xml" in names


def test_cli_help_lists_subcommands():
    out = subprocess.run([sys.executable, "-m", "mjdrive.cli", "--help"], capture_output=True, text=True, check=True)
    for cmd in ("snapshot", "tasks"):
        assert cmd in out.stdout


def test_a_folder_named_mjdrive_in_the_current_directory_is_named_as_the_cause(tmp_path):
    """A clone named mjdrive, run from the folder above it: Python imports the clone as an empty
    namespace package; the first module imported says so instead of failing later on EGL."""
    (tmp_path / "mjdrive").symlink_to(ROOT, target_is_directory=True)
    for code in ("import mjdrive.tasks", "import mjdrive.agents.checkpoint"):
        res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True)
        assert res.returncode != 0 and "a folder without mjdrive's __init__.py" in res.stderr, res.stderr[-1500:]
        assert str(tmp_path / "mjdrive") in res.stderr
    cli = subprocess.run([sys.executable, "-m", "mjdrive.cli", "tasks"], cwd=tmp_path, capture_output=True, text=True)
    assert cli.returncode != 0 and "current directory first" in cli.stderr
