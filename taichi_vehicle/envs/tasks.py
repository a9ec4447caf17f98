"""The tasks of the Gymnasium environments: scene, randomisation, features, reward, ends.

Plain NumPy (no Taichi): :mod:`taichi_vehicle.envs` imports this module to register the
tasks, and registration must not start Taichi.

Each :class:`Task` says

- which bundled scene and which overrides (ground, vehicle, contact) it runs;
- how one vehicle's episode is drawn from that vehicle's own random stream
  (:meth:`Task.sample`: start x, y, yaw, the ground's parameters, the task's own values
  such as a target), always the same number of draws in the same order, so a stream
  stays aligned whatever options override;
- its task features (part of the observation, :meth:`Task.features`);
- its reward, success and failure (:meth:`Task.evaluate`), vectorised over the batch.

The environment (:mod:`.vector_env`) adds what every task shares: a vehicle that diverged
(simulator status 1) or rolled over (its body's up axis less than ``FLIP_COS`` from world
up, i.e. tilted more than ~75 degrees) fails; a failure ends the episode (terminated) with
``failure_penalty``; a success ends it with ``success_bonus``; ``max_episode_steps``
truncates it. Rewards are per control step. docs/ENVS.md has the tables.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# Vehicle and contact settings every task uses: the paper's car (20-point wheels of radius
# 1 m, 3 m long, 1.4 kg, spokes S = 20) with light spoke damping D = 0.3 and a little normal
# damping on the ground, so that bounces die out (the undamped car rocks on its spokes for
# many seconds); stable at dt = 1e-3 s. All-wheel drive: 2.5 N m per wheel at throttle 1
# climbs the steepest cosine crests drawn (A = 0.5: 27 degrees); the motor gives no torque
# beyond 6 rad/s of wheel spin (about 6 m/s).
VEHICLE = {
    "vehicle.rim_points": 20,
    "vehicle.wheel_radius": 1.0,
    "vehicle.half_length": 1.5,
    "vehicle.half_width": 1.0,
    "vehicle.half_axle": 0.25,
    "vehicle.wheel_mass": 0.1,
    "vehicle.body_mass": 1.0,
    "vehicle.spring_stiffness": 20.0,
    "vehicle.spring_damping": 0.3,
    "vehicle.driven": "all",
    "vehicle.max_drive_torque": 2.5,
    "vehicle.max_wheel_speed": 6.0,
    "vehicle.max_brake_torque": 3.0,
    "vehicle.max_steer_angle": 30.0,
    "vehicle.steer_rate": 180.0,
    "vehicle.ackermann": True,
    "ground.stiffness": 2000.0,
    "ground.friction": 0.9,
    "ground.damping": 5.0,
    "initial.wheel_spin": 0.0,
    "initial.velocity": [0.0, 0.0, 0.0],
    "initial.place_on_ground": True,
    "control.wheel_torque": 0.0,
    "control.drive": "axle",
}
FLIP_COS = math.cos(math.radians(75.0))
ACTION_COST = 1e-3          # reward -= ACTION_COST * |action|^2 (throttle, brake, steer)


def heading_frame(dx, dy, yaw):
    """World offsets (dx, dy) seen in the heading frame of yaw (x forward, y left)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return c * dx + s * dy, -s * dx + c * dy


def yaw_of(R):
    """(B,) heading of the body's x axis, radians."""
    return np.arctan2(R[:, 1, 0], R[:, 0, 0])


def target_distance(ts: dict, raw: dict) -> np.ndarray:
    """(B,) horizontal distance of each body's centre of mass to its task's target."""
    p = raw["position"]
    return np.hypot(ts["target_x"] - p[:, 0], ts["target_y"] - p[:, 1])


