"""Learn to cross the cosine crest with the cross-entropy method (NumPy only).

    python examples/train_cem.py [--population 4096] [--iterations 25] [--horizon 8]
        [--out docs/img/learning_curve.png] [--json FILE] [--seed 0] [--torque 0.1]
        [--hidden 0] [--elite 0.05] [--dt 1e-3] [--control-hz 25] [--start-noise 0]
        [--eval-noise 0.05]

The ``cosine_wave`` scene (ground z = 0.5 cos x; the car starts in the valley at x = pi with
its wheels spun at 4 rad/s and rocks back short of the crest at x = 2 pi) with the motor
limited to ``--torque`` N m per driven (rear) wheel, so that full throttle straight ahead does
not get over the crest either (checked at the start, one vehicle alone). The intent was
mountain car (rock back and forth to build up energy); in this model pumping levels off short
of the crest and the first swing is chaotic (docs/LEARNING.md). Steer and brake are 0; the
action is the throttle alone.

Each generation, the whole population is one Simulator batch, one vehicle per parameter
sample (sample 0 is the distribution's mean itself): ``sim.reset()``, then ``--horizon``
seconds of closed-loop control at ``--control-hz``, each control step being
``sim.control.set(throttle=policy(obs))`` + ``sim.step(k)``. The policy is tanh of a linear
map (``--hidden H``: a tanh MLP with H hidden units) of the features (x - pi)/pi, sin x,
cos x, the body's forward velocity and the driven wheels' spin relative to the body / 4 rad/s. Fitness:
``min(max x, 2 pi)``, plus ``1 + (horizon - t_cross) / horizon`` for a vehicle whose centre
of mass gets past x = 2 pi (earlier is better). CEM: a diagonal Gaussian over the parameters,
refitted to the best ``--elite`` share each generation, with extra variance that decays.
At the end the final mean policy is run alone (B = 1) and reported, and it and constant
throttle 1 are run from the same random starts near the valley (``--eval-noise``): the first
swing is chaotic, see docs/LEARNING.md.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import taichi_vehicle as tv  # noqa: E402

CREST = 2.0 * math.pi
VALLEY = math.pi
BODY = 4
N_FEATURES = 5


# ----------------------------------------------------------------------------- policy
def n_params(hidden: int) -> int:
    """Parameters of the policy: a linear map (hidden = 0) or a one-hidden-layer tanh MLP."""
    if hidden <= 0:
        return N_FEATURES + 1
    return hidden * (N_FEATURES + 1) + hidden + 1


def policy(theta: np.ndarray, feats: np.ndarray, hidden: int) -> np.ndarray:
    """(B,) throttle in [-1, 1] of B parameter vectors ``theta`` (B, P) on features (B, F)."""
    B, F = feats.shape
    if hidden <= 0:
        return np.tanh(np.einsum("bf,bf->b", theta[:, :F], feats) + theta[:, F])
    k = hidden * F
    W1 = theta[:, :k].reshape(B, hidden, F)
    b1 = theta[:, k:k + hidden]
    w2 = theta[:, k + hidden:k + 2 * hidden]
    b2 = theta[:, k + 2 * hidden]
    h = np.tanh(np.einsum("bhf,bf->bh", W1, feats) + b1)
    return np.tanh(np.einsum("bh,bh->b", w2, h) + b2)


class Observer:
    """Features of every vehicle from ``sim.body_state()``: the body's x, its forward (body
    frame x) velocity and the mean spin of the driven wheels about their axles relative to
    the body (``sim.observe()``'s ``wheel_spin`` with steer 0), about 7x cheaper than
    ``sim.observe()`` at B = 4,096."""

    def __init__(self, sim):
        b = sim.batch
        self.sim = sim
        self.axle = b.axle_axis                                  # (B, 4, 3) body frame
        drv = np.asarray(b.wheel_driven, dtype=float)            # (B, 4)
        self.drv = drv / np.maximum(drv.sum(1, keepdims=True), 1.0)

    def __call__(self):
        st = self.sim.body_state()
        R = st["R"][:, BODY]                                     # (B, 3, 3)
        x = st["x"][:, BODY, 0].astype(float)
        v_fwd = np.einsum("bi,bi->b", R[:, :, 0], st["v"][:, BODY])
        axis = np.einsum("bij,bwj->bwi", R, self.axle)
        spin = np.einsum("bwi,bwi->bw", st["omega"][:, :BODY] - st["omega"][:, BODY, None], axis)
        spin = (spin * self.drv).sum(1)
        feats = np.stack([(x - VALLEY) / math.pi, np.sin(x), np.cos(x), v_fwd, spin / 4.0], axis=1)
        return x, feats, st["status"]


def set_starts(sim, start_x) -> None:
    """Start vehicle i with its centre of mass at x = pi + start_x[i] (the scene's height and
    spin); then reset."""
    pos = np.tile(np.asarray(sim.scene["initial.position"], dtype=float), (sim.n_vehicles, 1))
    pos[:, 0] += start_x
    sim.reload(per_vehicle={"initial.position": pos})


def rollout(sim, obs: Observer, theta, hidden: int, horizon: float, control_hz: float,
            constant=None, record: bool = False) -> dict:
    """Reset and run every vehicle for ``horizon`` s under its policy (or the ``constant``
    throttle: a number or (B,) values, NaN where the policy acts, +inf for bang-bang rocking
    sign(forward velocity)); per vehicle: max and min x,
    the time its centre of mass first got past the crest (NaN: never), its final x, its
    status; and the fitness. ``record``: also x(t) and the throttle, (n_ctrl + 1, B)."""
    sim.reset()
    B = sim.n_vehicles
    k = max(1, int(round(1.0 / (control_hz * sim.dt))))
    n_ctrl = max(1, int(round(horizon / (k * sim.dt))))
    max_x = np.full(B, -np.inf)
    min_x = np.full(B, np.inf)
    t_cross = np.full(B, np.nan)
    const = None if constant is None else np.broadcast_to(np.asarray(constant, dtype=float), (B,))
    xs, us = [], []
    for i in range(n_ctrl + 1):
        x, feats, status = obs()
        max_x = np.maximum(max_x, np.where(status == 0, x, -np.inf))
        min_x = np.minimum(min_x, np.where(status == 0, x, np.inf))
        t_cross = np.where(np.isnan(t_cross) & (x > CREST) & (status == 0), i * k * sim.dt, t_cross)
        if record:
            xs.append(x.copy())
        if i == n_ctrl:
            break
        if const is None:
            u = policy(theta, feats, hidden)
        elif theta is None:
            u = const
        else:
            u = np.where(np.isnan(const), policy(theta, feats, hidden), const)
        if const is not None:                       # +inf: bang-bang rocking, sign(v)
            u = np.where(np.isposinf(const), np.sign(feats[:, 3]), u)
        if record:
            us.append(u.copy())
        sim.control.set(throttle=u, brake=0.0, steer=0.0)
        sim.step(k)
    T = n_ctrl * k * sim.dt
    crossed = ~np.isnan(t_cross)
    fitness = np.minimum(max_x, CREST) + np.where(crossed, 1.0 + (T - np.nan_to_num(t_cross)) / T, 0.0)
    fitness = np.where(np.isfinite(fitness), fitness, -10.0)     # diverged from the start
    out = {"max_x": max_x, "min_x": min_x, "t_cross": t_cross, "crossed": crossed, "final_x": x,
           "status": status, "fitness": fitness}
    if record:
        out["t"] = np.arange(n_ctrl + 1) * k * sim.dt
        out["x"] = np.array(xs)
        out["throttle"] = np.array(us + us[-1:])
    return out


# ------------------------------------------------------------------------------- train
def make_scene(dt: float, torque: float, wheel_spin: float | None = None):
    """The cosine_wave scene at ``dt``, f32, the motor limited to ``torque`` N m per rear wheel;
    ``wheel_spin``: the initial wheel spin, rad/s (None: the scene's 4 rad/s)."""
    over = {"run.dt": dt, "run.precision": "f32", "vehicle.max_drive_torque": torque,
            "vehicle.driven": "rear"}
    if wheel_spin is not None:
        over["initial.wheel_spin"] = wheel_spin
    return tv.load_scene("cosine_wave", over)


def train(population: int = 4096, iterations: int = 25, horizon: float = 8.0, seed: int = 0,
          dt: float = 1e-3, control_hz: float = 25.0, torque: float = 0.1, hidden: int = 0,
          elite: float = 0.05, init_std: float = 1.0, extra_std: float = 0.2,
          start_noise: float = 0.0, eval_noise: float = 0.05, out: str | None = None, json_path: str | None = None,
          log=print, wheel_spin: float | None = None, starts_per_member: int = 1,
          eval_starts: int = 256) -> dict:
    """Run CEM; return a dict with the per-iteration ``curve``, the constant-throttle checks,
    the final mean policy's evaluations and the timings. Needs ``tv.init(fp=32)`` done.

    ``start_noise`` (m): each vehicle but vehicle 0 (the mean policy) starts at x = pi + U(-s, s),
    drawn anew each generation, so that the fitness rewards what crosses from many starts, not
    one chaotic accident (see docs/LEARNING.md); 0: every vehicle at the scene's start.
    ``eval_noise`` (m): at the end the mean policy and constant throttle 1 are run from the same
    population // 2 random starts x = pi + U(-e, e) each (0: not done).
    ``wheel_spin``: initial wheel spin, rad/s (None: the scene's 4 rad/s).
    ``starts_per_member`` K: the population of vehicles holds population // K parameter samples,
    each run from K random starts; its fitness is the mean over them (member 0, the mean policy,
    has its first start at the scene's start).
    ``eval_starts`` E: at the end, held-out test: the mean policy, constant throttle 1 and
    bang-bang rocking sign(v) from the same E fresh random starts x = pi + U(-e, e) (one batch
    of 3 E vehicles; 0: not done)."""
    t_start = time.perf_counter()
    rng = np.random.default_rng(seed)
    scene = make_scene(dt, torque, wheel_spin)
    P = n_params(hidden)
    K = max(1, int(starts_per_member))
    members = population // K
    population = members * K

    # the check, one vehicle alone at the scene's start: constant throttle +1, 0, -1
    t = time.perf_counter()
    sim1 = tv.Simulator(scene, n_vehicles=1)
    obs1 = Observer(sim1)
    check = {}
    for c in (1.0, 0.0, -1.0):
        r = rollout(sim1, obs1, None, hidden, horizon, control_hz, constant=c, record=c == 1.0)
        check[f"{c:+.0f}"] = {"max_x": float(r["max_x"][0]), "crossed": bool(r["crossed"][0])}
        if c == 1.0:
            const_trace = {"t": r["t"].tolist(), "x": r["x"][:, 0].tolist()}
    log(f"constant throttle, one vehicle at the scene's start, {horizon:g} s, motor {torque:g} N m per "
        "rear wheel: " + ", ".join(f"{c}: max x = {v['max_x']:.3f}{' CROSSES' if v['crossed'] else ''}"
                                   for c, v in check.items())
        + f" (crest at {CREST:.3f}; {time.perf_counter() - t:.1f} s)")

    t = time.perf_counter()
    sim = tv.Simulator(scene, n_vehicles=population)
    obs = Observer(sim)
    sim.step(1)                                   # compile
    setup_s = time.perf_counter() - t
    log(f"population {population} ({P} parameters, hidden {hidden}), lanes {sim.lanes.L}, dt {dt:g} s, "
        f"control {control_hz:g} Hz, start noise +-{start_noise:g} m, setup+compile {setup_s:.1f} s")

    mu = np.zeros(P)
    sigma = np.full(P, init_std)
    n_elite = max(2, int(round(elite * members)))
    curve = []
    first_cross = None
    for it in range(iterations):
        t = time.perf_counter()
        theta = mu + sigma * rng.standard_normal((members, P))
        theta[0] = mu                               # the mean itself, as member 0
        if start_noise > 0:
            dx = rng.uniform(-start_noise, start_noise, population)
            dx[0] = 0.0
            set_starts(sim, dx)
        r = rollout(sim, obs, np.repeat(theta, K, axis=0), hidden, horizon, control_hz)
        f = r["fitness"].reshape(members, K).mean(1)
        crossed_m = r["crossed"].reshape(members, K).mean(1)
        order = np.argsort(-f)
        el = theta[order[:n_elite]]
        decay = max(0.0, 1.0 - it / max(1, iterations - 1))
        mu = el.mean(0)
        sigma = np.sqrt(el.var(0) + (extra_std * decay) ** 2)
        wall = time.perf_counter() - t
        share = float(r["crossed"].mean())
        if first_cross is None and share > 0:
            first_cross = it
        row = {"iteration": it, "best": float(f.max()), "mean": float(f.mean()),
               "elite_mean": float(f[order[:n_elite]].mean()), "cross_share": share,
               "elite_cross_share": float(crossed_m[order[:n_elite]].mean()),
               "mean_policy_fitness": float(r["fitness"][0]), "mean_policy_crossed": bool(r["crossed"][0]),
               "mean_policy_cross_share": float(crossed_m[0]),
               "best_max_x": float(np.max(r["max_x"])), "sigma_mean": float(sigma.mean()),
               "wall_s": wall, "elapsed_s": time.perf_counter() - t_start}
        curve.append(row)
        log(f"iter {it:3d}  best {row['best']:6.3f}  mean {row['mean']:6.3f}  elite {row['elite_mean']:6.3f}  "
            f"crossing {100 * share:5.1f} %  mean-policy {row['mean_policy_fitness']:6.3f}"
            f"{' (crosses)' if row['mean_policy_crossed'] else ''}  sigma {row['sigma_mean']:.3f}  {wall:5.1f} s")

    # the final mean policy alone, at the scene's start
    r1 = rollout(sim1, obs1, mu[None, :], hidden, horizon, control_hz, record=True)
    final = {"max_x": float(r1["max_x"][0]), "min_x": float(r1["min_x"][0]),
             "crossed": bool(r1["crossed"][0]),
             "t_cross": None if np.isnan(r1["t_cross"][0]) else float(r1["t_cross"][0]),
             "final_x": float(r1["final_x"][0]), "fitness": float(r1["fitness"][0]),
             "trace": {"t": r1["t"].tolist(), "x": r1["x"][:, 0].tolist(),
                       "throttle": r1["throttle"][:, 0].tolist()}}
    log(f"final mean policy alone (B = 1, the scene's start): max x = {final['max_x']:.3f}, min x = "
        f"{final['min_x']:.3f}, " + (f"crosses at t = {final['t_cross']:.2f} s" if final["crossed"]
                                     else "does NOT cross"))
    # ... and against constant throttle 1, from the same random starts (half the batch each)
    robust = None
    if eval_noise > 0 and population >= 2 and eval_starts <= 0:
        half = population // 2
        dx = np.random.default_rng(seed + 1).uniform(-eval_noise, eval_noise, half)
        dxs = np.zeros(population)
        dxs[:half], dxs[half:2 * half] = dx, dx
        set_starts(sim, dxs)
        const = np.full(population, np.nan)
        const[:half] = 1.0
        rr = rollout(sim, obs, np.broadcast_to(mu, (population, P)), hidden, horizon, control_hz,
                     constant=const)
        robust = {"starts": half, "constant_cross_share": float(rr["crossed"][:half].mean()),
                  "policy_cross_share": float(rr["crossed"][half:2 * half].mean())}
        log(f"from {half} random starts (x = pi +- {eval_noise:g} m): constant throttle 1 crosses in "
            f"{100 * robust['constant_cross_share']:.1f} %, the mean policy in "
            f"{100 * robust['policy_cross_share']:.1f} %")
    held_out = None
    if eval_starts > 0 and eval_noise > 0:
        t = time.perf_counter()
        E = int(eval_starts)
        dx = np.random.default_rng(seed + 1000).uniform(-eval_noise, eval_noise, E)
        pos = np.tile(np.asarray(scene["initial.position"], dtype=float), (3 * E, 1))
        pos[:, 0] += np.r_[dx, dx, dx]
        sim3 = tv.Simulator(scene, n_vehicles=3 * E, per_vehicle={"initial.position": pos})
        obs3 = Observer(sim3)
        const = np.r_[np.ones(E), np.full(E, np.inf), np.full(E, np.nan)]
        rr = rollout(sim3, obs3, np.broadcast_to(mu, (3 * E, P)), hidden, horizon, control_hz,
                     constant=const)
        c = rr["crossed"]
        held_out = {"starts": E, "noise": eval_noise, "seed": seed + 1000,
                    "constant_cross_share": float(c[:E].mean()),
                    "rocking_cross_share": float(c[E:2 * E].mean()),
                    "policy_cross_share": float(c[2 * E:].mean()),
                    "policy_median_t_cross": float(np.nanmedian(rr["t_cross"][2 * E:])) if c[2 * E:].any() else None,
                    "rocking_median_t_cross": float(np.nanmedian(rr["t_cross"][E:2 * E])) if c[E:2 * E].any() else None,
                    "wall_s": time.perf_counter() - t}
        log(f"HELD-OUT, {E} fresh random starts x = pi + U(-{eval_noise:g}, {eval_noise:g}) m, {horizon:g} s: "
            f"constant throttle 1 crosses in {100 * held_out['constant_cross_share']:.1f} %, rocking sign(v) in "
            f"{100 * held_out['rocking_cross_share']:.1f} %, the final mean policy in "
            f"{100 * held_out['policy_cross_share']:.1f} % ({held_out['wall_s']:.1f} s)")
    total = time.perf_counter() - t_start
    log(f"total wall time {total:.1f} s ({cpu_model()})")
    result = {
        "settings": {"population": population, "iterations": iterations, "horizon": horizon,
                     "seed": seed, "dt": dt, "control_hz": control_hz, "torque": torque,
                     "hidden": hidden, "n_params": P, "elite": elite, "n_elite": n_elite,
                     "init_std": init_std, "extra_std": extra_std, "start_noise": start_noise,
                     "eval_noise": eval_noise, "precision": "f32", "lanes": sim.lanes.L,
                     "wheel_spin": wheel_spin, "starts_per_member": K, "members": members,
                     "eval_starts": eval_starts},
        "constant_throttle": check, "constant_trace": const_trace, "curve": curve,
        "first_crossing_iteration": first_cross, "final_mean_policy": final,
        "random_starts": robust, "held_out": held_out, "mean_theta": mu.tolist(), "setup_s": setup_s,
        "wall_s": total, "cpu": cpu_model(),
    }
    if out:
        plot(result, out)
    if json_path:
        Path(json_path).parent.mkdir(parents=True, exist_ok=True)
        Path(json_path).write_text(json.dumps(result, indent=1))
    return result


def baselines(population: int = 1024, horizon: float = 30.0, seed: int = 0, dt: float = 1e-3,
              control_hz: float = 25.0, torque: float = 0.1, noise: float = 0.05, log=print,
              wheel_spin: float | None = None) -> dict:
    """Two hand-made policies from the same population // 2 random starts x = pi + U(-noise,
    noise): constant throttle 1, and bang-bang pumping (throttle = sign of the forward velocity,
    mountain car's classic energy pump). Per policy: the share that has crossed by each time
    and the share that rocked back below x = 1.5 (within 1.5 of the crest behind)."""
    scene = make_scene(dt, torque, wheel_spin)
    half = population // 2
    sim = tv.Simulator(scene, n_vehicles=2 * half)
    obs = Observer(sim)
    dx = np.random.default_rng(seed + 1).uniform(-noise, noise, half)
    set_starts(sim, np.r_[dx, dx])
    sim.reset()
    k = max(1, int(round(1.0 / (control_hz * sim.dt))))
    n_ctrl = max(1, int(round(horizon / (k * sim.dt))))
    t_cross = np.full(2 * half, np.nan)
    min_x = np.full(2 * half, np.inf)
    for i in range(n_ctrl + 1):
        x, feats, _status = obs()
        min_x = np.minimum(min_x, x)
        t_cross = np.where(np.isnan(t_cross) & (x > CREST), i * k * sim.dt, t_cross)
        u = np.r_[np.ones(half), np.sign(feats[half:, 3])]
        sim.control.set(throttle=u, brake=0.0, steer=0.0)
        sim.step(k)
    times = [t for t in (4, 6, 8, 12, 16, 20, 25, 30, 45, 60) if t <= horizon]
    out = {}
    for name, sl in (("constant 1", slice(0, half)), ("sign(v)", slice(half, 2 * half))):
        tc = t_cross[sl]
        out[name] = {"crossed_by": {t: float(np.mean(tc <= t)) for t in times},
                     "rocked_back_below_1.5": float(np.mean(min_x[sl] < 1.5))}
        log(f"{name:10s} from {half} starts (motor {torque:g} N m): crossed by t = "
            + ", ".join(f"{t} s: {100 * v:.1f} %" for t, v in out[name]["crossed_by"].items())
            + f"; rocked back below x = 1.5: {100 * out[name]['rocked_back_below_1.5']:.1f} %")
    return out


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown"


def plot(result: dict, path: str) -> None:
    """Left: fitness and crossing share against iteration; right: x(t) of the final mean
    policy alone and of constant throttle 1, with the policy's throttle."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    c = result["curve"]
    s = result["settings"]
    it = [r["iteration"] for r in c]
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8), dpi=110, gridspec_kw={"width_ratios": [3, 2]})
    ax.plot(it, [r["best"] for r in c], "-o", ms=3, label="best")
    ax.plot(it, [r["elite_mean"] for r in c], "-o", ms=3, label=f"elite mean (top {100 * s['elite']:g} %)")
    ax.plot(it, [r["mean"] for r in c], "-o", ms=3, label="population mean")
    ax.plot(it, [r["mean_policy_fitness"] for r in c], "--", lw=1, color="0.4",
            label="mean policy (vehicle 0, scene's start)")
    ax.axhline(CREST, color="0.7", lw=0.8, ls=":")
    ax.set_xlabel("iteration")
    ax.set_ylabel("fitness: min(max x, 2 pi) + crossing bonus")
    ax2 = ax.twinx()
    ax2.plot(it, [100 * r["cross_share"] for r in c], "-s", ms=3, color="tab:red", label="crossing share (all vehicles)")
    ax2.set_ylabel("population crossing the crest, %", color="tab:red")
    ax2.set_ylim(0, 100)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=7)
    ho = result.get("held_out")
    spin = s.get("wheel_spin")
    title = (f"CEM, {s['population']} vehicles ({s.get('members', s['population'])} samples x "
             f"{s.get('starts_per_member', 1)} random starts), horizon {s['horizon']:g} s,\nmotor {s['torque']:g} N m/wheel, "
             f"wheel spin {4.0 if spin is None else spin:g} rad/s, start noise {s['start_noise']:g} m\n"
             f"total wall time {result['wall_s']:.0f} s on {result['cpu']} (f32, dt {s['dt']:g} s)")
    if ho:
        title += (f"\nheld-out, {ho['starts']} fresh random starts: final mean policy {100 * ho['policy_cross_share']:.1f} % "
                  f"vs constant throttle 1 {100 * ho['constant_cross_share']:.1f} % vs rocking sign(v) "
                  f"{100 * ho['rocking_cross_share']:.1f} %")
    ax.set_title(title, fontsize=7)
    ct, fm = result["constant_trace"], result["final_mean_policy"]
    bx.plot(ct["t"], ct["x"], color="0.5", label="constant throttle 1")
    bx.plot(fm["trace"]["t"], fm["trace"]["x"], color="tab:blue", label="final mean policy")
    bx.axhline(CREST, color="k", lw=0.8, ls=":")
    bx.axhline(VALLEY, color="0.7", lw=0.8, ls=":")
    bx.set_xlabel("t, s")
    bx.set_ylabel("x of the body's centre of mass, m")
    bx.set_ylim(min(0.0, min(fm["trace"]["x"]) - 0.2), max(7.5, CREST + 0.5))
    bx3 = bx.twinx()
    bx3.plot(fm["trace"]["t"], fm["trace"]["throttle"], color="tab:green", lw=0.7, alpha=0.7, label="its throttle")
    bx3.set_ylim(-1.05, 4.0)
    bx3.set_yticks([-1, 0, 1])
    bx3.set_ylabel("throttle", color="tab:green")
    h1, l1 = bx.get_legend_handles_labels()
    h2, l2 = bx3.get_legend_handles_labels()
    bx.legend(h1 + h2, l1 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=3, fontsize=7)
    bx.set_title("one vehicle alone from the scene's start (crest dotted)", fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(path).with_name(Path(path).stem + ".tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--population", type=int, default=4096)
    p.add_argument("--iterations", type=int, default=25)
    p.add_argument("--horizon", type=float, default=8.0, help="seconds per rollout")
    p.add_argument("--out", default=str(ROOT / "docs" / "img" / "learning_curve.png"))
    p.add_argument("--json", default=None, help="write the curve and settings to this file")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--dt", type=float, default=1e-3)
    p.add_argument("--control-hz", type=float, default=25.0)
    p.add_argument("--torque", type=float, default=0.1, help="vehicle.max_drive_torque, N m per driven wheel")
    p.add_argument("--hidden", type=int, default=0, help="hidden tanh units (0: linear policy)")
    p.add_argument("--elite", type=float, default=0.05, help="share of the population refitted to")
    p.add_argument("--init-std", type=float, default=1.0)
    p.add_argument("--extra-std", type=float, default=0.2, help="extra std added, decaying to 0")
    p.add_argument("--start-noise", type=float, default=0.0,
                   help="each vehicle starts at x = pi + U(-s, s) m, anew each generation (0: all at pi)")
    p.add_argument("--eval-noise", type=float, default=0.05,
                   help="final check from random starts x = pi + U(-e, e) m (0: skip)")
    p.add_argument("--wheel-spin", type=float, default=None,
                   help="initial wheel spin, rad/s (default: the scene's 4 rad/s)")
    p.add_argument("--starts-per-member", type=int, default=1,
                   help="K: each parameter sample runs from K random starts (population // K samples)")
    p.add_argument("--eval-starts", type=int, default=256,
                   help="held-out test from this many fresh random starts: policy vs constant vs rocking")
    p.add_argument("--baselines", action="store_true",
                   help="instead of training: constant throttle 1 and bang-bang sign(v) pumping from "
                        "population // 2 random starts each (--eval-noise) over --horizon seconds")
    a = p.parse_args(argv)
    tv.init(arch="cpu", fp=32)
    if a.baselines:
        baselines(population=a.population, horizon=a.horizon, seed=a.seed, dt=a.dt,
                  control_hz=a.control_hz, torque=a.torque, noise=a.eval_noise, wheel_spin=a.wheel_spin)
        return 0
    train(population=a.population, iterations=a.iterations, horizon=a.horizon, seed=a.seed,
          dt=a.dt, control_hz=a.control_hz, torque=a.torque, hidden=a.hidden, elite=a.elite,
          init_std=a.init_std, extra_std=a.extra_std, start_noise=a.start_noise,
          eval_noise=a.eval_noise, out=a.out, json_path=a.json, wheel_spin=a.wheel_spin,
          starts_per_member=a.starts_per_member, eval_starts=a.eval_starts)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
