"""Gymnasium environments over the Taichi vehicle simulator (docs/ENVS.md).

Importing this package registers the tasks with ``gymnasium.register`` and imports
neither Taichi nor the simulator: ``gymnasium.make("TaichiVehicle/CrossCrest-v0")``
builds a one-vehicle :class:`VehicleEnv`, ``gymnasium.make_vec(..., num_envs=B)`` a
:class:`VehicleVectorEnv` of B vehicles in one Simulator batch (its vector entry point;
``vectorization_mode="sync"`` gives Gymnasium's SyncVectorEnv over VehicleEnvs instead).
Taichi is initialised when the first env is built, if it is not already (float32 on the
CPU by default).

Registered ids: ``TaichiVehicle/CrossCrest-v0``, ``TaichiVehicle/Climb-v0``,
``TaichiVehicle/HoldSpeed-v0``, ``TaichiVehicle/Park-v0``.
"""

from __future__ import annotations

import gymnasium

from .tasks import ENV_IDS, TASKS, Task, get_task

__all__ = ["ENV_IDS", "TASKS", "Task", "VehicleEnv", "VehicleVectorEnv", "get_task", "register_envs"]

_LAZY = {"VehicleEnv": ".single_env", "VehicleVectorEnv": ".vector_env"}


def register_envs() -> None:
    """Register every task (idempotent)."""
    for name, env_id in ENV_IDS.items():
        if env_id in gymnasium.registry:
            continue
        gymnasium.register(
            id=env_id,
            entry_point="taichi_vehicle.envs.single_env:VehicleEnv",
            vector_entry_point="taichi_vehicle.envs.vector_env:VehicleVectorEnv",
            kwargs={"task": name},
            # episodes are truncated inside the env (max_episode_steps argument, default
            # the task's), so no TimeLimit is added here
            max_episode_steps=None,
        )


register_envs()


def __getattr__(name):
    if name in _LAZY:
        import importlib

        value = getattr(importlib.import_module(_LAZY[name], __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'taichi_vehicle.envs' has no attribute {name!r}")
