"""VehicleEnv: one vehicle as a plain ``gymnasium.Env`` (for ``gymnasium.make``, the env
checker, and Gymnasium's own SyncVectorEnv / AsyncVectorEnv).

It is a :class:`~taichi_vehicle.envs.vector_env.VehicleVectorEnv` of one vehicle with
autoreset disabled: the same task, observation, reward and random stream
(``vehicle_id`` picks which stream: ``default_rng([seed, vehicle_id])``), so
``VehicleEnv(task, vehicle_id=i)`` reset with seed s runs exactly vehicle i of a
``VehicleVectorEnv`` reset with seed s, given the same actions.
"""

from __future__ import annotations

import numpy as np
import gymnasium as gym
from gymnasium.vector import AutoresetMode

from .vector_env import VehicleVectorEnv, check_actions, check_seed


class VehicleEnv(gym.Env):
    """One vehicle of ``task``; keyword arguments as for :class:`VehicleVectorEnv`
    (``max_episode_steps``, ``dt``, ``substeps``, ``fp``, ``height_grid``,
    ``scene_overrides``, ``render_size``) except ``num_envs`` and ``autoreset_mode``.

    ``step`` takes an action of shape (3,) (throttle [-1, 1], brake [0, 1], steer [-1, 1]):
    not real numbers, a wrong shape or a non-finite value is a ValueError, values out of
    range are clipped. After an episode ends (terminated or truncated), call ``reset``:
    another ``step`` first is a ``gymnasium.error.ResetNeeded``; after ``close``, a
    ``gymnasium.error.ClosedEnvironmentError``."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50}

    def __init__(self, task="CrossCrest", render_mode: str | None = None, vehicle_id: int = 0, **kwargs):
        for bad in ("num_envs", "autoreset_mode", "vehicle_ids"):
            if bad in kwargs:
                raise TypeError(f"VehicleEnv: {bad} is not an argument of a one-vehicle env")
        self._vec = VehicleVectorEnv(num_envs=1, task=task, render_mode=render_mode,
                                     autoreset_mode=AutoresetMode.DISABLED, vehicle_ids=[int(vehicle_id)],
                                     **kwargs)
        self.task = self._vec.task
        self.render_mode = render_mode
        self.observation_space = self._vec.single_observation_space
        self.action_space = self._vec.single_action_space
        self.metadata = {**type(self).metadata, "render_fps": self._vec.metadata["render_fps"]}
        self._needs_reset = True

    @property
    def sim(self):
        """The one-vehicle :class:`taichi_vehicle.Simulator` underneath."""
        return self._vec.sim

    @property
    def vector_env(self) -> VehicleVectorEnv:
        return self._vec

    @staticmethod
    def _one(info: dict) -> dict:
        return {k: (v[0].item() if isinstance(v, np.ndarray) and v.dtype != object else v[0])
                for k, v in info.items() if not k.startswith("_")}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """``seed``: a non-negative int (NumPy integers too) or None; ``options`` as for
        :meth:`VehicleVectorEnv.reset` (one vehicle)."""
        self._vec._check_open("reset()")
        seed = check_seed(seed, None)
        self._vec._check_options(options)          # refused before anything changes
        super().reset(seed=seed)
        obs, info = self._vec.reset(seed=seed, options=options)
        self._needs_reset = False
        return obs[0], self._one(info)

    def step(self, action):
        self._vec._check_open("step()")
        a = check_actions(action, (3,), "action")
        if self._vec._done[0]:
            raise gym.error.ResetNeeded("step(): the episode ended (terminated or truncated); call reset() first")
        obs, r, term, trunc, info = self._vec.step(a[None, :])
        return obs[0], float(r[0]), bool(term[0]), bool(trunc[0]), self._one(info)

    def render(self):
        return self._vec.render()

    def close(self):
        self._vec.close()
        super().close()
