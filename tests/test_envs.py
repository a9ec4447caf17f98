"""Gymnasium environments (taichi_vehicle.envs): the env checker, autoreset in both modes,
determinism (same seed; a vehicle of a batch against the same vehicle alone), bad
actions, options, every registered task through gymnasium.make / make_vec, rendering.

Every env builds (compiles) its own Simulator, ~3-8 s each on the 2-core development
machine, so the envs are few and shared; physics is float32 as in the envs' default.
"""

import subprocess
import sys
import warnings

import numpy as np
import pytest

import gymnasium as gym
from gymnasium.vector import AutoresetMode

import taichi_vehicle as tv
from taichi_vehicle.envs import ENV_IDS, TASKS, VehicleEnv, VehicleVectorEnv

CREST = ENV_IDS["CrossCrest"]


@pytest.fixture(scope="module")
def f32():
    """Taichi on the CPU with float32 (the envs' default precision)."""
    tv.init(arch="cpu", fp=32)
    yield


@pytest.fixture(scope="module")
def next_env(f32):
    """2 vehicles, NEXT_STEP autoreset, episodes truncated after 3 control steps."""
    env = gym.make_vec(CREST, num_envs=2, max_episode_steps=3)
    yield env
    env.close()


@pytest.fixture(scope="module")
def same_env(f32):
    env = gym.make_vec(CREST, num_envs=2, max_episode_steps=3, autoreset_mode=AutoresetMode.SAME_STEP)
    yield env
    env.close()


def actions(B, n, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.uniform([-1, 0, -1], [1, 1, 1], (B, 3)).astype(np.float32) for _ in range(n)]


def rollout(env, seed, acts, options=None):
    obs, _ = env.reset(seed=seed, options=options)
    out = [(obs, None, None, None)]
    for a in acts:
        o, r, te, tr, _ = env.step(a)
        out.append((o, r, te, tr))
    return out


# ------------------------------------------------------------------ registration, init
def test_registration_imports_no_taichi_and_env_initialises_it_lazily():
    code = (
        "import sys, gymnasium as gym, taichi_vehicle.envs as E\n"
        "assert 'taichi' not in sys.modules, 'registration imported taichi'\n"
        "assert all(i in gym.registry for i in E.ENV_IDS.values())\n"
        "env = gym.make(E.ENV_IDS['CrossCrest'])\n"
        "import taichi as ti\n"
        "assert ti.lang.impl.get_runtime().default_fp == ti.f32\n"
        "o, _ = env.reset(seed=0)\n"
        "assert o.dtype.name == 'float32' and o.shape == env.observation_space.shape\n"
        "print('ok')\n")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=240)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-2000:]


def test_fp_disagreeing_with_initialised_taichi_is_refused(f32):
    with pytest.raises(ValueError, match="already initialised with float32"):
        VehicleVectorEnv(num_envs=1, task="Park", fp=64)


# ------------------------------------------------------------------ env checker
def test_single_env_passes_env_checker(f32):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(CREST, render_mode="rgb_array")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    msgs = [f"{w.category.__name__}: {w.message}" for w in caught
            if not (issubclass(w.category, DeprecationWarning) and "taichi" in (w.filename or ""))]
    assert msgs == [], msgs
    frame = env.unwrapped.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    env.close()


# ------------------------------------------------------------------ autoreset
def test_next_step_autoreset(next_env):
    env = next_env
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    acts = actions(2, 5)
    obs0, _ = env.reset(seed=11)
    for k in range(3):
        obs, r, te, tr, _ = env.step(acts[k])
        assert not te.any()
        assert tr.all() == (k == 2)
    last = obs
    targets_before = env.unwrapped.task_state()["target_x"]
    # the step after the end: the reset observation, reward 0, not done, the action ignored
    obs_a, r, te, tr, _ = env.step(acts[3])
    assert (r == 0).all() and not te.any() and not tr.any()
    assert not np.array_equal(obs_a, last)
    assert (env.unwrapped.episode_steps == 0).all()
    assert not np.array_equal(env.unwrapped.task_state()["target_x"], targets_before)   # a new episode
    # a fresh episode starts at rest: no velocity, no steering
    assert np.abs(obs_a[:, 0:6]).max() == 0.0 and (obs_a[:, 17] == 0).all()
    # ... whatever the action given at that step
    env.reset(seed=11)
    for k in range(3):
        env.step(acts[k])
    obs_b, *_ = env.step(np.array([[1.0, 0.0, 1.0], [-1.0, 1.0, -1.0]], dtype=np.float32))
    assert np.array_equal(obs_a, obs_b)
    # and the next step counts again
    _o, r, te, tr, _ = env.step(acts[4])
    assert (env.unwrapped.episode_steps == 1).all() and not tr.any()


