"""The step limit of a damped assembly (:meth:`dem.simulation.Simulation.spectral_step`).

The leap-frog takes the contact damping at the half-step velocity. A mode of frequency ``w`` and
damping rate ``g`` is then stable only if ``dt^2 w^2 + 2 dt g < 4``. A particle caged by many
stiff damped contacts has a damping rate several times that of one contact. The single-contact
critical step alone let a die at high diffusivity blow up in the hold (issue 3). Checked here:
the closed form on one contact, dense eigenvalues of an assembly built independently in numpy,
and the stability limit of the linear leap-frog from the eigenvalues of its amplification matrix.
"""

import math

import numpy as np
import pytest

import multisinter.dem.kernels as K
from multisinter.dem.material import get_material
from multisinter.dem.scenes import periodic_packing
from multisinter.dem.simulation import SPECTRAL_FRACTION, ContactModel, Simulation

XI = get_material().damping_ratio


def test_one_contact_closed_form():
    """Two unequal spheres (LM, overlapping): the only non-rigid mode has ``w^2 = k / m_eff`` and
    ``g = c / m_eff``, so the limit is ``w dt = 2 (sqrt(1 + xi^2) - xi)``; exact up to rounding
    (power iteration on a rank-one matrix converges in one iteration)."""
    r1, r2 = 10e-6, 6e-6
    c = 40e-6
    pos = np.array([[c, c, c - r1 + 0.01e-6], [c, c, c + r2 - 0.01e-6]])
    m = get_material()
    sim = Simulation(
        pos, [r1, r2], m, ContactModel("linear"), H=np.eye(3) * 80e-6, periodic=[False] * 3
    )
    sim.run(1)
    m1, m2 = (m.density * 4 / 3 * math.pi * r**3 for r in (r1, r2))
    m_eff = m1 * m2 / (m1 + m2)
    k = 4 * m.stiffness_scaling * m.youngs_modulus * r1 * r2 / (r1 + r2)
    cn = 2 * XI * math.sqrt(m_eff * k)
    lam_k, lam_c = sim.spectral_lambda
    assert lam_k == pytest.approx(k / m_eff, rel=1e-9)
    assert lam_c == pytest.approx(cn / m_eff, rel=1e-9)
    w = math.sqrt(k / m_eff)
    assert sim.spectral_step() == pytest.approx(2 * (math.sqrt(1 + XI**2) - XI) / w, rel=1e-9)
    # on one contact the default safety (0.2 of 2/w) stays below the limit (0.445 of 2/w for xi =
    # 0.9):
    # the spectral bound does not bite and the step is that of critical_step
    assert sim.dt == pytest.approx(sim.safety * sim.critical_step(), rel=1e-12)


def test_wall_contact_closed_form():
    """A sphere pressed into the bottom plane of a die (HM): ``w^2 = k_w / m``, ``g = c_w / m`` with
    the
    Hertz wall stiffness ``k_w = 2 E*_w sqrt(r delta)``."""
    from multisinter.dem.scenes import _die_walls

    r, delta = 8e-6, 0.02e-6
    R = 30e-6
    pos = np.array([[R, R, r - delta]])
    m = get_material()
    sim = Simulation(
        pos,
        [r],
        m,
        ContactModel("hertz"),
        H=np.diag([2 * R, 2 * R, 4 * r]),
        periodic=[False] * 3,
        walls=_die_walls(R, 4 * r),
    )
    sim.run(1)
    mass = m.density * 4 / 3 * math.pi * r**3
    d = r - float(sim.pos[0, 2])  # the overlap after the step
    kw = 2 * m.E_star_wall * math.sqrt(r * d)
    lam_k, lam_c = sim.spectral_lambda
    assert lam_k == pytest.approx(kw / mass, rel=1e-9)
    assert lam_c == pytest.approx(2 * XI * math.sqrt(mass * kw) / mass, rel=1e-9)


# The packing is compressed to 0.64, the jamming point of frictionless monodisperse spheres, so
# its largest overlap depends on the trajectory: measured 0.045 / 0.063 / 0.038 / 0.075 / 0.036 /
# 0.062 / 0.027 / 0.048 r_eff on seeds 0-7 (mean 0.049, sd 0.017, mean + 3 sd 0.10) against the
# default limit 0.05. These tests are about stability, not the initial overlap: 0.15.
OVERLAP_LIMIT = 0.15


