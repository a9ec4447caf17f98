"""Several bodies joined by joints (a trailer on a ball hitch, a rover's rockers and bogies): the
stages 2 to 6 of a substep over every body, a part of
:class:`~taichi_vehicle.sim.kernel.StepKernel`, in lane form.

The vehicle's N bodies are groups W..W+N-1 of State (the main body, group W, too: the kernel
stores its registers before and reloads them after). Each wheel hangs on one body
(``KernelSpec.wheel_host``), each contact point belongs to one (``contact_host``). Joints
(``KernelSpec.joints``: type, body a, body b) are stiff springs and dashpots between the two
bodies' copies of the joint's point; a pin also holds the two copies of its axis together
with an angular spring and damps the relative spin off the axis (a ball joint: the same with
those two gains zero). Per vehicle
(Model.joint_anchor, joint_axis, joint_gain): where, which axis, how stiff.

1. (the commands and the steering angle: the kernel's stages 0 and 1)
2. rotate every body (split rotation: the first half), its weight into its push;
3. the ground on every body's points (its wheels' axle points, its contact points) and the
   joints' forces, into the pushes;
4. each wheel against the body it hangs on (``_wheel_forces``), integrated; what its spokes
   and motor put on that body into its push (implicit spokes: one coupled solve a body with
   its wheels, coupled.py, the joints' forces explicit in its push);
5. integrate every body (split rotation: the second half);
6. divergence: any body or wheel running away freezes the vehicle.

The pushes are a scratch field of State (``push_F``, ``push_T``: (N, 3) a vehicle); one
thread steps a pack, so no two threads touch one.
"""

import taichi as ti

from .lanes import bc, cross, dot, load_rows, matvec, row, select_rows, store_rows, vec3, zero3
from .passes.rotate_rigid_groups import rotate_group


