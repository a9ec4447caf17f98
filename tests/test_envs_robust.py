"""Robustness of the Gymnasium environments (issue 17): reset options checked before anything
changes (the scene's rules and the task's limits), constructor arguments, actions, seeds,
DISABLED autoreset, use after close, and AsyncVectorEnv (no hang: it runs, or refuses at
once where a forked worker would hang).

Every env compiles its own Simulator (20-60 s on the 2-core development machine), so there
are three here: a CrossCrest batch of 2 shared by most tests, a Climb batch and a one-vehicle
Park env; the AsyncVectorEnv checks run in subprocesses with a time limit.
"""

import os
import re
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import gymnasium as gym

import taichi_vehicle as tv
from taichi_vehicle.envs import ENV_IDS, TASKS, VehicleEnv, VehicleVectorEnv
from taichi_vehicle.config.schema import SceneError


@pytest.fixture(scope="module")
def f32():
    tv.init(arch="cpu", fp=32)
    yield


@pytest.fixture(scope="module")
def crest(f32):
    """2 vehicles, DISABLED autoreset, episodes truncated after 2 control steps (given as a
    NumPy integer), small frames (given as a list, one entry a whole float)."""
    env = VehicleVectorEnv(num_envs=2, task="CrossCrest", autoreset_mode="DISABLED",
                           max_episode_steps=np.int64(2), render_mode="rgb_array", render_size=[64, 48.0])
    yield env
    env.close()


