"""A physics change must not pass unnoticed: the expert's drive of the short route, pose by pose,
against the one recorded on the pinned simulator (tests/sim/expert_short_route.json). Every
score in the docs assumes that drive; a new MuJoCo or dm_control that moves it fails here, naming
the versions, before it moves a figure. Regenerate (after re-measuring the figures) with
`python tests/sim/test_simulator_pin.py --write`."""

import json
import sys
from pathlib import Path

import numpy as np

import mjdrive.tasks
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.utils.versions import package_versions

REFERENCE = Path(__file__).parent / "expert_short_route.json"
EVERY = 10  # poses kept: one in EVERY steps, and the last


def expert_drive() -> dict:
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=0)
    ts, poses = env.reset(), []
    while not ts.last():
        w = env.task.world
        poses.append([*w.position[:2], w.heading])
        ts = env.step(expert.act(ts.observation))
    kept = poses[::EVERY] + [poses[-1]]
    return {"steps": len(poses), "status": env.task.status, "poses": np.round(kept, 9).tolist()}


def test_the_expert_drives_the_short_route_as_on_the_pinned_simulator():
    ref = json.loads(REFERENCE.read_text())
    now = expert_drive()
    versions = {k: v for k, v in package_versions().items() if k != "torch_version"}
    recorded = {k: ref[k] for k in versions}
    assert now["status"] == ref["status"] == "completed"
    assert now["steps"] == ref["steps"], (f"the drive took {now['steps']} steps, {ref['steps']} on {recorded}; "
                                          f"installed: {versions}")
    drift = np.abs(np.asarray(now["poses"]) - np.asarray(ref["poses"])).max()
    assert drift < 1e-6, f"the expert's poses moved by up to {drift:.3g} from those on {recorded}; installed: {versions}"


def test_checkpoints_and_datasets_record_the_simulator_they_were_made_on(tmp_path):
    import h5py
    from importlib.metadata import version

    from mjdrive.agents.checkpoint import load_checkpoint, save_checkpoint
    from mjdrive.data.dataset import DemoDataset, record

    save_checkpoint(tmp_path / "a.pt", {"kind": "bc"})
    ck = load_checkpoint(tmp_path / "a.pt")
    record("short_route", 1, tmp_path / "d.h5", cameras=False, progress=False)
    DemoDataset(tmp_path / "d.h5")  # the new attrs pass the metadata checks and the fingerprint
    with h5py.File(tmp_path / "d.h5") as f:
        attrs = dict(f.attrs)
    for key, dist in (("mujoco_version", "mujoco"), ("dm_control_version", "dm-control"), ("torch_version", "torch")):
        assert ck[key] == attrs[key] == version(dist)


if __name__ == "__main__" and sys.argv[1:] == ["--write"]:
    REFERENCE.parent.mkdir(exist_ok=True)
    REFERENCE.write_text(json.dumps({**{k: v for k, v in package_versions().items() if k != "torch_version"},
                                     **expert_drive()}) + "\n")
    print(f"wrote {REFERENCE}")