def test_same_step_autoreset_agrees_with_next_step(next_env, same_env):
    acts = actions(2, 4, seed=3)
    nxt = rollout(next_env, 21, acts)        # steps 1-3, step 3 truncates, step 4 is the reset
    obs, _ = same_env.reset(seed=21)
    assert same_env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    assert np.array_equal(obs, nxt[0][0])
    for k in range(3):
        obs, r, te, tr, info = same_env.step(acts[k])
        assert np.array_equal(r, nxt[k + 1][1])
        if k < 2:
            assert np.array_equal(obs, nxt[k + 1][0]) and "final_obs" not in info
    # the last step: final_obs holds the last observation, the returned one is the reset one
    assert tr.all() and info["_final_obs"].all() and info["_final_info"].all()
    for j in range(2):
        assert np.array_equal(info["final_obs"][j], nxt[3][0][j])
    assert np.array_equal(obs, nxt[4][0])
    assert set(info["final_info"]) >= {"success", "_success", "failure", "_failure"}


# ------------------------------------------------------------------ determinism
def test_same_seed_same_rollout(next_env):
    acts = actions(2, 6, seed=5)
    a, b = rollout(next_env, 99, acts), rollout(next_env, 99, acts)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            assert (u is None and v is None) or np.array_equal(u, v)
    c = rollout(next_env, 100, acts)
    assert not np.array_equal(a[0][0], c[0][0])


def test_vehicle_of_a_batch_equals_the_vehicle_alone(f32):
    """Row 2 of a batch of 4 (two SIMD lanes) and a one-vehicle env on stream 2 (one lane)
    give the same rollout bit for bit, through an autoreset."""
    kw = dict(task="CrossCrest", max_episode_steps=4)
    batch = VehicleVectorEnv(num_envs=4, **kw)
    alone = VehicleVectorEnv(num_envs=1, vehicle_ids=[2], **kw)
    assert batch.sim.lanes.L != alone.sim.lanes.L or batch.sim.lanes.L == 1
    acts = actions(4, 9, seed=8)
    rb = rollout(batch, 1234, acts)
    ra = rollout(alone, 1234, [a[2:3] for a in acts])
    for (ob, rwb, teb, trb), (oa, rwa, tea, tra) in zip(rb, ra):
        assert np.array_equal(ob[2], oa[0])
        if rwb is not None:
            assert rwb[2] == rwa[0] and teb[2] == tea[0] and trb[2] == tra[0]
    assert ra[4][3][0]                              # the episode was truncated on the way
    for k in ("target_x", "target_y", "start_x", "start_yaw"):
        assert batch.task_state()[k][2] == alone.task_state()[k][0]
    batch.close()
    alone.close()


def test_envs_of_one_kind_share_the_compiled_simulator_and_keep_their_rollouts(f32):
    """A training and an evaluation env (other sizes) share one compiled kernel
    (sim/pool.py); stepped in turn, each gives the rollout it gives alone."""
    kw = dict(task="CrossCrest", max_episode_steps=4)
    train, evaluation = VehicleVectorEnv(num_envs=3, **kw), VehicleVectorEnv(num_envs=2, **kw)
    assert train.sim.kernel is evaluation.sim.kernel
    acts = actions(3, 6, seed=3)
    got = [train.reset(seed=5)[0]]
    evaluation.reset(seed=9)
    for a in acts:
        got.append(train.step(a)[0])
        evaluation.step(a[:2])
    train.close()
    alone = VehicleVectorEnv(num_envs=3, **kw)
    ref = [alone.reset(seed=5)[0]] + [alone.step(a)[0] for a in acts]
    for x, y in zip(got, ref):
        assert np.array_equal(x, y)
    evaluation.close()
    alone.close()


@pytest.mark.parametrize("vehicle, W", [("trike", 3), ("truck6", 6), ("car_trailer", 6)])
def test_other_vehicles_drive_the_tasks_with_observations_of_their_wheels(f32, vehicle, W):
    from gymnasium.utils.env_checker import check_env
    car = VehicleVectorEnv(num_envs=2, task="HoldSpeed")
    env = VehicleVectorEnv(num_envs=2, task="HoldSpeed", vehicle=vehicle, render_mode="rgb_array")
    assert env.sim.n_wheels == W and env.single_observation_space.shape[0] == \
        car.single_observation_space.shape[0] + 2 * (W - 4)
    assert f"wheel_spin[{W - 1}]" in env.obs_names and f"wheel_contact[{W - 1}]" in env.obs_names
    obs, _ = env.reset(seed=1)
    for _ in range(5):
        obs, rew, *_ = env.step(np.tile([[0.5, 0.0, 0.2]], (2, 1)).astype(np.float32))
    assert np.isfinite(obs).all() and np.isfinite(rew).all()
    assert env.render().shape == (480, 480, 3)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(VehicleEnv(task="HoldSpeed", vehicle=vehicle), skip_render_check=True)
    msgs = [f"{w.category.__name__}: {w.message}" for w in caught
            if not (issubclass(w.category, DeprecationWarning) and "taichi" in (w.filename or ""))]
    assert msgs == [], msgs
    env.close()
    car.close()


