"""VehicleVectorEnv: a Gymnasium vector environment over ONE Simulator batch.

Every sub-environment is one vehicle of a single :class:`taichi_vehicle.Simulator` batch.
A control step sets the batch's commands (``Control.set``) and advances all vehicles
``substeps`` physics steps in one kernel launch (``Simulator.step``); vehicles whose
episode ended are put back alone (``Simulator.reset_vehicles``: the same compiled kernel,
the other vehicles untouched) with a new start and new ground parameters drawn from their
own random stream. See docs/ENVS.md.

Taichi is initialised lazily: if it is not initialised yet, the constructor calls
``taichi_vehicle.init(arch="cpu", fp=fp or 32)``; if it is, the env takes it as given and
runs at its precision (``fp``, if given, must then agree). Nothing here runs at import
(except registering a fork handler, see :func:`ensure_taichi`).

Built by Gymnasium's ``AsyncVectorEnv`` (``gym.make_vec(..., vectorization_mode="async")``)
as its "dummy" env in the main process, the env gives its spaces and metadata without
starting Taichi or compiling (the simulator is built on first use), so that the worker
processes, forked or spawned, each start their own Taichi. A Taichi started before a
fork cannot be used in the forked process (its compiler threads are gone: it hangs), so
that case is refused with an error saying what to use instead.
"""

from __future__ import annotations

import multiprocessing
import os
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import gymnasium as gym
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from ..config.scene import SCENES_DIR
from ..config.vehicle import CAR_ONLY, load_vehicle, resolve_vehicle_path
from ..errors import suggest
from .tasks import FLIP_COS, get_task

ACTION_LOW = np.array([-1.0, 0.0, -1.0], dtype=np.float32)     # throttle, brake, steer
ACTION_HIGH = np.array([1.0, 1.0, 1.0], dtype=np.float32)
OBS_LIMIT = 1000.0        # observations are clipped to [-OBS_LIMIT, OBS_LIMIT]
# ground height samples: x forward, y left of the vehicle's heading, metres
DEFAULT_HEIGHT_GRID = tuple((x, y) for x in (-3.0, -1.5, 0.0, 1.5, 3.0) for y in (-1.5, 0.0, 1.5))


def base_features(n_wheels: int) -> tuple:
    """The observation's first features and their sizes, for a vehicle of ``n_wheels`` wheels."""
    return (("velocity_body", 3), ("angular_velocity_body", 3), ("gravity_body", 3), ("wheel_spin", n_wheels),
            ("wheel_contact", n_wheels), ("steer_angle", 1))


#: the paper's car's
BASE_FEATURES = base_features(4)


def vehicle_wheels(vehicle) -> tuple:
    """(the vehicle file's absolute path or None, its wheel count) of the ``vehicle`` option: a
    bundled vehicle's name or a path (relative to the working folder); None: the paper's car."""
    if vehicle is None:
        return None, 4
    path = resolve_vehicle_path(str(vehicle), Path.cwd(), SCENES_DIR, "vehicle")
    return str(path), load_vehicle(path).n_wheels


def taichi_ready() -> bool:
    """True when Taichi has been initialised (``ti.init``) in this process (or in the
    process this one was forked from)."""
    import taichi as ti

    return ti.lang.impl.get_runtime().prog is not None


def _taichi_started() -> bool:
    """:func:`taichi_ready` without importing Taichi (False when it is not imported)."""
    return "taichi" in sys.modules and taichi_ready()


_FORKED_WITH_TAICHI = False      # this process was forked from one that had started Taichi


def _after_fork_in_child() -> None:
    global _FORKED_WITH_TAICHI
    try:
        _FORKED_WITH_TAICHI = _FORKED_WITH_TAICHI or _taichi_started()
    except Exception:             # never let a fork handler fail
        _FORKED_WITH_TAICHI = True


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)

FORK_ADVICE = ("use the batched env instead, gym.make_vec(id, num_envs=B) (VehicleVectorEnv, "
               "vectorization_mode='vector_entry_point': all vehicles in one Simulator, much faster), "
               "or give AsyncVectorEnv a fresh interpreter per worker: gym.make_vec(id, num_envs=B, "
               "vectorization_mode='async', vector_kwargs={'context': 'spawn'}) (or 'forkserver')")


