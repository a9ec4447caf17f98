"""The Simulator: B vehicles advanced by one fused kernel, many substeps per launch.

The kernel is :mod:`taichi_vehicle.sim.kernel`; this module holds the host side: the
fields of a batch, launches (kept short enough for Ctrl-C and within Vulkan's loop limit,
without changing the results), records, controls, observations and resets.
"""


import os
import time
import weakref

import numpy as np
import taichi as ti

from ..model.build import Batch, build_batch, pad_knots
from .fields import Control, Model, State
from .packing import Lanes
from .pool import Pool, pool_for
from ..ground import ground_module
from ..config.integrators import INTEGRATORS
from .observe import ground_heights, observe
from .limits import check_dt_resolves, check_positions_resolve, check_records_memory, far_keys
from .resets import reset_vehicles
from ..memory import check_batch_memory
from .record import Records
from ..config.scene import Scene, SceneError
from ..config.schema import MAX_KNOTS
from .kernel import FrameBuffers, KernelSpec, StepKernel, n_record_columns, record_columns
from .spoke_fields import SpokeFields
from .terrain_field import TerrainField

_RECORD_BYTES = 64 * 2**20   # bound of the per-launch frame buffer
# Mesa's lavapipe (software Vulkan) ends every loop of a shader invocation, silently, once
# all its loops together have come round 65535 times (gallivm's LP_MAX_TGSI_LOOP_ITERATIONS,
# a loop of n iterations counting n + 1): a longer launch stops stepping and recording
# mid-run. On Vulkan, launches are kept under that count (with a margin).
_VULKAN_LOOP_BUDGET = 65535 - 64
# the most steps of one launch (the kernel's loop counts are 32-bit; its step counter is 64-bit)
MAX_LAUNCH_STEPS = 2**30
# the most steps a run may count: beyond, t = step dt is no longer exact in float64
MAX_STEPS = 2**53


def default_lanes(n_vehicles: int, fp, threads: int | None = None) -> int:
    """The widest lane width (a power of two, at most 8 in float32 and 2 in float64) that
    still gives each CPU thread a pack of vehicles; 1 for a single vehicle. The widest
    widths are what paid on the 2-core development machine at B = 4,096
    (``tools/lane_study.py``, docs/PERFORMANCE.md: float32 3.98 M vehicle-steps/s with 8
    lanes against 2.30 M with 4; float64 0.82 M with 2 lanes and 0.85 M with 4, equal
    within the noise, and 2 compile in half the time)."""
    if ti.lang.impl.current_cfg().arch not in (ti.x64, ti.arm64):
        return 1                     # GPU threads are SIMT already
    widest = 8 if fp == ti.f32 else 2
    threads = threads or max(1, os.cpu_count() or 1)
    L = 1
    while L < widest and 2 * L * threads <= n_vehicles:
        L *= 2
    return L


def current_fp():
    """The default float type Taichi was initialised with."""
    return ti.lang.impl.get_runtime().default_fp