@dataclass(frozen=True)
class Task:
    """One task; subclasses define :meth:`sample`, :meth:`features` and :meth:`evaluate`.

    ``ground_ranges``: ground parameter -> (lo, hi) of its uniform draw per episode
    (``options`` of ``reset`` may fix any of them per vehicle instead). ``ground_limits``:
    ground parameter -> (lo, hi), both included, of the values ``options`` may fix (the
    task is well posed there: its start and target exist and the observations stay within
    their box; every draw of ``ground_ranges`` lies inside). ``values``: the names of the
    task's own per-vehicle episode values (targets), in the env's task state.
    """

    name: str
    scene: str
    overrides: dict
    ground_ranges: dict
    feature_names: tuple
    values: tuple
    max_episode_steps: int
    description: str = ""
    success_bonus: float = 10.0
    failure_penalty: float = 10.0
    z0: float = 2.0                 # initial.position z before initial.place_on_ground
    extra: dict = field(default_factory=dict)
    ground_limits: dict = field(default_factory=dict)

    @property
    def n_features(self) -> int:
        return len(self.feature_names)

    def scene_overrides(self) -> dict:
        return {**VEHICLE, **self.overrides}

    # -- per vehicle, per episode ---------------------------------------------------
    def sample(self, rng: np.random.Generator) -> dict:
        """One episode of one vehicle: ``x``, ``y``, ``yaw`` (degrees), every ground
        parameter of ``ground_ranges`` and every name of ``values``."""
        raise NotImplementedError

    def _ground(self, rng) -> dict:
        return {f"ground.params.{k}": float(rng.uniform(lo, hi)) for k, (lo, hi) in self.ground_ranges.items()}

    def derive(self, ep: dict) -> dict:
        """Values that follow from the ground's parameters, computed after ``options`` have
        replaced any of them (e.g. a goal at a given height of the ground)."""
        return ep

    # -- vectorised over the batch -----------------------------------------------------
    def begin(self, ts: dict, rows: np.ndarray, raw: dict) -> None:
        """Set the task state's running values (``prev``) of ``rows`` from the reset obs."""
        ts["prev"][rows] = self._progress_metric(ts, raw)[rows]

    def _progress_metric(self, ts, raw):
        return np.zeros(len(raw["position"]))

    def features(self, ts: dict, raw: dict) -> np.ndarray:
        raise NotImplementedError

    def evaluate(self, ts: dict, raw: dict, action: np.ndarray):
        """``(reward, success, failure)`` (B,) for the state ``raw`` reached with
        ``action`` (B, 3); updates ``ts["prev"]``. The env adds the bonus and penalty."""
        raise NotImplementedError


def _action_cost(action):
    return ACTION_COST * np.einsum("bi,bi->b", action, action)


class CrossCrest(Task):
    """Reach a target beyond the crest of a cosine wave H = z - A cos(k x)."""

    RADIUS = 1.0
    MAX_DISTANCE = 20.0

    def sample(self, rng):
        g = self._ground(rng)
        dx = rng.uniform(-0.5, 0.5)
        y = rng.uniform(-1.0, 1.0)
        yaw = rng.uniform(-20.0, 20.0)
        tdx = rng.uniform(-0.5, 0.5)
        ty = rng.uniform(-2.0, 2.0)
        return {**g, "dx": dx, "y": y, "yaw": yaw, "tdx": tdx, "target_y": ty}

    def derive(self, ep):
        # the valley at x = pi / k, the crest at 2 pi / k, the next valley at 3 pi / k
        k = ep["ground.params.k"]
        return {**ep, "x": math.pi / k + ep["dx"], "target_x": 3.0 * math.pi / k + ep["tdx"]}

    def _progress_metric(self, ts, raw):
        return target_distance(ts, raw)

    def features(self, ts, raw):
        p = raw["position"]
        dx, dy = heading_frame(ts["target_x"] - p[:, 0], ts["target_y"] - p[:, 1], yaw_of(raw["R"]))
        return np.stack([dx, dy, np.hypot(dx, dy)], axis=1)

    def evaluate(self, ts, raw, action):
        d = self._progress_metric(ts, raw)
        r = ts["prev"] - d - _action_cost(action)
        ts["prev"] = d
        return r, d < self.RADIUS, d > self.MAX_DISTANCE


class Climb(Task):
    """Climb the parabola H = z - a x^2 towards +x up to a ground height h_goal."""

    def sample(self, rng):
        g = self._ground(rng)
        x = rng.uniform(-0.5, 0.5)
        y = rng.uniform(-1.0, 1.0)
        yaw = rng.uniform(-15.0, 15.0)
        h = rng.uniform(1.0, 2.0)
        return {**g, "x": x, "y": y, "yaw": yaw, "h_goal": h}

    def derive(self, ep):
        return {**ep, "x_goal": math.sqrt(ep["h_goal"] / max(ep["ground.params.a"], 1e-6))}

    def _progress_metric(self, ts, raw):
        return raw["position"][:, 2]

    def features(self, ts, raw):
        p = raw["position"]
        yaw = yaw_of(raw["R"])
        return np.stack([ts["x_goal"] - p[:, 0], np.cos(yaw), np.sin(yaw), ts["h_goal"]], axis=1)

    def evaluate(self, ts, raw, action):
        p = raw["position"]
        z = p[:, 2]
        r = 10.0 * (z - ts["prev"]) / ts["h_goal"] - _action_cost(action)
        ts["prev"] = z
        fail = (p[:, 0] < -ts["x_goal"]) | (np.abs(p[:, 1]) > 10.0)
        return r, p[:, 0] >= ts["x_goal"], fail