def _async_dummy_start_method() -> str | None:
    """The multiprocessing start method of the ``AsyncVectorEnv`` whose ``__init__`` is
    building this env in this process (its "dummy" env, made for the spaces and metadata
    only), or None when no AsyncVectorEnv is (a worker process is not its dummy)."""
    try:
        from gymnasium.vector import AsyncVectorEnv
        import multiprocessing.process as mp_process
        init_code = AsyncVectorEnv.__init__.__code__
        boot_code = mp_process.BaseProcess._bootstrap.__code__
    except (ImportError, AttributeError):
        return None
    f = sys._getframe(1)
    while f is not None:
        if f.f_code is boot_code:          # in a worker, below its process's bootstrap
            return None
        if f.f_code is init_code:
            ctx = f.f_locals.get("context")
            if isinstance(ctx, str):
                return ctx
            return multiprocessing.get_start_method(allow_none=True) or multiprocessing.get_all_start_methods()[0]
        f = f.f_back
    return None


def ensure_taichi(fp: int | None = None, arch: str = "cpu") -> int:
    """Initialise Taichi if it is not yet (``taichi_vehicle.init(arch, fp or 32)``) and
    return the precision it runs at (32 or 64). If it is initialised already, it is taken
    as given; an ``fp`` that disagrees with it is a ValueError (initialising again would
    invalidate every other field and simulator of the process). In a process forked from
    one that had started Taichi it is a RuntimeError (that Taichi hangs in its compiler)."""
    if _FORKED_WITH_TAICHI:
        raise RuntimeError(
            f"taichi_vehicle.envs: this process (pid {os.getpid()}) was forked from one that had "
            "already started Taichi, whose compiler cannot run after a fork (it hangs); start "
            "Taichi only in the child (build no env before forking), or " + FORK_ADVICE)
    import taichi as ti

    import taichi_vehicle as tv

    if fp is not None and int(fp) not in (32, 64):
        raise ValueError(f"fp = {fp!r}: must be 32, 64 or None")
    if not taichi_ready():
        tv.init(arch=arch, fp=int(fp or 32))
    have = 32 if ti.lang.impl.get_runtime().default_fp == ti.f32 else 64
    if fp is not None and int(fp) != have:
        raise ValueError(f"fp = {fp}: Taichi is already initialised with float{have}; "
                         f"pass fp=None (or {have}) to use it as it is")
    return have


def _whole(value) -> int | None:
    """``value`` as an int when it is a whole number (int, NumPy integer, or a float with
    no fraction; not a bool), else None."""
    if isinstance(value, (bool, np.bool_)):
        return None
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)) and np.isfinite(value) and float(value).is_integer():
        return int(value)
    return None


def positive_int(value, name: str) -> int:
    """``value`` as an int >= 1, or a ValueError naming ``name``."""
    n = _whole(value)
    if n is None or n < 1:
        raise ValueError(f"{name} = {value!r}: expected a positive whole number (>= 1)")
    return n


def check_seed(seed, n: int | None):
    """A seed as given to ``reset``: None, a non-negative integer (NumPy integers included)
    or, when ``n`` is given, a list of ``n`` of them; returned as Python ints."""
    what = "a non-negative integer or None" + (f", or a list of {n} such integers (one per vehicle)" if n else "")

    def one(s, where):
        v = None if isinstance(s, (float, np.floating)) else _whole(s)
        if v is None or v < 0:
            raise ValueError(f"{where} = {s!r}: expected {what}")
        return v

    if seed is None:
        return None
    if n is not None and isinstance(seed, (list, tuple, np.ndarray)):
        if (isinstance(seed, np.ndarray) and seed.ndim != 1) or len(seed) != n:
            raise ValueError(f"seed: a list of seeds must have num_envs = {n} entries, got "
                             f"{seed.shape if isinstance(seed, np.ndarray) else len(seed)}")
        return [one(s, f"seed[{i}]") for i, s in enumerate(seed)]
    return one(seed, "seed")