def test_an_env_refuses_a_vehicle_its_observation_is_not_sized_for(f32):
    with pytest.raises(ValueError, match="describes the paper's car|VehicleVectorEnv\\(vehicle=...\\)"):
        env = VehicleVectorEnv(num_envs=1, task="CrossCrest", scene_overrides={"vehicle.file": "trike"})
        env.reset(seed=0)


# ------------------------------------------------------------------ actions, options
def test_bad_actions_raise_and_out_of_range_is_clipped(next_env):
    env = next_env
    env.reset(seed=1)
    for bad in (np.zeros((2, 2)), np.zeros(3), np.zeros((3, 3)), [[0, 0]] * 2):
        with pytest.raises(ValueError, match="shape"):
            env.step(bad)
    nan = np.zeros((2, 3))
    nan[1, 2] = np.nan
    with pytest.raises(ValueError, match="vehicle 1 has a non-finite steer"):
        env.step(nan)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.full((2, 3), np.inf))
    with pytest.raises(ValueError):
        env.step([["a", "b", "c"]] * 2)
    # nothing was stepped by the refused actions; out of range clips to the box
    o1, r1, *_ = env.step(np.array([[5.0, -3.0, 9.0], [-2.0, 4.0, -7.0]]))
    env.reset(seed=1)
    o2, r2, *_ = env.step(np.array([[1.0, 0.0, 1.0], [-1.0, 1.0, -1.0]]))
    assert np.array_equal(o1, o2) and np.array_equal(r1, r2)
    assert np.isfinite(o1).all()


def test_single_env_action_checks(f32):
    env = VehicleEnv(task="CrossCrest")
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(3,\)"):
        env.step(np.zeros((1, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([0.0, np.nan, 0.0]))
    o, r, te, tr, info = env.step(np.array([2.0, 0.0, 0.0]))
    assert o.shape == env.observation_space.shape and isinstance(r, float) and "success" in info
    env.close()


def test_options_set_ground_params_per_vehicle(same_env):
    env = same_env.unwrapped
    A = np.array([0.15, 0.45])
    env.reset(seed=4, options={"ground.params.A": A})
    assert np.array_equal(env.ground_params()["ground.params.A"], A)
    h0 = env.task_state()["start_x"].copy()
    # kept for the next episodes (autoresets) until set again ...
    for _ in range(3):
        *_, info = env.step(np.zeros((2, 3)))
    assert info["_final_obs"].all()
    assert np.array_equal(env.ground_params()["ground.params.A"], A)
    assert not np.array_equal(env.task_state()["start_x"], h0)
    # ... a number broadcasts, None draws them at random again
    env.reset(options={"ground.params.A": 0.3})
    assert (env.ground_params()["ground.params.A"] == 0.3).all()
    env.reset(options={"ground.params.A": None})
    lo, hi = TASKS["CrossCrest"].ground_ranges["A"]
    got = env.ground_params()["ground.params.A"]
    assert ((got >= lo) & (got <= hi)).all() and not (got == 0.3).all()
    # a partial reset leaves the other vehicle alone
    before = env.ground_params()["ground.params.A"].copy()
    env.reset(options={"reset_mask": np.array([False, True]), "ground.params.A": np.array([0.2, 0.25])})
    after = env.ground_params()["ground.params.A"]
    assert after[0] == before[0] and after[1] == 0.25
    env.reset(options={"ground.params.A": None})
    for bad in ({"ground.params.Q": 1.0}, {"ground.params.A": [0.1, np.nan]}, {"ground.params.A": [0.1] * 3},
                {"reset_mask": np.array([False, False])}):
        with pytest.raises(ValueError):
            env.reset(options=bad)


# ------------------------------------------------------------------ every task
@pytest.mark.parametrize("name", ["Climb", "HoldSpeed", "Park"])
def test_every_task_makes_and_steps(f32, name):
    env = gym.make(ENV_IDS[name])
    obs, _ = env.reset(seed=0)
    assert obs in env.observation_space
    for _ in range(3):
        obs, r, te, tr, _ = env.step(env.action_space.sample())
        assert np.isfinite(obs).all() and np.isfinite(r)
    env.close()
    venv = gym.make_vec(ENV_IDS[name], num_envs=2, render_mode="rgb_array")
    assert venv.single_observation_space.shape[0] == 18 + TASKS[name].n_features + 15
    obs, _ = venv.reset(seed=0)
    venv.action_space.seed(0)
    for _ in range(3):
        obs, r, te, tr, info = venv.step(venv.action_space.sample())
        assert obs.shape == (2,) + venv.single_observation_space.shape and obs.dtype == np.float32
        assert np.isfinite(obs).all() and np.isfinite(r).all()
        assert r.shape == te.shape == tr.shape == (2,)
    frame = venv.render()
    assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 0
    venv.close()