@pytest.fixture(scope="module")
def jammed():
    """A jammed periodic packing (LM, per-particle mass scaling: unequal masses and stiffnesses),
    its contacts loaded, and its normal stiffness and damping matrices assembled here in numpy."""
    pos, r, H = periodic_packing(120, seed=1, solid_fraction=0.64, relax_steps=500)
    sim = Simulation(
        pos,
        r,
        get_material(),
        ContactModel("linear"),
        H=H,
        periodic=[True] * 3,
        mass_scaling_mode="per_particle",
        overlap_limit=OVERLAP_LIMIT,
    )
    sim.run(20)
    n = len(r)
    Km = np.zeros((3 * n, 3 * n))
    Cm = np.zeros((3 * n, 3 * n))
    act = sim.kmc > 0
    for i, j, s, km in zip(sim.pi[act], sim.pj[act], sim.shift[act], sim.kmc[act]):
        m_eff = sim.mass[i] * sim.mass[j] / (sim.mass[i] + sim.mass[j])
        k = km * m_eff
        c = 2 * XI * math.sqrt(m_eff * k)
        l = sim.pos[j] - sim.pos[i] - sim.H @ s
        nn = np.outer(l, l) / (l @ l)
        for A, w in ((Km, k), (Cm, c)):
            for a, b, sign in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
                A[3 * a : 3 * a + 3, 3 * b : 3 * b + 3] += sign * w * nn
    assert act.sum() > 2 * n  # jammed: z > 4
    return sim, Km, Cm


def test_power_iteration_matches_dense_eigenvalues(jammed):
    """The kernel's estimates against numpy's dense symmetric eigenvalues of ``M^-1/2 A M^-1/2``.
    Power iteration converges from below (a Rayleigh quotient): after 3000 iterations it is within
    1e-3 (the spectrum's top is dense); it never exceeds the true value; and the estimate the run
    itself made (60 iterations on its first kernel call, 6 warm-started ones on each later call) is
    within 2 %."""
    sim, Km, Cm = jammed
    s = np.repeat(1 / np.sqrt(sim.mass), 3)
    lk = np.linalg.eigvalsh(s[:, None] * Km * s[None, :]).max()
    lc = np.linalg.eigvalsh(s[:, None] * Cm * s[None, :]).max()
    warm_k, warm_c = sim.spectral_lambda
    assert warm_k == pytest.approx(lk, rel=0.02) and warm_c == pytest.approx(lc, rel=0.02)
    xk, xc = sim.spectral_x0.copy(), sim.spectral_x0.copy()
    particles, cell, pairs, walls, laws, _ = sim.kernel_state()
    ek, ec = K.spectral_radii(particles, cell, pairs, walls, laws, xk, xc, 3000)
    assert ek == pytest.approx(lk, rel=1e-3) and ec == pytest.approx(lc, rel=1e-3)
    assert ek <= lk * (1 + 1e-9) and ec <= lc * (1 + 1e-9)
    # the caged modes: the assembly damps several times faster than its most damped single contact
    c_single = (2 * XI * np.sqrt(sim.kmc)).max()  # c / m_eff = 2 xi sqrt(k / m_eff)
    assert lc / c_single > 1.5


def _amplification_radius(M, Km, Cm, dt):
    """Spectral radius of one leap-frog step of ``M x'' = -K x - C v`` with the damping at the
    half-step velocity, on the state ``(x_n, v_{n-1/2})``."""
    Mi = 1.0 / np.repeat(M, 3)
    AK = Mi[:, None] * Km
    AC = Mi[:, None] * Cm
    eye = np.eye(len(Mi))
    A = np.block([[eye - dt * dt * AK, dt * (eye - dt * AC)], [-dt * AK, eye - dt * AC]])
    return np.abs(np.linalg.eigvals(A)).max()


def test_spectral_step_is_the_stability_limit_of_the_leapfrog(jammed):
    """``dt^2 lam_K + 2 dt lam_C = 4`` is exact for commuting ``K`` and ``C``. For the jammed
    packing
    (non-commuting: contact damping goes like sqrt(k m_eff)) the amplification matrix of the linear
    leap-frog has spectral radius 1 (rigid and neutral modes) up to 0.98 of it and grows above 1.02
    (its top eigenvalue crosses the unit circle within 2 %)."""
    sim, Km, Cm = jammed
    xk, xc = sim.spectral_x0.copy(), sim.spectral_x0.copy()
    particles, cell, pairs, walls, laws, _ = sim.kernel_state()
    lk, lc = K.spectral_radii(particles, cell, pairs, walls, laws, xk, xc, 3000)
    dts = (math.sqrt(lc * lc + 4 * lk) - lc) / lk
    assert _amplification_radius(sim.mass, Km, Cm, 0.98 * dts) < 1 + 1e-6
    assert _amplification_radius(sim.mass, Km, Cm, 1.02 * dts) > 1 + 1e-3
    # the adaptive step keeps SPECTRAL_FRACTION of it
    assert sim.dt <= SPECTRAL_FRACTION * dts * 1.03