def check_actions(actions, shape: tuple, what: str = "actions") -> np.ndarray:
    """``actions`` as a float64 array of ``shape``: anything but real numbers (strings,
    bools, complex numbers, objects), a wrong shape or a non-finite value is a ValueError."""
    try:
        a = np.asarray(actions)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{what}: not an array of numbers ({exc})") from None
    if a.dtype.kind not in "iuf":
        kind = {"b": "bools", "c": "complex numbers", "U": "strings", "S": "bytes", "O": "objects"}.get(
            a.dtype.kind, f"dtype {a.dtype}")
        raise ValueError(f"{what}: expected real numbers (throttle, brake, steer), got {kind} "
                         f"(dtype {a.dtype})")
    if a.shape != shape:
        raise ValueError(f"{what}: expected shape {shape} (throttle, brake, steer"
                         f"{' per vehicle' if len(shape) == 2 else ''}), got {a.shape}")
    return a.astype(np.float64)


def _as_mode(mode) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    for m in AutoresetMode:
        if str(mode).lower() in (m.value.lower(), m.name.lower()):
            return m
    raise ValueError(f"autoreset_mode = {mode!r}: must be one of {[m.name for m in AutoresetMode]}")


class VehicleVectorEnv(VectorEnv):
    """``num_envs`` vehicles of one task in one Simulator batch (Gymnasium 1.x vector env).

    Args:
        num_envs: vehicles in the batch (B).
        task: a task name (``taichi_vehicle.envs.TASKS``: CrossCrest, Climb, HoldSpeed,
            Park) or a :class:`~taichi_vehicle.envs.tasks.Task`.
        render_mode: None or ``"rgb_array"`` (:meth:`render` returns one (H, W, 3) uint8
            top-down image of the batch).
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or
            ``DISABLED`` (or their names).
        max_episode_steps: control steps after which an episode is truncated (default:
            the task's).
        dt: physics time step, s (default: the recommended one for the tasks' lightly damped
            vehicle, ``taichi_vehicle.config.integrators.RECOMMENDED["undamped"]``; docs/ACCURACY.md).
        substeps: physics steps per control step, all in one launch (default: 50 Hz control,
            0.02 s / dt).
        integrator: ``run.integrator`` (default: the recommended one, as for dt).
        fp: 32, 64 or None (see :func:`ensure_taichi`; default float32 when this env
            initialises Taichi).
        height_grid: (n, 2) offsets (x forward, y left, m) of the ground-height samples.
        vehicle_ids: the random stream id of each row (default ``range(num_envs)``):
            row j's episodes are drawn from ``np.random.default_rng([seed, vehicle_ids[j]])``,
            so vehicle i of any batch is the same as a one-vehicle env with
            ``vehicle_ids=[i]`` and the same seed.
        scene_overrides: extra dotted scene overrides (e.g. ``{"ground.friction": 0.7}``).
        vehicle: a vehicle file (a bundled vehicle's name, e.g. ``"trike"``, or a path;
            docs/VEHICLES.md) instead of the paper's car: the observation has its wheel count's
            spins and contacts, the task's car layout keys are dropped, its other settings kept.
        lanes: SIMD lanes of the Simulator (default: its own choice).
        render_size: (width, height) of rendered frames, pixels.
        render_vehicles: how many vehicles (the first rows) :meth:`render` draws.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 50,
                "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, num_envs: int = 1, task="CrossCrest", render_mode: str | None = None,
                 autoreset_mode=AutoresetMode.NEXT_STEP, max_episode_steps: int | None = None,
                 dt: float | None = None, substeps: int | None = None, fp: int | None = None, height_grid=None,
                 vehicle_ids=None, scene_overrides: dict | None = None, lanes: int | None = None,
                 render_size=(480, 480), render_vehicles: int = 16, integrator: str | None = None,
                 vehicle=None):
        from taichi_vehicle.config.integrators import RECOMMENDED

        rec = RECOMMENDED["undamped"]
        dt = rec["dt"] if dt is None else dt
        substeps = max(1, int(round(0.02 / dt))) if substeps is None else substeps
        self.integrator = rec["integrator"] if integrator is None else integrator

        self.task = get_task(task)
        self.vehicle, self.n_wheels = vehicle_wheels(vehicle)
        self.num_envs = positive_int(num_envs, "num_envs")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r}: must be None or 'rgb_array'")
        self.render_mode = render_mode
        self.autoreset_mode = _as_mode(autoreset_mode)
        self.max_episode_steps = (self.task.max_episode_steps if max_episode_steps is None
                                  else positive_int(max_episode_steps, "max_episode_steps"))
        self.substeps = positive_int(substeps, "substeps")
        self.dt = float(dt)
        self.control_dt = self.dt * self.substeps
        self.metadata = {**type(self).metadata, "autoreset_mode": self.autoreset_mode,
                         "render_fps": int(round(1.0 / self.control_dt))}
        B = self.num_envs
        self.vehicle_ids = np.arange(B) if vehicle_ids is None else np.asarray(vehicle_ids, dtype=np.int64)
        if self.vehicle_ids.shape != (B,) or (self.vehicle_ids < 0).any():
            raise ValueError(f"vehicle_ids: expected {B} non-negative integers")
        self.height_grid = _height_grid(DEFAULT_HEIGHT_GRID if height_grid is None else height_grid)
        if (not isinstance(render_size, (tuple, list, np.ndarray)) or len(render_size) != 2
                or any(_whole(v) is None or _whole(v) < 1 for v in render_size)):
            raise ValueError(f"render_size = {render_size!r}: expected (width, height), two positive "
                             f"whole numbers of pixels")
        self.render_size = tuple(_whole(v) for v in render_size)
        self.render_vehicles = int(render_vehicles)

        # -- spaces ---------------------------------------------------------------------
        features = base_features(self.n_wheels)
        n_obs = sum(n for _, n in features) + self.task.n_features + len(self.height_grid)
        self.obs_names = ([f"{k}[{i}]" if n > 1 else k for k, n in features for i in range(n)]
                          + list(self.task.feature_names)
                          + [f"height[{x:g},{y:g}]" for x, y in self.height_grid])
        self.single_observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (n_obs,), np.float32)
        self.single_action_space = spaces.Box(ACTION_LOW, ACTION_HIGH, (3,), np.float32)
        self.observation_space = spaces.Box(-OBS_LIMIT, OBS_LIMIT, (B, n_obs), np.float32)
        self.action_space = spaces.Box(np.tile(ACTION_LOW, (B, 1)), np.tile(ACTION_HIGH, (B, 1)),
                                       (B, 3), np.float32)

        # -- per-vehicle bookkeeping -------------------------------------------------------
        self._rngs: list[np.random.Generator] | None = None
        self._ground_fixed: dict[str, np.ndarray] = {}      # options: ground params per vehicle
        self._ts = {name: np.zeros(B) for name in ("prev", *self._value_names())}
        self._elapsed = np.zeros(B, dtype=np.int64)
        self._autoreset = np.zeros(B, dtype=bool)
        self._done = np.zeros(B, dtype=bool)
        self._episode = {k: np.zeros(B) for k in ("x", "y", "yaw")}
        self._raw: dict | None = None
        self._renderer = None
        self.closed = False

        # -- the simulator (Taichi) ------------------------------------------------------
        self._build_args = {"fp": fp, "scene_overrides": scene_overrides, "lanes": lanes}
        self._built = False
        method = _async_dummy_start_method()
        if method is None:
            self._build()
        elif method == "fork" and _taichi_started():
            raise RuntimeError(
                "gymnasium's AsyncVectorEnv with the 'fork' start method (vectorization_mode='async') "
                "cannot run these envs in this process: Taichi is already started here, and a forked "
                "worker would hang in its compiler; " + FORK_ADVICE)
        # else: AsyncVectorEnv's dummy env, made for the spaces and metadata: no Taichi in this
        # process, so that its workers start their own (built on first use, see __getattr__)

    _LAZY = ("sim", "scene", "ground_keys", "fp", "_heights", "_param_specs")

    def __getattr__(self, name):
        # the simulator of an env made without it (AsyncVectorEnv's dummy) is built on first use
        if name in VehicleVectorEnv._LAZY and self.__dict__.get("_built") is False:
            self._build()
            return getattr(self, name)
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def _build(self) -> None:
        """Start Taichi if need be, load the scene and compile the Simulator."""
        import taichi_vehicle as tv
        from taichi_vehicle.config.schema import Key

        args = self._build_args
        self.fp = ensure_taichi(args["fp"])
        task = self.task.scene_overrides()
        if self.vehicle is not None:        # the file places the wheels and gives their roles
            task = {k: v for k, v in task.items() if k not in {f"vehicle.{c}" for c in CAR_ONLY}}
            task["vehicle.file"] = self.vehicle
        overrides = {**task, "run.dt": self.dt, "run.integrator": self.integrator,
                     "run.precision": f"f{self.fp}", **(args["scene_overrides"] or {})}
        self.scene = tv.load_scene(self.task.scene, overrides)
        if self.scene.n_wheels != self.n_wheels:
            raise ValueError(f"scene_overrides: vehicle.file = {self.scene['vehicle.file']} has "
                             f"{self.scene.n_wheels} wheels; give the vehicle as VehicleVectorEnv(vehicle=...) "
                             f"so that the observation is sized for it")
        self.ground_keys = [f"ground.params.{p}" for p in self.scene.ground_expr.param_names]
        # what options may set: any finite number (as a scene file), within the task's limits
        self._param_specs = {}
        for k in self.ground_keys:
            lo, hi = self.task.ground_limits.get(k[len("ground.params."):], (None, None))
            self._param_specs[k] = Key("float", 0.0, lo=lo, hi=hi)
        self.sim = tv.Simulator(self.scene, n_vehicles=self.num_envs, lanes=args["lanes"])
        self.sim.compile()
        from taichi_vehicle.sim.height_sampler import HeightSampler
        # (a heightmap ground: the NumPy sampler, which reads the batch's terrains)
        self._heights = None if self.scene.ground_expr.uses_heightmap else HeightSampler(self.scene, self.fp)
        self._built = True

    # ------------------------------------------------------------------ helpers
    def _value_names(self):
        return tuple(self.task.values)

    def _sim_observe(self) -> dict:
        return self.sim.observe()        # the state in one launch (State.to_numpy)

    def _observe_raw(self) -> dict:
        """The simulator's observation dict plus ``heights`` (B, n) of the grid."""
        from taichi_vehicle.sim.observe import ground_heights

        raw = self._sim_observe()
        p, R = raw["position"], raw["R"]
        if self._heights is None:
            raw["heights"] = ground_heights(self.sim, self.height_grid, position=p, R=R)
            return raw
        h = self._heights(p, R, self.sim.batch.ground_params, self.height_grid).astype(np.float64)
        # where the kernel's Newton iteration did not converge (in float32), NumPy's float64
        bad = np.isnan(h).any(axis=1) & np.isfinite(p).all(axis=1) & np.isfinite(R).all(axis=(1, 2))
        if bad.any():
            h[bad] = ground_heights(self.sim, self.height_grid, position=p, R=R)[bad]
        raw["heights"] = h
        return raw

    def _obs(self, raw: dict) -> np.ndarray:
        """(B, D) float32 observations (layout: ``obs_names``); NaN -> 0, clipped to
        +-OBS_LIMIT."""
        R = raw["R"]
        parts = (raw["velocity_body"], raw["angular_velocity_body"], -R[:, 2, :], raw["wheel_spin"],
                 raw["wheel_contact"], raw["steer_angle"][:, None],
                 self.task.features(self._ts, raw),
                 raw["heights"] - raw["position"][:, 2:3])
        obs = np.empty(self.observation_space.shape, dtype=np.float32)
        c = 0
        for p in parts:
            obs[:, c:c + p.shape[1]] = p
            c += p.shape[1]
        with np.errstate(invalid="ignore"):
            np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_LIMIT, neginf=-OBS_LIMIT)
            np.clip(obs, -OBS_LIMIT, OBS_LIMIT, out=obs)
        return obs

    def _check_actions(self, actions) -> np.ndarray:
        """(B, 3) float64 actions: not real numbers, a wrong shape or a non-finite value is a
        ValueError, values out of the action space are clipped."""
        a = check_actions(actions, (self.num_envs, 3))
        bad = ~np.isfinite(a)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"actions: vehicle {i} has a non-finite {('throttle', 'brake', 'steer')[j]} "
                             f"({a[i, j]})")
        return np.clip(a, ACTION_LOW, ACTION_HIGH)

    def _seed_streams(self, seed) -> None:
        """``seed``: None, an int, or a list of num_envs ints (as :func:`check_seed` returns)."""
        if seed is None:
            seed = int(np.random.SeedSequence().entropy % (2**63))
        if isinstance(seed, list):
            # one seed per row, combined with the row's stream id
            self._rngs = [np.random.default_rng([s, int(v)]) for s, v in zip(seed, self.vehicle_ids)]
        else:
            self._rngs = [np.random.default_rng([seed, int(v)]) for v in self.vehicle_ids]

    def _check_ground_values(self, key: str, value) -> np.ndarray:
        """(B,) float64 values of ground parameter ``key`` from a number or B numbers: each
        checked as a scene file checks it (a finite number: ``SceneError`` otherwise) and
        against the task's limits (``Task.ground_limits``)."""
        from taichi_vehicle.config.schema import check_value

        spec = self._param_specs[key]
        where = f"options[{key!r}]"
        B = self.num_envs

        def number(v, at):
            if isinstance(v, (np.integer, np.floating)):
                v = v.item()
            return check_value(v, spec, at)        # SceneError: not a number, not finite, out of range

        if not isinstance(value, (list, tuple, np.ndarray)):
            return np.full(B, number(value, where), dtype=np.float64)
        if isinstance(value, np.ndarray) and value.ndim == 0:
            return np.full(B, number(value.item(), where), dtype=np.float64)
        if (value.shape != (B,)) if isinstance(value, np.ndarray) else (len(value) != B):
            shape = f"shape {value.shape}" if isinstance(value, np.ndarray) else f"{len(value)} entries"
            raise ValueError(f"{where}: expected a number or {B} numbers (one per vehicle), got {shape}")
        if isinstance(value, np.ndarray) and value.dtype.kind in "iuf":
            arr = value.astype(np.float64)
            ok = np.isfinite(arr)
            if spec.lo is not None:
                ok &= arr >= spec.lo
            if spec.hi is not None:
                ok &= arr <= spec.hi
            if not ok.all():
                i = int(np.flatnonzero(~ok)[0])
                number(arr[i], f"{where}[{i}]")
            return arr
        return np.array([number(v, f"{where}[{i}]") for i, v in enumerate(value)], dtype=np.float64)

    def _check_options(self, options) -> tuple[np.ndarray | None, dict]:
        """Check ``options`` and change nothing: return the reset mask (None: all) and the
        ground parameters to set (key -> (B,) values, or None: random again)."""
        if options is None:
            return None, {}
        if not isinstance(options, Mapping):
            raise ValueError(f"options = {options!r}: expected a dict (or None), e.g. "
                             f"{{'reset_mask': mask, {self.ground_keys[0] if self.ground_keys else 'ground.params.X'!r}: values}}")

        B = self.num_envs
        mask = None
        updates: dict = {}
        for key, value in options.items():
            if key == "reset_mask":
                try:
                    mask = np.asarray(value)
                except (TypeError, ValueError):
                    mask = None
                if mask is None or mask.shape != (B,) or mask.dtype != np.bool_:
                    raise ValueError(f"options['reset_mask']: expected a bool array of shape ({B},), "
                                     f"one entry per vehicle")
                if not mask.any():
                    raise ValueError("options['reset_mask']: must reset at least one vehicle")
                continue
            if key not in self.ground_keys:
                names = [k[len("ground.params."):] for k in self.ground_keys]
                kind = self.scene["ground.kind"]
                if isinstance(key, str) and key.startswith("ground.params."):
                    hint = (f"unknown key {key} for kind {kind!r}{suggest(key[len('ground.params.'):], names)}; "
                            f"its parameters are {', '.join(names) or 'none'}")
                else:
                    hint = f"unknown key {key!r}{suggest(str(key), ['reset_mask', *self.ground_keys])}"
                raise ValueError(f"options: {hint}. Accepted: 'reset_mask' and the ground parameters "
                                 f"{self.ground_keys} (a number, {B} numbers, or None to draw them at "
                                 f"random again); other scene values are set when the env is built "
                                 f"(scene_overrides=)")
            updates[key] = None if value is None else self._check_ground_values(key, value)
        return mask, updates

    def _reset_rows(self, mask: np.ndarray) -> None:
        """New episodes for the vehicles of ``mask``: draw each one's start, ground and task
        values from its stream, and put them back in the batch (``reset_vehicles``)."""
        rows = np.flatnonzero(mask)
        if rows.size == 0:
            return
        B = self.num_envs
        pos = np.zeros((B, 3))
        yaw = np.zeros(B)
        ground = {k: np.zeros(B) for k in self.ground_keys}
        for j in rows:
            ep = self.task.sample(self._rngs[j])
            for k, arr in self._ground_fixed.items():
                ep[k] = float(arr[j])
            ep = self.task.derive(ep)
            pos[j] = (ep["x"], ep["y"], self.task.z0)
            yaw[j] = ep["yaw"]
            for k in self.ground_keys:
                if k in ep:
                    ground[k][j] = ep[k]
                else:
                    ground[k][j] = self.scene[k]
            for name in self._value_names():
                self._ts[name][j] = ep[name]
            for k in ("x", "y", "yaw"):
                self._episode[k][j] = ep[k]
        self.sim.reset_vehicles(mask, per_vehicle={"initial.position": pos, "initial.yaw": yaw, **ground})
        self._elapsed[rows] = 0
        self._autoreset[rows] = False
        self._done[rows] = False

    # ------------------------------------------------------------------ Gymnasium API
    def _check_open(self, what: str) -> None:
        if self.closed:
            raise gym.error.ClosedEnvironmentError(
                f"{what}: this {type(self).__name__} is closed (close() was called); build a new env")

    def reset(self, *, seed: int | list | None = None, options: dict[str, Any] | None = None):
        """Reset every vehicle (or those of ``options["reset_mask"]``) to a new episode.

        ``seed``: an int (row j draws from ``default_rng([seed, vehicle_ids[j]])``), a list
        of num_envs ints (row j: ``default_rng([seed[j], vehicle_ids[j]])``) or None
        (continue the streams; fresh entropy at the first reset); NumPy integers count as
        ints. ``options``: ground parameters per vehicle, e.g.
        ``{"ground.params.A": array_B}`` (kept for every later episode, autoresets included,
        until set again; None: random again), each a finite number within the task's
        ``ground_limits``, and ``reset_mask`` (B,) bool. Everything is checked before
        anything changes: a refused reset leaves the env as it was. Returns
        ``(obs (B, D) float32, infos)``."""
        self._check_open("reset()")
        seed = check_seed(seed, self.num_envs)
        mask, updates = self._check_options(options)
        super().reset(seed=None if isinstance(seed, list) else seed)
        for key, arr in updates.items():
            if arr is None:
                self._ground_fixed.pop(key, None)
            else:
                self._ground_fixed[key] = arr
        if seed is not None or self._rngs is None:
            self._seed_streams(seed)
        if mask is None:
            mask = np.ones(self.num_envs, dtype=bool)
        self._reset_rows(mask)
        raw = self._observe_raw()
        self.task.begin(self._ts, mask, raw)
        self._raw = raw
        return self._obs(raw), {}

    def step(self, actions):
        """One control step of every vehicle: ``substeps`` physics steps in one launch.

        Returns ``(obs (B, D) float32, rewards (B,) float64, terminations (B,) bool,
        truncations (B,) bool, infos)``; infos has ``success`` and ``failure`` (B,) bool
        (with their ``_success``/``_failure`` masks) and, in SAME_STEP mode, ``final_obs``
        (an object array: the last observation of the vehicles that ended, None
        elsewhere) and ``final_info``, with their masks.

        In DISABLED autoreset mode a vehicle whose episode ended must be reset
        (``reset(options={"reset_mask": mask})``) before the next step: stepping it is a
        ``gymnasium.error.ResetNeeded`` naming the vehicles, and nothing is stepped (as
        Gymnasium's own vector envs, which assume the user resets them)."""
        self._check_open("step()")
        if self._rngs is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        a = self._check_actions(actions)
        if self.autoreset_mode == AutoresetMode.DISABLED and self._done.any():
            ended = np.flatnonzero(self._done).tolist()
            raise gym.error.ResetNeeded(
                f"step(): the episodes of sub-environments {ended} ended (terminated or truncated) and "
                f"autoreset_mode is DISABLED: reset them first, e.g. reset(options={{'reset_mask': mask}}) "
                f"with mask true at {ended}")
        B = self.num_envs
        mode = self.autoreset_mode
        pending = self._autoreset.copy() if mode == AutoresetMode.NEXT_STEP else np.zeros(B, dtype=bool)
        cmd = a.copy()
        cmd[pending] = 0.0                    # NEXT_STEP: the action of a resetting vehicle is ignored
        sim = self.sim
        sim.control.set(throttle=cmd[:, 0], brake=cmd[:, 1], steer=cmd[:, 2])
        sim.step(self.substeps)
        if pending.any():
            self._reset_rows(pending)
        raw = self._observe_raw()
        reward, success, failure = self.task.evaluate(self._ts, raw, a)
        failure = failure | (raw["status"] != 0) | ~(raw["R"][:, 2, 2] > FLIP_COS)
        success = success & ~failure
        reward = reward + self.task.success_bonus * success - self.task.failure_penalty * failure
        reward = np.nan_to_num(reward, nan=-self.task.failure_penalty).astype(np.float64)
        terminated = success | failure
        self._elapsed += 1
        truncated = ~terminated & (self._elapsed >= self.max_episode_steps)
        if pending.any():
            self.task.begin(self._ts, pending, raw)
            self._elapsed[pending] = 0
            reward[pending] = 0.0
            terminated[pending] = False
            truncated[pending] = False
            success[pending] = False
            failure[pending] = False
        infos = {"success": success, "_success": np.ones(B, dtype=bool),
                 "failure": failure, "_failure": np.ones(B, dtype=bool)}
        done = terminated | truncated
        obs = self._obs(raw)
        if mode == AutoresetMode.NEXT_STEP:
            self._autoreset = done
        elif mode == AutoresetMode.SAME_STEP and done.any():
            final = np.full(B, None, dtype=object)
            for j in np.flatnonzero(done):
                final[j] = obs[j].copy()
            infos["final_obs"], infos["_final_obs"] = final, done.copy()
            infos["final_info"] = {"success": success.copy(), "_success": done.copy(),
                                   "failure": failure.copy(), "_failure": done.copy()}
            infos["_final_info"] = done.copy()
            self._reset_rows(done)
            raw = self._observe_raw()
            self.task.begin(self._ts, done, raw)
            obs = self._obs(raw)
        elif mode == AutoresetMode.DISABLED:
            self._done |= done
        self._raw = raw
        return obs, reward, terminated, truncated, infos

    def render(self):
        """An (H, W, 3) uint8 top-down image of the batch (``render_mode="rgb_array"``):
        the ground of vehicle 0 shaded by height, the first ``render_vehicles`` vehicles
        (body, wheels: dark in contact, light in the air) and their targets. None when
        ``render_mode`` is None."""
        self._check_open("render()")
        if self.render_mode is None:
            gym.logger.warn("render() called with render_mode=None; pass render_mode='rgb_array'")
            return None
        if self._raw is None:
            raise gym.error.ResetNeeded("call reset() before render()")
        if self._renderer is None:
            from .render import TopDownRenderer
            self._renderer = TopDownRenderer(self.render_size)
        return self._renderer.render(self)

    def close_extras(self, **kwargs):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ------------------------------------------------------------------ extras
    @property
    def episode_steps(self) -> np.ndarray:
        """(B,) control steps of each vehicle's current episode."""
        return self._elapsed.copy()

    def task_state(self) -> dict:
        """Copies of the task's per-vehicle values (targets, goals) and each episode's
        start (x, y, yaw in degrees)."""
        return {**{k: v.copy() for k, v in self._ts.items() if k != "prev"},
                **{f"start_{k}": v.copy() for k, v in self._episode.items()}}

    def ground_params(self) -> dict:
        """The ground parameters of each vehicle's current episode, (B,) per key."""
        gp = self.sim.batch.ground_params
        return {k: gp[:, i].copy() for i, k in enumerate(self.ground_keys)}

    def __repr__(self) -> str:
        return f"VehicleVectorEnv({self.task.name}, num_envs={self.num_envs})"


def _height_grid(value) -> np.ndarray:
    """``height_grid`` as an (n, 2) float array of finite offsets [x forward, y left] (one
    pair [x, y] is one sample; [] none); a ValueError naming the key and the shape expected
    otherwise (a reshape would silently pair up the numbers of any other shape)."""
    expect = ("height_grid must be (n, 2) offsets [[x, y], ...] of the ground-height samples, "
              "m (x forward, y left of the heading), e.g. [[0.0, 0.0], [1.5, 0.0]]")
    try:
        grid = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{expect}; got {value!r}, not a table of numbers") from None
    if grid.size == 0:
        return np.zeros((0, 2))
    if grid.shape == (2,):
        grid = grid[None, :]
    if grid.ndim != 2 or grid.shape[1] != 2:
        raise ValueError(f"{expect}; got shape {grid.shape} ({value!r})")
    if not np.isfinite(grid).all():
        raise ValueError(f"{expect}; got non-finite offsets ({value!r})")
    return grid