@ti.data_oriented
class LinkedBodies:
    @ti.func
    def _host(self, w):
        """The group of the body wheel ``w`` hangs on (W + its body index)."""
        g = w * 0 + self.body
        if ti.static(len(self.spec.wheel_host) > 0):
            for j in ti.static(range(self.n_wheels)):
                if ti.static(self.spec.wheel_host[j] != 0):
                    g = ti.select(w == j, self.body + self.spec.wheel_host[j], g)
        return g

    @ti.func
    def _contact_host(self, c):
        """The group of the body contact point ``c`` belongs to."""
        g = c * 0 + self.body
        for j in ti.static(range(self.spec.n_contacts)):
            if ti.static(self.spec.contact_host[j] != 0):
                g = ti.select(c == j, self.body + self.spec.contact_host[j], g)
        return g

    @ti.func
    def _pose(self, d: ti.template(), pk, G):
        """The :class:`Group` state of group ``G`` as State holds it."""
        s = d.s
        I = (pk, G)
        return self.Group(x=load_rows(s.x, I, 3), v=load_rows(s.v, I, 3), L=load_rows(s.L, I, 3),
                          omega=load_rows(s.omega, I, 3), R=load_rows(s.R, I, 9))

    @ti.func
    def _push_on(self, d: ti.template(), pk, G, F, T):
        """Add force ``F`` and torque ``T`` (about its COM, world) to body group ``G``'s push."""
        s = d.s
        I = (pk, G - self.body)
        store_rows(s.push_F, I, load_rows(s.push_F, I, 3) + F)
        store_rows(s.push_T, I, load_rows(s.push_T, I, 3) + T)

    @ti.func
    def _point_push(self, d: ti.template(), pk, q, b, a):
        """The ground on a point at offset ``a`` (world) of body state ``b``: a :class:`Push`
        about its COM."""
        fa, _fn, depth = self._ground_force(d, pk, q, b.x + a, b.v + cross(b.omega, a), False)
        return self.Push(F=fa, T=cross(a, fa), deepest=depth)

    @ti.func
    def _joint_groups(self, k):
        """The groups of the two bodies joint ``k`` joins."""
        ga, gb = k * 0, k * 0
        for j in ti.static(range(self.n_joints)):
            ga = ti.select(k == j, self.body + self.spec.joints[j][1], ga)
            gb = ti.select(k == j, self.body + self.spec.joints[j][2], gb)
        return ga, gb

    @ti.func
    def _joint(self, d: ti.template(), pk, k):
        """Joint ``k``: its force and torques into the pushes of the two bodies it joins. A ball
        joint is a pin with no angular spring and dashpot (its gains zero, builder).
        # Model: joint_anchor, joint_axis, joint_gain; Data in: State of both bodies (R rotated)"""
        m = d.m
        Ga, Gb = self._joint_groups(k)
        a, b = self._pose(d, pk, Ga), self._pose(d, pk, Gb)
        ra = matvec(a.R, load_rows(m.joint_anchor, (pk, k, 0), 3))
        rb = matvec(b.R, load_rows(m.joint_anchor, (pk, k, 1), 3))
        gain = load_rows(m.joint_gain, (pk, k), 4)
        gap = (a.x + ra) - (b.x + rb)
        slip = (a.v + cross(a.omega, ra)) - (b.v + cross(b.omega, rb))
        F = -(gap * bc(row(gain, 0)) + slip * bc(row(gain, 1)))        # on a; -F on b
        # the angular spring turns na towards nb; the damper acts on the spin off the axis n
        na = matvec(a.R, load_rows(m.joint_axis, (pk, k, 0), 3))
        nb = matvec(b.R, load_rows(m.joint_axis, (pk, k, 1), 3))
        n = na + nb
        n = n * bc(1.0 / ti.sqrt(dot(n, n)))
        dw = a.omega - b.omega
        Tj = cross(na, nb) * bc(row(gain, 2)) - (dw - n * bc(dot(n, dw))) * bc(row(gain, 3))
        self._push_on(d, pk, Ga, F, cross(ra, F) + Tj)
        self._push_on(d, pk, Gb, -F, -cross(rb, F) - Tj)

    @ti.func
    def _linked_bodies(self, d: ti.template(), pk, q, dt, alive, steer, throttle, brake, vmax2):
        """Stages 2 to 6 over every body: ``ok`` (false in lanes that ran away) and the
        deepest penetration of the step."""
        m, s = d.m, d.s
        fast = ti.static(self.fast)
        W = ti.static(self.n_wheels)
        N = ti.static(self.n_bodies)
        zero = vmax2 * 0.0
        # 2. rotate every body (split rotation: the first half); its weight
        for j in range(N):
            G = W + j
            R0 = load_rows(s.R, (pk, G), 9)
            Rn = rotate_group(R0, load_rows(s.omega, (pk, G), 3), dt * ti.static(0.5 if self._split_rotation else 1.0),
                              fast)
            store_rows(s.R, (pk, G), select_rows(alive, Rn, R0))
            store_rows(s.push_F, (pk, j), vec3(zero, zero, -m.gravity[pk] / m.inv_mass[pk, G]))
            store_rows(s.push_T, (pk, j), zero3(zero))
        # 3. the ground on each body's points: its wheels' axle points (2W), then its contact
        # points (C), one loop (one copy of the ground's code in the kernel)
        deepest = zero
        for i in range(2 * W + ti.static(self.spec.n_contacts)):
            w = ti.min(i // 2, W - 1)
            G = self._host(w)
            off = zero3(zero)
            if i < 2 * W:
                ax = self._axle_geometry(d, pk, w, steer)
                off = select_rows(zero + ti.cast(i % 2, self.dtype) == 0.0, ax.a0, ax.a1)
            if ti.static(self.spec.n_contacts > 0):
                if i >= 2 * W:
                    c = i - 2 * W
                    G = self._contact_host(c)
                    off = load_rows(m.contact_offset, (pk, c), 3)
            b = self._pose(d, pk, G)
            pp = self._point_push(d, pk, q, b, matvec(b.R, off))
            self._push_on(d, pk, G, pp.F, pp.T)
            deepest = ti.max(deepest, pp.deepest)
        #    and the joints
        for k in range(self.n_joints):
            self._joint(d, pk, k)
        # 4. each wheel against its body, integrated; its spokes and motor on the body (implicit
        # spokes: each body's coupled solve with its wheels, coupled.py; the joints explicit)
        ok = alive
        if ti.static(self._implicit_spokes):
            for j in range(N):
                G = W + j
                b = self._pose(d, pk, G)
                push = self.Push(F=load_rows(s.push_F, (pk, j), 3), T=load_rows(s.push_T, (pk, j), 3),
                                 deepest=deepest)
                push, ok = self._coupled_wheels(d, pk, q, dt, b.x, b.v, b.omega, b.R, alive, steer, throttle, brake,
                                                push, ok, vmax2, G)
                store_rows(s.push_F, (pk, j), push.F)
                store_rows(s.push_T, (pk, j), push.T)
                deepest = push.deepest
        else:
            for w in range(W):
                G = self._host(w)
                b = self._pose(d, pk, G)
                wf = self._wheel_forces(d, pk, q, w, dt, b.x, b.v, b.omega, b.R, steer, throttle, brake, G)
                v2 = self._integrate_wheel(d, pk, w, dt, wf.F, wf.T, wf.R, alive, wf.fn)
                self._push_on(d, pk, G, wf.Fs, wf.Ts)
                deepest = ti.max(deepest, wf.deepest)
                ok = ok & (v2 < vmax2)          # False for NaN
        # 5. integrate every body; 6. divergence
        for j in range(N):
            G = W + j
            b = self._pose(d, pk, G)
            push = self.Push(F=load_rows(s.push_F, (pk, j), 3), T=load_rows(s.push_T, (pk, j), 3), deepest=deepest)
            nb = self._integrate_body(d, pk, dt, b.x, b.v, b.L, b.R, push, G)
            store_rows(s.x, (pk, G), select_rows(alive, nb.x, b.x))
            store_rows(s.v, (pk, G), select_rows(alive, nb.v, b.v))
            store_rows(s.L, (pk, G), select_rows(alive, nb.L, b.L))
            store_rows(s.omega, (pk, G), select_rows(alive, nb.omega, b.omega))
            store_rows(s.R, (pk, G), select_rows(alive, nb.R, b.R))
            ok = ok & (dot(nb.v, nb.v) < vmax2)
        return ok, deepest
