"""The batched worlds on MuJoCo Warp (its CPU device here) against the MuJoCo backend."""

import numpy as np
import pytest

import mjdrive.tasks
from mjdrive.data.expert import Expert, ExpertConfig
from mjdrive.sim import car as car_lib
from mjdrive.sim.batched import BatchedWorlds, ackermann_batch, check_actions
from mjdrive.utils.errors import StateError, UsageError

pytest.importorskip("mujoco_warp", reason='pip install "mjdrive[warp]" (setup.sh installs it)')


def test_the_batched_ackermann_angles_are_the_cars():
    steer = np.concatenate([np.linspace(-1, 1, 41), [1e-7, -1e-7, 2e-6, -2e-6]])
    expected = np.array([car_lib.ackermann_angles(float(s)) for s in steer])
    np.testing.assert_allclose(ackermann_batch(steer), expected, rtol=0, atol=1e-12)


def test_bad_actions_name_the_worlds_and_the_shape():
    with pytest.raises(UsageError, match=r"worlds \[1\]"):
        check_actions([[0.0, 0.5], [np.nan, 0.5]], 2, allow_brake=False)
    with pytest.raises(UsageError, match=r"shape \(2, 2\)"):
        check_actions([[0.0, 0.5, 0.0]] * 2, 2, allow_brake=False)  # no brake in the paper's town
    clipped = check_actions([[3.0, -1.0, 2.0]], 1, allow_brake=True)
    assert clipped.tolist() == [[1.0, 0.0, 1.0]]


@pytest.fixture(scope="module")
def expert_drive():
    """The clean expert's drive of the short route on the MuJoCo backend: its start, actions and poses."""
    env = mjdrive.tasks.load("short_route", seed=0, cameras=False)
    expert = Expert(env, ExpertConfig(steer_noise=0.0), seed=0)
    ts = env.reset()
    w = env.task.world
    start = [*w.position[:2], w.heading, w.forward_speed]
    actions, poses = [], []
    while not ts.last():
        actions.append(expert.act(ts.observation))
        ts = env.step(actions[-1])
        poses.append([*w.position[:2], w.heading, w.forward_speed])
    assert env.task.status == "completed"
    return env.physics.model.ptr, np.array(start), np.array(actions), np.array(poses)


@pytest.mark.slow
def test_the_same_controls_drive_the_route_as_on_the_mujoco_backend(expert_drive):
    model, start, actions, poses = expert_drive
    worlds = BatchedWorlds(model, 3, device="cpu")
    worlds.place(np.tile(start, (3, 1)))
    got = []
    for a in actions:
        worlds.step(np.tile(a, (3, 1)))
        got.append(np.column_stack([worlds.positions()[:, :2], worlds.headings(), worlds.forward_speeds()]))
    got = np.array(got)  # (T, N, 4)
    assert (got == got[:, :1]).all()  # every world the same, bit for bit
    distance = np.hypot(*(got[:, 0, :2] - poses[:, :2]).T)
    heading = np.abs((got[:, 0, 2] - poses[:, 2] + np.pi) % (2 * np.pi) - np.pi)
    # measured: 1.7 cm at most over the 217 steps, heading 3e-6 rad, speed 1e-5 m/s (float32 positions
    # 1.2 km from the origin round to 0.1 mm a substep on warp, float64 on MuJoCo)
    assert distance.max() < 0.05, f"the car drifted {distance.max():.3f} m from the MuJoCo backend's"
    assert heading.max() < 1e-4 and np.abs(got[:, 0, 3] - poses[:, 3]).max() < 1e-3
    assert not worlds.is_unstable().any()


def test_worlds_are_independent_and_runs_repeat(expert_drive):
    model, start, actions, _ = expert_drive
    runs = []
    for _ in range(2):
        worlds = BatchedWorlds(model, 2, device="cpu")
        worlds.place(np.array([start, start + [0.0, 20.0, 0.0, 3.0]]))  # a second car 20 m on, moving
        for a in actions[:15]:
            worlds.step(np.array([a, [0.0, 0.0]]))
        runs.append(worlds.positions())
        alone = BatchedWorlds(model, 1, device="cpu")
        alone.place(start[None])
        for a in actions[:15]:
            alone.step(a[None])
        np.testing.assert_array_equal(alone.positions()[0], runs[-1][0])  # what another world does is no matter
    np.testing.assert_array_equal(runs[0], runs[1])
    # placing one world again leaves the other as it was
    before = worlds.positions()
    worlds.place(start[None], worlds=[1])
    after = worlds.positions()
    np.testing.assert_array_equal(after[0], before[0])
    np.testing.assert_allclose(after[1, :2], start[:2], atol=1e-4)
    with pytest.raises(UsageError, match="distinct indices"):
        worlds.place(np.tile(start, (2, 1)), worlds=[1, 1])


def test_a_snapshot_restores_the_steps_that_followed_it(expert_drive):
    model, start, actions, _ = expert_drive
    worlds = BatchedWorlds(model, 2, device="cpu")
    worlds.place(np.array([start, start + [0.0, 10.0, 0.0, 4.0]]))
    for a in actions[:10]:
        worlds.step(np.tile(a, (2, 1)))
    snapshot = worlds.get_state()
    ahead = []
    for a in actions[10:25]:
        worlds.step(np.tile(a, (2, 1)))
        ahead.append(np.column_stack([worlds.positions(), worlds.forward_speeds(), worlds.times()]))
    other = BatchedWorlds(model, 2, device="cpu")  # fresh worlds, put back to the snapshot
    other.set_state(snapshot)
    for k, a in enumerate(actions[10:25]):
        other.step(np.tile(a, (2, 1)))
        again = np.column_stack([other.positions(), other.forward_speeds(), other.times()])
        np.testing.assert_array_equal(again, ahead[k])
    with pytest.raises(StateError, match="same model and nworld"):
        BatchedWorlds(model, 3, device="cpu").set_state(snapshot)


def test_the_cameras_see_what_the_rasteriser_sees():
    from mjdrive.sim.batched import BatchedCameras

    env = mjdrive.tasks.load("short_route", seed=0, camera_size=(96, 54))
    ts = env.reset()
    w = env.task.world
    start = np.array([*w.position[:2], w.heading, w.forward_speed])
    for _ in range(20):
        ts = env.step(np.array([0.05, 0.5]))
    worlds = BatchedWorlds(env.physics.model.ptr, 2, device="cpu")
    worlds.place(np.array([start, start + [0.0, 40.0, 0.0, 0.0]]))  # the second car 40 m up the road
    for _ in range(20):
        worlds.step(np.array([[0.05, 0.5], [0.05, 0.5]]))
    frames = BatchedCameras(worlds, env.task.render_model, 96, 54).render()
    assert frames.shape == (2, 3, 54, 96, 3) and frames.dtype == np.uint8
    diff = np.abs(frames[0].astype(int) - ts.observation["cameras"].astype(int))
    # measured: 9.6 / 255 on average, 0.3% of pixels off by more than 60 (no fog, no mipmaps on warp)
    assert diff.mean() < 16 and (diff.max(-1) > 60).mean() < 0.02, (diff.mean(), (diff.max(-1) > 60).mean())
    assert np.abs(frames[1].astype(int) - frames[0].astype(int)).mean() > 2 * diff.mean()  # another place, another view