def _count(n, what: str) -> int:
    """``n`` as a Python int (numpy integers too); a float, bool or negative count is refused."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{what} = {n!r}: expected a whole number")
    if n < 0:
        raise ValueError(f"{what} = {n}: expected a number >= 0")
    return int(n)


class Simulator:
    """B vehicles of one scene, each with its own parameters.

    ``per_vehicle`` maps any per-vehicle scene key (``Scene.per_vehicle_keys()``,
    e.g. ``"ground.params.A"``, ``"vehicle.body_mass"``) to an array of B values.
    Precision follows ``ti.init(default_fp=...)``; the scene's ``run.precision``
    must agree (see :func:`taichi_vehicle.init`). ``lanes`` vehicles share one thread
    in SIMD lanes (default: :func:`default_lanes`, from B and the precision; see
    docs/PERFORMANCE.md). Results do not depend on the lane width nor on the batch:
    vehicle i of any batch is bit for bit the same vehicle run alone (Taichi runs
    without fast-math, see :func:`taichi_vehicle.init`). ``knots``: room for control
    schedules of up to that many knots (``Control.set_schedule``; default the scene's
    longest schedule).
    """

    def __init__(self, scene: Scene, n_vehicles: int | None = None, per_vehicle: dict | None = None,
                 check_precision: bool = True, lanes: int | None = None, knots: int | None = None):
        self.scene = scene
        fp = current_fp()
        want = ti.f32 if scene["run.precision"] == "f32" else ti.f64
        if check_precision and fp != want:
            raise SceneError(
                f"{scene.source}: run.precision = {scene['run.precision']!r} but Taichi was "
                f"initialised with default_fp={fp}; call taichi_vehicle.init(fp="
                f"{32 if want == ti.f32 else 64}) or pass --fp")
        self.dtype = fp
        B = int(n_vehicles if n_vehicles is not None else scene["run.vehicles"])
        check_batch_memory(B, scene["vehicle.rim_points"], f"{scene.source}: ")
        check_dt_resolves(float(scene["run.dt"]), fp, scene.source)      # before building anything
        self.batch: Batch = build_batch(scene, n_vehicles, per_vehicle)
        if knots is not None:
            if isinstance(knots, bool) or not isinstance(knots, (int, np.integer)) or not 1 <= knots <= MAX_KNOTS:
                raise ValueError(f"Simulator: knots = {knots!r}: expected a whole number from 1 to {MAX_KNOTS}")
            pad_knots(self.batch, max(int(knots), self.batch.schedule_t.shape[2]))
        check_positions_resolve(self.batch.x, float(scene["run.dt"]), fp, scene.source, far_keys(scene))
        self._per_vehicle = {k: np.array(v, dtype=float) for k, v in (per_vehicle or {}).items()}
        self.n_vehicles = self.batch.n_vehicles
        self.n_rim = self.batch.n_rim
        self.integrator = scene["run.integrator"]   # compile-time choice (ti.static)
        traits = INTEGRATORS[self.integrator]       # what the scheme changes (compile time)
        lanes = Lanes(self.n_vehicles, lanes or default_lanes(self.n_vehicles, fp))
        fast = fp == ti.f32            # polynomial sin/cos (~1e-7) in float32 runs
        g = ground_module(scene.ground_expr, fast_trig=fast)
        heightmap = bool(g.USES_HEIGHTMAP)
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        self.step_count = 0
        self._theta = traits["spoke_theta"]
        self.n_wheels = self.batch.n_wheels
        self.spec = KernelSpec(
            n_wheels=self.n_wheels, n_contacts=self.batch.n_contacts, n_rim=self.n_rim, fast=fast, split_rotation=traits["split_rotation"],
            implicit_spokes=traits["implicit_spokes"], implicit_friction=traits["implicit_friction"],
            # (one vehicle per thread predicts the branch well: there it is faster, 0.10
            # against 0.13 s for the plain-ground scene). Not for heightmaps: their H is cheap
            # but getting h is not, and the contact of every point cost them 0.45 of the
            # expression cosine's rate against 0.73 with the branch (docs/TERRAIN.md)
            branch_free=bool(g.CHEAP_GRADIENT and lanes.L > 1 and not heightmap),
            heightmap=heightmap, pure_heightmap=heightmap and scene.ground_expr.pure_heightmap,
            **self._topology(self.batch))
        # the kernel's loop iterations per pack: at least 16 blocks of 512 (StepKernel.advance)
        self._spread = int(min(512, max(1, -(-16 * 512 // lanes.n_packs))))
        # the fields and the compiled kernel: shared by every Simulator of this kind in the
        # process (sim/pool.py); a heightmap ground's terrains are its own (terrain_field.py)
        kind = (str(fp), lanes.L, self.spec, g.__name__, self.batch.schedule_t.shape[2],
                self.batch.ground_params.shape[1], self.batch.n_points, self._theta)
        self.pool = pool_for(kind, lanes.n_packs, lanes.L, lambda cap: self._make_pool(g, lanes.at(0, cap)),
                             shared=not heightmap)
        lease = self.pool.lease(lanes.n_packs)
        weakref.finalize(self, self.pool.release, lease)
        self.lanes = lanes.at(lease.p0, self.pool.capacity)
        self.lanes.lease = lease
        self.model = self.pool.parts["model"].bound(self.lanes)
        self.state = self.pool.parts["state"].bound(self.lanes)
        self.control = self.pool.parts["control"].bound(self.lanes)
        self.spokes = (self.pool.parts["spokes"].bound(self.lanes)
                       if self.pool.parts["spokes"] is not None else None)
        self.terrain = self.pool.terrain
        self.model.load(self.batch)
        self.state.load(self.batch)
        self.control.load(self.batch)
        if self.spokes is not None:
            self.spokes.load(self.batch, self.dt)
        self.kernel = self.pool.kernel
        self.max_chunk = self.pool.frames
        self._rate = None          # measured vehicle-steps per second of the last launches
        # loop iterations of StepKernel.advance per substep and per frame (exit tests included, no
        # loop unrolled), for the Vulkan launch limit; None: no limit
        W = self.n_wheels
        C = self.batch.n_contacts
        N = self.spec.n_bodies
        self._step_loops = (1 + (W + 1) + (W + 1) + W * (self.n_rim + 1) + W + (C + 1 if C else 0)
                            + (3 * (N + 1) + W + 1 if N > 1 else 0))
        self._frame_loops = 2 * W + 4
        vulkan = ti.lang.impl.current_cfg().arch == ti.vulkan
        self._max_steps = ((_VULKAN_LOOP_BUDGET - self._frame_loops) // self._step_loops
                           if vulkan else None)
        self.launch_seconds = 0.25  # target wall time of one launch (Ctrl-C acts between launches)

    @staticmethod
    def _topology(b: Batch) -> dict:
        """The KernelSpec's topology beyond the wheel and contact counts (the paper's car's: the
        defaults, so its kernel is that of one body)."""
        n, wheels, contacts, joints, tilted = b.topology()
        out = {"tilted_steering": True} if tilted else {}
        if b.n_bodies == 1 and not b.contact_hosts().any():
            return out
        return {**out, "n_bodies": n, "wheel_host": wheels, "contact_host": contacts, "joints": joints}

    def _make_pool(self, g, lanes: Lanes) -> Pool:
        """The fields of this Simulator's kind for ``lanes.capacity`` packs, empty, and the
        kernel over them (built once per kind and capacity, sim/pool.py)."""
        b, fp = self.batch, self.dtype
        parts = {"model": Model(b, fp, lanes, load=False), "state": State(b, fp, lanes, load=False),
                 "control": Control(b, fp, lanes, load=False),
                 # implicit spokes: the coupled solve's constant matrices (spoke_fields.py)
                 "spokes": (SpokeFields(b, self.dt, fp, lanes, self._theta, load=False)
                            if self.spec.implicit_spokes else None)}
        # a ground calling heightmap(x, y): the batch's terrains in fields (private pools only)
        terrain = TerrainField(b.terrain, b.terrain_index, fp, lanes) if self.spec.heightmap else None
        N = self.spec.n_bodies
        bytes_per_frame = lanes.capacity * lanes.L * n_record_columns(self.n_wheels, N) * np.dtype(np.float64).itemsize
        frames = int(max(1, min(4096, _RECORD_BYTES // bytes_per_frame)))
        kernel = StepKernel(self.spec, g, lanes, fp, parts["model"], parts["state"], parts["control"],
                            FrameBuffers(lanes, fp, frames, self.n_wheels, N), parts["spokes"], terrain)
        return Pool(lanes, parts, kernel, frames, terrain)

    # ------------------------------------------------------------------ host API
    def compile(self) -> None:
        """Compile the kernels now (a launch that advances nothing; nothing to compile where
        a Simulator of this kind came first, sim/pool.py)."""
        self._advance(0, 1, 1)
        self.points()
        self.kernel.copy_out(1, self.lanes)         # compiles the copy-out kernel too

    def _advance(self, n_frames: int, substeps: int, close_last: int) -> None:
        """One launch of the kernel over this batch's packs."""
        self.lanes.acquire()
        self.kernel.advance(n_frames, substeps, self.dt, self.step_count, close_last,
                            self.lanes.p0, self.lanes.n_packs, self._spread)

    @property
    def time(self) -> float:
        return self.step_count * self.dt

    def _launch(self, n_frames: int, substeps: int, close_last: bool = True) -> None:
        if not 0 <= n_frames * substeps <= MAX_LAUNCH_STEPS or self.step_count + n_frames * substeps > MAX_STEPS:
            raise ValueError(f"a launch of {n_frames} x {substeps} steps after {self.step_count}: at most "
                             f"{MAX_LAUNCH_STEPS} a launch and {MAX_STEPS} in all")
        t = time.perf_counter()
        self._advance(n_frames, substeps, int(close_last))
        ti.sync()
        elapsed = time.perf_counter() - t
        self.step_count += n_frames * substeps
        if elapsed > 1e-3:
            self._rate = n_frames * substeps * self.n_vehicles / elapsed

    def frames_per_launch(self, substeps: int | None = None) -> int:
        """Frames that fit in one launch of about ``launch_seconds`` wall time, from the
        rate measured so far (1 before any launch); at most ``max_chunk`` (and on Vulkan
        within its loop limit)."""
        substeps = self.steps_per_frame if substeps is None else int(substeps)
        k = self.max_chunk
        if self._rate is None:
            k = 1
        else:
            k = min(k, int(self._rate * self.launch_seconds / self.n_vehicles) // substeps)
        if self._max_steps is not None:
            k = min(k, _VULKAN_LOOP_BUDGET // (self._frame_loops + substeps * self._step_loops))
        return int(max(1, k))

    def _piece_steps(self, time_bound: bool = True) -> int | None:
        """The most steps one launch should run: about ``launch_seconds`` of wall time
        (from the measured rate), within Vulkan's loop limit and at most
        :data:`MAX_LAUNCH_STEPS`."""
        caps = [MAX_LAUNCH_STEPS]
        if time_bound and self._rate is not None:
            caps.append(max(1, int(self._rate * self.launch_seconds / self.n_vehicles)))
        if self._max_steps is not None:
            caps.append(self._max_steps)
        return min(caps)

    def _launch_frame(self, substeps: int, time_bound: bool = True) -> None:
        """One frame, its first steps in open launches where it is longer than a launch
        should be (the same arithmetic as one launch)."""
        per = self._piece_steps(time_bound)
        left = substeps
        if self.step_count + left > MAX_STEPS:
            raise ValueError(f"{left} more steps after {self.step_count} would pass {MAX_STEPS} (2^53), "
                             f"beyond which the time step * dt is not exact")
        while left > per:
            self._launch(1, per, close_last=False)
            left -= per
        self._launch(1, left)

    def advance(self, n_frames: int, substeps: int | None = None) -> dict:
        """Run ``n_frames`` frames of ``substeps`` steps (default: the scene's frame
        interval); return the frames' records as arrays batch axis second:
        ``body_com (F, B, 3)``, ``body_vel (F, B, 3)``, ``wheel_spin (F, B, W)``,
        ``body_R (F, B, 3, 3)``, ``body_omega (F, B, 3)``, ``wheel_normal_force (F, B, W)``;
        a vehicle of N > 1 bodies also ``link_com (F, B, N - 1, 3)`` and ``link_R (F, B, N - 1,
        3, 3)``, the other bodies' poses.

        Launches last about ``launch_seconds`` each (from the measured rate), so Ctrl-C
        acts soon: a frame longer than that is split over several launches. How frames
        are grouped into launches does not change the results."""
        substeps = self.steps_per_frame if substeps is None else int(substeps)
        if n_frames < 0 or substeps < 1:
            raise ValueError(f"advance: n_frames = {n_frames} must be >= 0 and substeps = {substeps} >= 1")
        widths = record_columns(self.n_wheels, self.spec.n_bodies)
        out = {key: [] for key in widths}
        done = 0
        while done < n_frames:
            k = min(self.frames_per_launch(substeps), n_frames - done)
            if k == 1:
                self._launch_frame(substeps)
            else:
                self._launch(k, substeps)
            self.lanes.acquire()
            recs = self.kernel.copy_out(k, self.lanes)
            for key, arr in recs.items():
                out[key].append(arr)
            done += k
        B = self.n_vehicles
        N1 = self.spec.n_bodies - 1
        empty = {"body_R": (0, B, 3, 3), "link_com": (0, B, N1, 3), "link_R": (0, B, N1, 3, 3)}
        return {key: (np.concatenate(v) if v else np.zeros(empty.get(key, (0, B, widths[key]))))
                for key, v in out.items()}

    def step(self, n_steps: int = 1) -> None:
        """Advance every vehicle by ``n_steps`` steps in one launch (on Vulkan, in as many
        as its loop limit needs); the orientations are re-orthonormalised at the end, as at
        the end of a frame. Steps are counted in 64 bits: more than 2^31 are run in
        launches of at most :data:`MAX_LAUNCH_STEPS`."""
        n_steps = _count(n_steps, "step: n_steps")
        if n_steps > 0:
            self._launch_frame(int(n_steps), time_bound=False)

    def run(self, n_frames: int | None = None, points: bool = False, on_frames=None,
            chunk_frames: int | None = None, records: Records | None = None) -> Records:
        """Run ``n_frames`` frames (default: the scene's whole duration) and return
        :class:`Records` (frame 0 is the state the run started from). Frames are
        appended to ``records`` if given, so an interrupted run keeps what it did.
        ``on_frames(records, k)`` is called after each chunk of k frames (progress,
        rendering); ``points`` also records every point's position at every frame.
        Chunks are at most ``chunk_frames`` frames and about ``launch_seconds`` of wall
        time (:meth:`frames_per_launch`), so Ctrl-C (KeyboardInterrupt) acts within about
        that time, the frames done so far being in the records."""
        n_frames = self.scene.n_frames if n_frames is None else _count(n_frames, "run: n_frames")
        if records is None:
            check_records_memory(n_frames + 1, self.n_vehicles, self.batch.n_drawn if points else 0,
                                 f"{self.scene.source}: ", self.n_wheels)
        rec = records if records is not None else Records.start(self, points)
        chunk = 1 if points else (chunk_frames or self.max_chunk)
        done = 0
        while done < n_frames:
            k = min(chunk, self.frames_per_launch(), n_frames - done)
            t = time.perf_counter()
            new = self.advance(k)
            rec.physics_s += time.perf_counter() - t
            rec.append(self, new, points)
            done += k
            if on_frames is not None:
                on_frames(rec, k)
        return rec

    def points(self) -> np.ndarray:
        """(B, n_drawn, 3) world positions of every point now (the rim points, the axle points,
        then each joint's point on its two bodies: ``Batch.n_drawn``)."""
        self.lanes.acquire()
        self.kernel.write_points(self.lanes.p0, self.lanes.n_packs)
        return self.state.points()

    def body_state(self) -> dict:
        """Current group state as NumPy arrays (see :class:`State`)."""
        return self.state.to_numpy()

    def reload(self, per_vehicle: dict | None = None, scene: Scene | None = None) -> None:
        """Load new per-vehicle values (same B, same compiled kernel) and reset the state.

        ``scene`` may change any value except those fixed at compile time: the ground
        expression, ``vehicle.rim_points``, ``run.precision``, the scheme and the vehicle's
        topology (its wheel count; another vehicle file of as many wheels is fine). Used by sweeps to run
        chunk after chunk without recompiling."""
        scene = scene or self.scene
        if (scene["ground.H"] != self.scene["ground.H"] or scene["vehicle.rim_points"] != self.n_rim
                or scene["run.precision"] != self.scene["run.precision"]
                or scene["run.integrator"] != self.integrator or scene.n_wheels != self.n_wheels
                or scene.n_contacts != self.batch.n_contacts
                or scene.topology != self.scene.topology):
            raise SceneError("reload: ground.H, vehicle.rim_points, run.precision, run.integrator and the "
                             "vehicle's topology (wheels, bodies, joints, contact points) cannot change")
        check_dt_resolves(float(scene["run.dt"]), self.dtype, scene.source)
        batch = build_batch(scene, self.n_vehicles, per_vehicle)
        check_positions_resolve(batch.x, float(scene["run.dt"]), self.dtype, scene.source, far_keys(scene))
        pad_knots(batch, self.control.n_knots, "reload: ")
        self.scene, self.batch = scene, batch
        self._per_vehicle = {k: np.array(v, dtype=float) for k, v in (per_vehicle or {}).items()}
        self.model.load(self.batch)
        self.control.load(self.batch)
        if self.terrain is not None:
            self.terrain.load(self.batch.terrain, self.batch.terrain_index)
        self.dt = float(scene["run.dt"])
        self.steps_per_frame = scene.steps_per_frame
        if self.spokes is not None:
            self.spokes.load(self.batch, self.dt)
        self.reset()

    def reset(self) -> None:
        """Back to the initial state of the batch."""
        self.state.load(self.batch)
        self.step_count = 0

    def reset_vehicles(self, mask, per_vehicle: dict | None = None) -> None:
        """Put the vehicles where ``mask`` (B,) is true back to their initial state, the
        others untouched (the same compiled kernel, no recompilation). ``per_vehicle``
        (keys as for the constructor, arrays of B rows, or of as many rows as ``mask`` has
        true values) gives those vehicles new values first, e.g. a new start or new ground
        parameters. Only those vehicles are rebuilt and written (one launch each for their
        parameters and their state). The clock (``step_count``, which control schedules
        follow) goes on."""
        reset_vehicles(self, mask, per_vehicle)

    def observe(self) -> dict:
        """Observations of every vehicle now: see :func:`taichi_vehicle.sim.observe.observe`."""
        return observe(self)

    def ground_heights(self, xy_offsets) -> np.ndarray:
        """(B, n) ground heights around each vehicle: :func:`taichi_vehicle.sim.observe.ground_heights`."""
        return ground_heights(self, xy_offsets)