class HoldSpeed(Task):
    """Hold a target forward speed (world +x) over a cosine wave of random amplitude and
    wavelength."""

    SIGMA = 0.5
    MAX_LATERAL = 5.0

    def sample(self, rng):
        g = self._ground(rng)
        x = rng.uniform(0.0, 2.0 * math.pi)
        y = rng.uniform(-1.0, 1.0)
        yaw = rng.uniform(-10.0, 10.0)
        v = rng.uniform(1.0, 4.0)
        return {**g, "x": x, "y": y, "yaw": yaw, "v_target": v, "y0": y}

    def features(self, ts, raw):
        yaw = yaw_of(raw["R"])
        vx = raw["velocity"][:, 0]
        return np.stack([ts["v_target"], vx - ts["v_target"], np.cos(yaw), np.sin(yaw)], axis=1)

    def evaluate(self, ts, raw, action):
        vx = raw["velocity"][:, 0]
        r = np.exp(-((vx - ts["v_target"]) / self.SIGMA) ** 2) - _action_cost(action)
        fail = np.abs(raw["position"][:, 1] - ts["y0"]) > self.MAX_LATERAL
        return r, np.zeros(len(vx), dtype=bool), fail


class Park(Task):
    """Drive to a point on a gentle slope and stop there (within RADIUS, slower than
    MAX_SPEED)."""

    RADIUS = 0.5
    MAX_SPEED = 0.2
    MAX_DISTANCE = 15.0
    TIME_COST = 0.01

    def sample(self, rng):
        g = self._ground(rng)
        yaw = rng.uniform(-30.0, 30.0)
        dist = rng.uniform(3.0, 8.0)
        bearing = math.radians(yaw + rng.uniform(-45.0, 45.0))
        x, y = rng.uniform(-0.5, 0.5), rng.uniform(-0.5, 0.5)
        return {**g, "x": x, "y": y, "yaw": yaw,
                "target_x": x + dist * math.cos(bearing), "target_y": y + dist * math.sin(bearing)}

    def _progress_metric(self, ts, raw):
        return target_distance(ts, raw)

    def features(self, ts, raw):
        p = raw["position"]
        dx, dy = heading_frame(ts["target_x"] - p[:, 0], ts["target_y"] - p[:, 1], yaw_of(raw["R"]))
        return np.stack([dx, dy, np.hypot(dx, dy), np.linalg.norm(raw["velocity"], axis=1)], axis=1)

    def evaluate(self, ts, raw, action):
        d = self._progress_metric(ts, raw)
        speed = np.linalg.norm(raw["velocity"], axis=1)
        r = ts["prev"] - d - _action_cost(action) - self.TIME_COST
        ts["prev"] = d
        return r, (d < self.RADIUS) & (speed < self.MAX_SPEED), d > self.MAX_DISTANCE


TASKS: dict[str, Task] = {
    "CrossCrest": CrossCrest(
        name="CrossCrest", scene="cosine_wave", overrides={},
        ground_ranges={"A": (0.1, 0.5), "k": (1.0, 1.0)},
        # A >= 0: the start in a valley; k: the target (2 pi / k ahead, +-1 m) beyond the
        # success radius (1 m) at k <= 3 and within the failure distance (20 m) at k >= 0.35
        ground_limits={"A": (0.0, 2.0), "k": (0.35, 3.0)},
        feature_names=("target_dx", "target_dy", "target_distance"),
        values=("target_x", "target_y"), max_episode_steps=750,
        description="reach a target in the next valley, across the crest of a cosine wave"),
    "Climb": Climb(
        name="Climb", scene="parabola", overrides={},
        ground_ranges={"a": (0.03, 0.12)},
        # a > 0: a hill to climb (a <= 0 has no goal height); a >= 0.005: the goal within
        # sqrt(2 / 0.005) = 20 m
        ground_limits={"a": (0.005, 1.0)},
        feature_names=("goal_dx", "cos_yaw", "sin_yaw", "h_goal"),
        values=("h_goal", "x_goal"), max_episode_steps=500,
        description="climb a parabola towards +x up to a random ground height"),
    "HoldSpeed": HoldSpeed(
        name="HoldSpeed", scene="cosine_wave", overrides={},
        ground_ranges={"A": (0.05, 0.25), "k": (0.7, 1.5)},
        ground_limits={"A": (0.0, 2.0), "k": (0.0, 3.0)},
        feature_names=("v_target", "vx_error", "cos_yaw", "sin_yaw"),
        values=("v_target", "y0"), max_episode_steps=500,
        description="hold a random forward speed over a cosine wave of random amplitude"),
    "Park": Park(
        name="Park", scene="plain_ground",
        overrides={"ground.kind": "slope", "ground.params.angle": 0.0},
        ground_ranges={"angle": (-6.0, 6.0)},
        ground_limits={"angle": (-45.0, 45.0)},       # degrees
        feature_names=("target_dx", "target_dy", "target_distance", "speed"),
        values=("target_x", "target_y"), max_episode_steps=500,
        description="drive to a point on a gentle slope and stop within 0.5 m of it"),
}

ENV_IDS = {name: f"TaichiVehicle/{name}-v0" for name in TASKS}


def get_task(task) -> Task:
    """A :class:`Task` from its name (or the task itself)."""
    if isinstance(task, Task):
        return task
    if task not in TASKS:
        raise ValueError(f"task {task!r}: must be one of {', '.join(TASKS)}")
    return TASKS[task]
