"""The fork rule and the GL error messages, each in a fresh process (GL state is per process)."""

import ctypes.util
import os
import signal
import subprocess
import sys
import textwrap

import gymnasium
import numpy as np
import pytest

VECTOR = textwrap.dedent('''
    import sys
    import gymnasium
    import mjdrive

    def make():
        return gymnasium.make("mjdrive/ShortRoute-v0", camera_size=(32, 18))

    if __name__ == "__main__":
        env = make()
        env.reset(seed=0)  # this process now holds GL state
        vec = gymnasium.vector.AsyncVectorEnv([make, make], context=sys.argv[1])
        obs, _ = vec.reset(seed=0)
        vec.step(vec.action_space.sample())
        print("stepped", obs["cameras"].shape, flush=True)
        vec.close()
''')


def run_script(tmp_path, source, *args, env=None, timeout=120):
    script = tmp_path / "script.py"
    script.write_text(source)
    proc = subprocess.Popen([sys.executable, str(script), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True, env={**os.environ, **(env or {})})
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)  # the workers too, not only the parent
        proc.communicate()
        pytest.fail(f"{args} hung for {timeout} s")
    return proc.returncode, out, err


def test_async_vector_env_fork_fails_clearly_and_spawn_works(tmp_path):
    rc, out, err = run_script(tmp_path, VECTOR, "fork", timeout=90)
    assert rc != 0 and "ForkedGLError" in err and "'spawn'" in err and "forkserver" in err
    rc, out, err = run_script(tmp_path, VECTOR, "spawn", timeout=120)
    assert rc == 0 and "stepped (2, 3, 18, 32, 3)" in out, err[-3000:]


def test_fork_rule_helpers_in_this_process():
    from mjdrive.sim import glcheck
    from mjdrive.sim.sensors import render_view
    import mujoco

    model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
    render_view(model, mujoco.MjData(model), 16, 16, camera=-1)
    assert glcheck.gl_used() and not glcheck.inherited_gl()
    with pytest.raises(glcheck.ForkedGLError, match="spawn"):
        glcheck.check_can_fork("actors")
    assert glcheck.safe_start_method() in ("forkserver", "spawn")


STATE_AND_CAMERAS = textwrap.dedent('''
    import mjdrive.tasks
    env = mjdrive.tasks.load("short_route", cameras=False)
    env.reset()
    env.step([0.0, 0.5])
    print("state-only ok", flush=True)
    try:
        mjdrive.tasks.load("short_route", camera_size=(32, 18)).reset()
    except Exception as exc:
        print("camera error:", type(exc).__name__, exc, flush=True)
''')


def test_rendering_disabled_is_explained_and_state_only_works(tmp_path):
    rc, out, err = run_script(tmp_path, STATE_AND_CAMERAS, env={"MUJOCO_GL": "disable"})
    assert rc == 0, err[-3000:]
    assert "state-only ok" in out and "camera error: RenderingUnavailable rendering is disabled" in out
    assert "cameras=False" in out


@pytest.mark.skipif(ctypes.util.find_library("OSMesa") is not None, reason="OSMesa is installed here")
def test_missing_osmesa_breaks_only_the_cameras(tmp_path):
    rc, out, err = run_script(tmp_path, STATE_AND_CAMERAS, env={"MUJOCO_GL": "osmesa"})
    assert rc == 0, err[-3000:]
    assert "state-only ok" in out and "MUJOCO_GL=osmesa but no OSMESA library" in out and "libosmesa6" in out


def test_huge_camera_size_blames_the_size_not_the_backend(tmp_path):
    src = STATE_AND_CAMERAS.replace("camera_size=(32, 18)", "camera_size=(40000, 30000)")
    rc, out, err = run_script(tmp_path, src)
    assert rc == 0, err[-3000:]
    assert "camera error: RenderSizeError" in out and "40000x30000" in out and "smaller camera_size" in out
    assert "Install an off-screen OpenGL backend" not in out


def test_gym_step_after_the_end_raises_reset_needed():
    env = gymnasium.make("mjdrive/ShortRoute-v0", cameras=False)
    with pytest.raises(gymnasium.error.ResetNeeded):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    for _ in range(10_000):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))  # never moves: blocked
        if terminated or truncated:
            break
    assert terminated or truncated
    with pytest.raises(gymnasium.error.ResetNeeded, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset(seed=0)
    env.step(np.zeros(2, np.float32))