def run_script(code: str, timeout: float) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter in its own process group; past ``timeout`` the
    whole group (forked workers included) is killed and the test fails: it hung."""
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.communicate()
        pytest.fail(f"hung: no result after {timeout} s")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


# ------------------------------------------------------------------ 1. reset options
def test_task_limits_hold_every_draw():
    for name, task in TASKS.items():
        assert set(task.ground_limits) == set(task.ground_ranges), name
        for p, (lo, hi) in task.ground_ranges.items():
            llo, lhi = task.ground_limits[p]
            assert llo <= lo <= hi <= lhi, (name, p)


@pytest.mark.parametrize("options, match", [
    ({"ground.params.A": 1e6}, r"options\['ground.params.A'\] = 1000000.0: out of range, must be >= 0 and <= 2"),
    ({"ground.params.A": -0.1}, r"ground.params.A.*out of range"),
    ({"ground.params.k": -1.0}, r"options\['ground.params.k'\] = -1.0: out of range, must be >= 0.35"),
    ({"ground.params.k": 0.0}, r"ground.params.k.*out of range"),
    ({"ground.params.A": [0.2, 3.0]}, r"options\['ground.params.A'\]\[1\] = 3.0: out of range"),
    ({"ground.params.A": np.array([0.2, np.inf])}, r"\[1\] = inf: must be finite"),
    ({"ground.params.A": np.nan}, r"ground.params.A.*must be finite"),
    ({"ground.params.A": "x"}, r"options\['ground.params.A'\] = 'x': expected a number, >= 0 and <= 2"),
    ({"ground.params.A": [0.2, "0.3"]}, r"\[1\] = '0.3': expected a number"),
    ({"ground.params.A": True}, r"ground.params.A.*expected a number"),
    ({"ground.params.A": 0.2 + 0j}, r"ground.params.A.*expected a number"),
])
def test_options_values_checked_like_a_scene_within_the_task_limits(crest, options, match):
    with pytest.raises(SceneError, match=match):
        crest.reset(seed=0, options=options)


def test_options_shape_type_and_unknown_keys(crest):
    with pytest.raises(ValueError, match=r"options\['ground.params.A'\]: expected a number or 2 numbers"):
        crest.reset(options={"ground.params.A": [0.1] * 3})
    with pytest.raises(ValueError, match=r"options = \[1, 2\]: expected a dict"):
        crest.reset(options=[1, 2])
    with pytest.raises(ValueError, match=r"options\['reset_mask'\]: expected a bool array of shape \(2,\)"):
        crest.reset(options={"reset_mask": [1, 0]})
    # the same suggestion as the scene parser's for the same mistake
    hint = re.compile(r"\(did you mean '[^']*'\?\)")
    for name in ("Ak", "kk", "a"):
        with pytest.raises(SceneError) as scene_err:
            tv.load_scene("cosine_wave", {f"ground.params.{name}": 0.2})
        with pytest.raises(ValueError, match=f"unknown key ground.params.{name} .*its parameters are A, k") as env_err:
            crest.reset(options={f"ground.params.{name}": 0.2})
        assert hint.findall(str(env_err.value)) == hint.findall(str(scene_err.value)), (env_err.value, scene_err.value)
        if name == "kk":
            assert "(did you mean 'k'?)" in str(env_err.value)
    with pytest.raises(ValueError, match=r"unknown key 'reset_masks' \(did you mean 'reset_mask'\?\)"):
        crest.reset(options={"reset_masks": np.ones(2, bool)})
    with pytest.raises(ValueError, match=r"unknown key 'ground.param.A' \(did you mean 'ground.params.A'\?\)"):
        crest.reset(options={"ground.param.A": 0.2})


def test_refused_reset_changes_nothing(crest):
    env = crest
    obs0, _ = env.reset(seed=5, options={"ground.params.A": [0.2, 0.3]})
    state0 = env.task_state()
    # k = 0 divided by zero and was kept (every later reset failed); a valid A with it is not kept
    # either, nor is the seed applied
    for bad in ({"ground.params.k": 0.0}, {"ground.params.A": 0.45, "ground.params.k": 0.0}):
        with pytest.raises(SceneError, match="ground.params.k"):
            env.reset(seed=7, options=bad)
    assert np.array_equal(env.ground_params()["ground.params.A"], [0.2, 0.3])
    assert np.array_equal(env.task_state()["start_x"], state0["start_x"])
    assert (env.ground_params()["ground.params.k"] == 1.0).all()
    # the env goes on as before: the next reset continues seed 5's streams with A kept
    obs1, _ = env.reset()
    after_refusals = env.task_state()
    env.reset(seed=5, options={"ground.params.A": [0.2, 0.3]})
    env.reset()
    assert np.array_equal(env.task_state()["target_y"], after_refusals["target_y"])
    assert np.array_equal(env.ground_params()["ground.params.A"], [0.2, 0.3])
    assert np.isfinite(obs1).all() and np.abs(obs1).max() < 1000.0
    # a bad seed is refused before the options are stored
    with pytest.raises(ValueError, match="seed"):
        env.reset(seed=-1, options={"ground.params.A": 0.4})
    env.reset()
    assert np.array_equal(env.ground_params()["ground.params.A"], [0.2, 0.3])
    env.reset(options={"ground.params.A": None})


def test_climb_refuses_a_goal_that_does_not_exist_and_closed_env(f32):
    env = VehicleVectorEnv(num_envs=2, task="Climb")
    for a in (-0.05, 0.0, 1e-9):
        with pytest.raises(SceneError, match=r"options\['ground.params.a'\].*out of range, must be >= 0.005"):
            env.reset(seed=0, options={"ground.params.a": a})
    env.reset(seed=0, options={"ground.params.a": np.float32(0.05)})
    ts = env.task_state()
    assert np.allclose(ts["x_goal"], np.sqrt(ts["h_goal"] / np.float64(np.float32(0.05))))
    env.step(np.zeros((2, 3)))
    # 2. after close(): a clear error, not another step
    env.close()
    for call in (lambda: env.step(np.zeros((2, 3))), lambda: env.reset(seed=0)):
        with pytest.raises(gym.error.ClosedEnvironmentError, match="closed"):
            call()


# ------------------------------------------------------------------ 2. arguments, actions, seeds
@pytest.mark.parametrize("kwargs, match", [
    ({"max_episode_steps": 0}, r"max_episode_steps = 0: expected a positive whole number"),
    ({"max_episode_steps": -3}, r"max_episode_steps = -3"),
    ({"max_episode_steps": 2.5}, r"max_episode_steps = 2.5"),
    ({"max_episode_steps": "100"}, r"max_episode_steps = '100'"),
    ({"render_size": (0, 0)}, r"render_size = \(0, 0\): expected \(width, height\), two positive whole numbers"),
    ({"render_size": (480, -1)}, r"render_size"),
    ({"render_size": (480.5, 480)}, r"render_size"),
    ({"render_size": 480}, r"render_size"),
])
def test_constructor_refuses_bad_arguments_before_compiling(f32, kwargs, match):
    with pytest.raises(ValueError, match=match):
        VehicleVectorEnv(num_envs=2, task="Park", render_mode="rgb_array", **kwargs)


def test_accepted_argument_forms_and_render(crest):
    assert crest.max_episode_steps == 2 and crest.render_size == (64, 48)
    crest.reset(seed=0)
    frame = crest.render()
    assert frame.shape == (48, 64, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("bad, match", [
    ([["1", "0", "0"]] * 2, "strings"),
    (np.ones((2, 3), dtype=bool), "bools"),
    ([[True, False, True]] * 2, "bools"),
    (np.ones((2, 3), dtype=complex), "complex"),
    (np.array([[0.5, None, 0.0]] * 2), "objects"),
])
def test_non_number_actions_are_refused(crest, bad, match):
    crest.reset(seed=0)
    with pytest.raises(ValueError, match=f"actions: expected real numbers.*{match}"):
        crest.step(bad)
    assert (crest.episode_steps == 0).all()              # nothing was stepped


def test_numpy_integer_seeds(crest):
    a, _ = crest.reset(seed=3)
    b, _ = crest.reset(seed=np.int64(3))
    assert np.array_equal(a, b)
    a, _ = crest.reset(seed=[3, 4])
    b, _ = crest.reset(seed=[np.int64(3), np.int32(4)])
    c, _ = crest.reset(seed=np.array([3, 4]))
    assert np.array_equal(a, b) and np.array_equal(a, c)
    for bad, match in ((-1, r"seed = -1"), (2.5, r"seed = 2.5"), (True, r"seed = True"), ("3", r"seed = '3'"),
                       ([1], r"num_envs = 2 entries"), ([1, -2], r"seed\[1\] = -2")):
        with pytest.raises(ValueError, match=match):
            crest.reset(seed=bad)


def test_disabled_autoreset_refuses_to_step_finished_episodes(crest):
    env = crest
    zero = np.zeros((2, 3))
    env.reset(seed=1)
    for k in range(2):
        _o, _r, te, tr, _ = env.step(zero)
    assert tr.all() and not te.any()
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-environments \[0, 1\] ended.*DISABLED.*reset_mask"):
        env.step(zero)
    assert (env.episode_steps == 2).all()                # nothing was stepped
    env.reset(options={"reset_mask": np.array([True, False])})
    with pytest.raises(gym.error.ResetNeeded, match=r"sub-environments \[1\] ended"):
        env.step(zero)
    env.reset(options={"reset_mask": np.array([False, True])})
    _o, _r, te, tr, _ = env.step(zero)
    assert (env.episode_steps == 1).all() and not tr.any()


def test_single_env_seeds_actions_end_and_close(f32):
    env = VehicleEnv(task="Park", max_episode_steps=1)
    a, _ = env.reset(seed=2)
    b, _ = env.reset(seed=np.int64(2))
    assert np.array_equal(a, b)
    for bad in (np.ones(3, dtype=bool), ["0.5", "0", "0"], np.array([0.5, 0, 0], dtype=complex)):
        with pytest.raises(ValueError, match="action: expected real numbers"):
            env.step(bad)
    *_, trunc, _info = env.step(np.zeros(3))
    assert trunc
    with pytest.raises(gym.error.ResetNeeded, match="episode ended"):
        env.step(np.zeros(3))
    env.reset()
    env.step(np.zeros(3))
    env.close()
    with pytest.raises(gym.error.ClosedEnvironmentError):
        env.step(np.zeros(3))


# ------------------------------------------------------------------ 3. AsyncVectorEnv
def test_async_vector_env_runs_with_fork_and_spawn():
    """The default ('fork') context used to deadlock: the dummy env had started Taichi in
    the main process before the workers were forked. Now it starts none there."""
    res = run_script(f"""
        import sys
        import numpy as np, gymnasium as gym, taichi_vehicle.envs

        def main():
            for kw in ({{}}, {{"vector_kwargs": {{"context": "spawn"}}}}):
                env = gym.make_vec({ENV_IDS["Park"]!r}, num_envs=2, vectorization_mode="async", **kw)
                assert "taichi" not in sys.modules, "the dummy env started Taichi in the main process"
                obs, _ = env.reset(seed=0)
                env.action_space.seed(0)
                for _ in range(3):
                    obs, r, te, tr, info = env.step(env.action_space.sample())
                assert obs.shape == (2, 37) and np.isfinite(obs).all() and np.isfinite(r).all()
                env.close()
            print("ok")

        if __name__ == "__main__":
            main()
        """, timeout=540)
    assert res.returncode == 0 and "ok" in res.stdout, res.stderr[-3000:]


def test_async_fork_after_taichi_started_is_refused_at_once():
    res = run_script(f"""
        import gymnasium as gym, taichi_vehicle as tv, taichi_vehicle.envs
        tv.init(arch="cpu", fp=32)
        try:
            gym.make_vec({ENV_IDS["Park"]!r}, num_envs=2, vectorization_mode="async")
        except RuntimeError as exc:
            msg = str(exc)
            assert "Taichi is already started" in msg and "VehicleVectorEnv" in msg, msg
            assert "'spawn'" in msg, msg
            print("refused")
        """, timeout=120)
    assert res.returncode == 0 and "refused" in res.stdout, res.stderr[-3000:]


def test_env_in_a_process_forked_after_taichi_started_is_refused():
    res = run_script("""
        import os, time
        import taichi_vehicle as tv
        from taichi_vehicle.envs import VehicleVectorEnv
        tv.init(arch="cpu", fp=32)
        pid = os.fork()
        if pid == 0:
            try:
                VehicleVectorEnv(num_envs=1, task="Park")
            except RuntimeError as exc:
                os._exit(0 if "was forked from one that had already started Taichi" in str(exc) else 2)
            os._exit(1)
        for _ in range(600):
            done, status = os.waitpid(pid, os.WNOHANG)
            if done:
                print("child exit", os.waitstatus_to_exitcode(status))
                break
            time.sleep(0.1)
        else:
            os.kill(pid, 9)
            print("child hung")
        """, timeout=120)
    assert "child exit 0" in res.stdout, res.stdout + res.stderr[-3000:]
