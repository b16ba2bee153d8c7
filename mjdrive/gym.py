"""gymnasium adapter: `gymnasium.make("mjdrive/ShortRoute-v0")` after `import mjdrive`.

A thin adapter over the dm_control tasks (shimmy's generic one renders through dm_control's
own contexts and flattens nothing we need, so ours stays 60 lines): Dict observation space from
the dm_env specs, Box action space, `terminated` at infractions / route completion (discount 0),
`info` with the infractions and scores, and `render_mode="rgb_array"` (chase camera, or
`render_camera="top_down"`).
"""

from __future__ import annotations

import gymnasium
import numpy as np
from gymnasium import spaces

from mjdrive.tasks import TASK_NAMES
from mjdrive.utils.errors import UsageError


def gym_id(task: str, version: int = 0) -> str:
    """The gymnasium id of a registered task: short_route -> mjdrive/ShortRoute-v0."""
    return f"mjdrive/{''.join(part.capitalize() for part in task.split('_'))}-v{version}"


IDS = {gym_id(task): task for task in TASK_NAMES}  # from the one registry, not a second list


def _space(spec):
    dtype = np.dtype(spec.dtype)
    if dtype == np.uint8:
        return spaces.Box(0, 255, spec.shape, np.uint8)
    low = getattr(spec, "minimum", -np.inf)
    high = getattr(spec, "maximum", np.inf)
    return spaces.Box(np.broadcast_to(low, spec.shape).astype(dtype),
                      np.broadcast_to(high, spec.shape).astype(dtype), spec.shape, dtype)


class MjDriveEnv(gymnasium.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, task: str = "short_route", render_mode: str | None = None,
                 render_size: tuple[int, int] = (480, 320), render_camera: str = "chase", **task_kwargs):
        import mjdrive.tasks

        if render_mode not in (None, "rgb_array"):
            raise UsageError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.task_name, self.task_kwargs = task, task_kwargs
        self.dm_env = mjdrive.tasks.load(task, **task_kwargs)
        self.render_mode, self.render_size, self.render_camera = render_mode, render_size, render_camera
        self.observation_space = spaces.Dict({k: _space(s) for k, s in self.dm_env.observation_spec().items()})
        a = self.dm_env.action_spec()
        self.action_space = spaces.Box(a.minimum.astype(np.float32), a.maximum.astype(np.float32), a.shape, np.float32)
        self._renderer = None
        self._needs_reset = True

    def _obs(self, timestep):
        return {k: np.asarray(v, dtype=self.observation_space[k].dtype) for k, v in timestep.observation.items()}

    def _info(self):
        task = self.dm_env.task
        return {"status": task.status, "infractions": [i.to_dict() for i in task.infractions],
                "crossed": task.tracker.crossed, "route": task.route.name}

    def reset(self, *, seed: int | None = None, options=None):
        super().reset(seed=seed)
        if seed is not None:  # reseeds the task's start and route draws
            self.dm_env.task.reseed(seed)
        obs = self._obs(self.dm_env.reset())
        self._needs_reset = False
        return obs, self._info()

    def step(self, action):
        if self._needs_reset:
            # the dm_env underneath would silently start a new episode (reward None)
            raise gymnasium.error.ResetNeeded(
                "step() called before reset() or after the episode ended (terminated or truncated); "
                "call env.reset() first")
        ts = self.dm_env.step(action)
        terminated = bool(ts.last() and ts.discount == 0.0)
        truncated = bool(ts.last() and not terminated)
        self._needs_reset = terminated or truncated
        return self._obs(ts), float(ts.reward), terminated, truncated, self._info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        from mjdrive.sim.sensors import ViewRenderer

        task = self.dm_env.task
        if self._renderer is None:
            self._renderer = ViewRenderer(task.render_model, *self.render_size)
        world = task.world
        # decor: the task's signal lamps and lighting (the render model is shared in a process)
        if self.render_camera == "top_down":
            return self._renderer.render(world.data, top_down=(*world.position[:2], 60.0), decor=task.decor)
        return self._renderer.render(world.data, "chase", decor=task.decor)

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


# gymnasium 0.29 (which HumanCompatibleAI/imitation 1.0.1 pins: docs/reproduction/imitation_reference.py)
# has no AutoresetMode: the single env works there, the batched one needs gymnasium >= 1.0
_AUTORESET = getattr(gymnasium.vector, "AutoresetMode", None)


