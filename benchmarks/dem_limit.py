"""The limit of a DEM step on one core: the same contacts and the same law, no engine around them.

``limit_steps`` is a hand-written loop over a fixed list of pairs (the engine's Verlet list at the
start of the run: no neighbour search, no rebuilds) with the Hertz normal law, the tangent
dashpot and the incremental Mindlin spring with the Coulomb cap (Eqs. 5-12 of the paper; the
Mindlin update is ``dem.contact_laws.mindlin_tangential_update`` itself), the forces and torques
added to the particles as each pair is computed, then the
leap-frog update. Nothing else: no kinetic energy, no displacement tracking for a rebuild, no
cell deformation, no walls, no temperature, no stress, no stability estimate, no Python between
steps. ``benchmarks/dem_throughput.py`` reports it beside the engine and LAMMPS, as the issue's
"limit" row: how close the engine's step comes to the bare arithmetic and memory traffic of the
contacts.

It is checked against the engine: from the same state, after the same steps, the positions agree
to round-off growth (``check`` in the table: the largest position difference over the smallest
radius).
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from multisinter.dem.contact_laws import mindlin_tangential_update


@njit(cache=True, error_model="numpy")
def limit_steps(
    nsteps,
    dt,
    pos,
    vel,
    omega,
    force,
    torque,
    radius,
    mass,
    inertia,
    pi,
    pj,
    image,
    ft,
    E_star,
    G_star,
    xi,
    mu,
):
    """``nsteps`` leap-frog steps of Hertz-Mindlin spheres over the fixed pairs ``pi, pj``.

    ``image`` (M, 3): the Cartesian periodic image offset of each pair (``l = x_j - x_i - image``);
    ``ft`` (M, 3): the tangential forces, updated. Arrays are updated in place.
    """
    n = pos.shape[0]
    m = pi.shape[0]
    for step in range(nsteps):
        for p in range(n):
            for a in range(3):
                force[p, a] = 0.0
                torque[p, a] = 0.0
        for c in range(m):
            i = pi[c]
            j = pj[c]
            l0 = pos[j, 0] - pos[i, 0] - image[c, 0]
            l1 = pos[j, 1] - pos[i, 1] - image[c, 1]
            l2 = pos[j, 2] - pos[i, 2] - image[c, 2]
            d2 = l0 * l0 + l1 * l1 + l2 * l2
            rs = radius[i] + radius[j]
            if d2 >= rs * rs:
                ft[c, 0] = 0.0
                ft[c, 1] = 0.0
                ft[c, 2] = 0.0
                continue
            d = math.sqrt(d2)
            delta = rs - d
            inv_d = 1.0 / d
            n0 = l0 * inv_d
            n1 = l1 * inv_d
            n2 = l2 * inv_d
            r_eff = radius[i] * radius[j] / rs
            m_eff = mass[i] * mass[j] / (mass[i] + mass[j])
            ri = radius[i] - 0.5 * delta
            rj = radius[j] - 0.5 * delta
            # relative velocity of the contact point of j w.r.t. that of i
            wx = -(rj * omega[j, 0] + ri * omega[i, 0])
            wy = -(rj * omega[j, 1] + ri * omega[i, 1])
            wz = -(rj * omega[j, 2] + ri * omega[i, 2])
            v0 = vel[j, 0] - vel[i, 0] + wy * n2 - wz * n1
            v1 = vel[j, 1] - vel[i, 1] + wz * n0 - wx * n2
            v2 = vel[j, 2] - vel[i, 2] + wx * n1 - wy * n0
            vn = v0 * n0 + v1 * n1 + v2 * n2
            # Hertz with the tangent dashpot, no tension
            s = math.sqrt(r_eff * delta)
            kn = 2.0 * E_star * s
            N = (4.0 / 3.0) * E_star * s * delta - 2.0 * xi * math.sqrt(m_eff * kn) * vn
            if N < 0.0:
                N = 0.0
            # Mindlin: rotate into the tangent plane keeping the magnitude, add k_t v_t dt, cap (the
            # engine's law function; LLVM inlines it)
            f0, f1, f2, _ = mindlin_tangential_update(
                ft[c, 0],
                ft[c, 1],
                ft[c, 2],
                n0,
                n1,
                n2,
                v0 - vn * n0,
                v1 - vn * n1,
                v2 - vn * n2,
                8.0 * G_star * s,
                dt,
                mu,
                N,
            )
            ft[c, 0] = f0
            ft[c, 1] = f1
            ft[c, 2] = f2
            F0 = N * n0 + f0
            F1 = N * n1 + f1
            F2 = N * n2 + f2
            force[i, 0] -= F0
            force[i, 1] -= F1
            force[i, 2] -= F2
            force[j, 0] += F0
            force[j, 1] += F1
            force[j, 2] += F2
            tx = n1 * f2 - n2 * f1
            ty = n2 * f0 - n0 * f2
            tz = n0 * f1 - n1 * f0
            torque[i, 0] -= ri * tx
            torque[i, 1] -= ri * ty
            torque[i, 2] -= ri * tz
            torque[j, 0] -= rj * tx
            torque[j, 1] -= rj * ty
            torque[j, 2] -= rj * tz
        for p in range(n):
            im = dt / mass[p]
            ii = dt / inertia[p]
            for a in range(3):
                vel[p, a] += force[p, a] * im
                omega[p, a] += torque[p, a] * ii
                pos[p, a] += vel[p, a] * dt


class Limit:
    """The limit loop set up from an engine's state (``dem.simulation.Simulation``, Hertz with
    friction and rotation, a periodic or free cell that does not deform)."""

    def __init__(self, sim):
        m = sim.material
        self.dt = float(sim.dt)
        self.start = (sim.pos.copy(), sim.vel.copy(), sim.omega.copy(), sim.ft.copy())
        self.radius, self.mass, self.inertia = (
            sim.radius.copy(),
            sim.mass.copy(),
            sim.inertia.copy(),
        )
        self.pi, self.pj = sim.pi.copy(), sim.pj.copy()
        self.image = np.ascontiguousarray(sim.shift @ sim.H.T)
        self.consts = (m.E_star, m.G_star, m.damping_ratio, m.friction)
        self.force = np.zeros_like(self.start[0])
        self.torque = np.zeros_like(self.start[0])

    def run(self, steps):
        """``steps`` steps from the start state: (wall time [s], positions at the end)."""
        pos, vel, omega, ft = (x.copy() for x in self.start)
        t0 = time.perf_counter()
        limit_steps(
            steps,
            self.dt,
            pos,
            vel,
            omega,
            self.force,
            self.torque,
            self.radius,
            self.mass,
            self.inertia,
            self.pi,
            self.pj,
            self.image,
            ft,
            *self.consts,
        )
        return time.perf_counter() - t0, pos