class MjDriveVectorEnv(gymnasium.vector.VectorEnv):
    """`num_envs` worlds of a fixed route stepped in one call on MuJoCo Warp (mjdrive.tasks.batched):
    `gymnasium.make_vec("mjdrive/ShortRoute-v0", num_envs=N, vectorization_mode="vector_entry_point")`.
    Next-step autoreset, as gymnasium's own vector envs: the step after an episode ended returns that
    world's first observation, reward 0, and ignores its action. `info` holds the ended episodes'
    scores (paper_score, route_completion, driving_score, with gymnasium's `_key` masks). Cameras as
    the single env's (`cameras`, `camera_size`); the empty town (docs/warp.md). In evaluation mode every
    episode starts at the route start; `mode="training"` restarts them as the tasks' training mode does
    (`restart_back_off`, `restart_after_completion`, `route_start_share`; drawn from `reset(seed=...)`), and `privileged`
    adds the privileged state. Other task options are refused, naming the sync vectoriser that takes them."""

    metadata = {"autoreset_mode": _AUTORESET.NEXT_STEP if _AUTORESET else "next_step", "render_modes": []}
    SCORES = ("paper_score", "route_completion", "driving_score")

    def __init__(self, num_envs: int = 1, task: str = "short_route", cameras: bool = True,
                 camera_size: tuple[int, int] | None = None, protocol: str = "paper", device: str | None = None,
                 mode: str = "evaluation", restart_back_off: float = 0.0, restart_after_completion: str = "start",
                 privileged: bool = False, route_start_share: float = 0.0, **unsupported):
        from mjdrive.sim.batched import import_warp
        from mjdrive.sim.sensors import CameraConfig
        from mjdrive.tasks.batched import BatchedRouteEnv

        sync = "make_vec(..., vectorization_mode='sync') steps MuJoCo processes with every task option"
        if unsupported:
            raise UsageError(f"the warp vector env takes num_envs, cameras, camera_size, protocol, device, mode, "
                             f"restart_back_off, restart_after_completion, route_start_share and privileged, not "
                             f"{', '.join(sorted(unsupported))}; {sync}")
        try:
            import_warp()
        except UsageError as exc:
            raise UsageError(f"{exc}; or {sync}") from None
        if cameras and camera_size is None:
            camera_size = (CameraConfig().width, CameraConfig().height)
        camera_size = tuple(camera_size) if cameras else None
        self.num_envs = int(num_envs)
        self.env = BatchedRouteEnv(task, self.num_envs, camera_size, protocol, device, mode=mode,
                                   restart_back_off=restart_back_off, restart_after_completion=restart_after_completion,
                                   privileged=privileged, route_start_share=route_start_share)
        single = {k: _space(v) for k, v in self.env.state_spec.items()}
        if camera_size:
            single = {"cameras": spaces.Box(0, 255, (3, camera_size[1], camera_size[0], 3), np.uint8), **single}
        self.single_observation_space = spaces.Dict(single)
        self.single_action_space = spaces.Box(np.float32([-1, 0]), np.float32([1, 1]), (2,), np.float32)
        self.observation_space = gymnasium.vector.utils.batch_space(self.single_observation_space, self.num_envs)
        self.action_space = gymnasium.vector.utils.batch_space(self.single_action_space, self.num_envs)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)

    def reset(self, *, seed=None, options=None):
        """New episodes in every world, or in those of options["reset_mask"] (the others as they are); `seed`
        seeds the training restarts."""
        super().reset(seed=seed)
        if seed is not None:
            self.env.reseed(seed)
        mask = (options or {}).get("reset_mask")
        worlds = None if mask is None else np.asarray(mask, dtype=bool)
        self._autoreset[slice(None) if worlds is None else worlds] = False
        return self.env.reset(worlds), {}

    def step(self, actions):
        again = np.flatnonzero(self._autoreset)
        if len(again) < self.num_envs:
            obs, reward, terminated, truncated, ended = self.env.step(actions, observe=not len(again))
        else:
            reward, terminated, truncated, ended = (np.zeros(self.num_envs), np.zeros(self.num_envs, bool),
                                                    np.zeros(self.num_envs, bool), {})
        if len(again):  # their episodes ended at the last step: they start again, their actions unused
            obs = self.env.reset(worlds=again)  # everyone's observation, drawn once
            reward[again], terminated[again], truncated[again] = 0.0, False, False
        info = {}
        if ended:
            mask = np.zeros(self.num_envs, dtype=bool)
            mask[list(ended)] = True
            for key in self.SCORES:
                info[key] = np.array([ended[i][key] if i in ended else 0.0 for i in range(self.num_envs)])
                info["_" + key] = mask
        self._autoreset = terminated | truncated
        return obs, reward, terminated, truncated, info


def register_envs():
    from mjdrive.tasks.batched import SUPPORTED

    for env_id, task in IDS.items():
        if env_id not in gymnasium.registry:
            vector = {"vector_entry_point": "mjdrive.gym:MjDriveVectorEnv"} if task in SUPPORTED else {}
            gymnasium.register(env_id, entry_point="mjdrive.gym:MjDriveEnv", kwargs={"task": task},
                               disable_env_checker=False, **vector)
