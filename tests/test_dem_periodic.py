"""Periodic cell: neighbour list, history transfer, Love-Weber stress against the energy derivative,
affine deformation, determinism across thread counts."""

import math

import numba
import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.neighbors import build_neighbor_list, transfer_history
from multisinter.dem.scenes import periodic, periodic_packing
from multisinter.dem.simulation import ContactModel, Simulation


@pytest.fixture(scope="module")
def packing():
    # a jammed frictionless packing slightly above random close packing: it carries pressure
    return periodic_packing(
        250,
        seed=3,
        distribution="uniform",
        r_min=8e-6,
        r_max=12e-6,
        solid_fraction=0.64,
        relax_steps=3000,
    )


def _brute_pairs(pos, radius, H, skin):
    Hinv = np.linalg.inv(H)
    out = set()
    n = len(radius)
    for i in range(n):
        d = pos[i + 1 :] - pos[i]
        s = d @ Hinv.T
        s -= np.floor(s + 0.5)
        l = s @ H.T
        dist = np.linalg.norm(l, axis=1)
        for k in np.nonzero(dist < radius[i] + radius[i + 1 :] + skin)[0]:
            out.add((i, i + 1 + k))
    return out


def test_cell_list_matches_brute_force_in_sheared_cell():
    rng = np.random.default_rng(0)
    n = 400
    H = np.array([[100e-6, 30e-6, 0.0], [0.0, 95e-6, 10e-6], [0.0, 0.0, 110e-6]])
    s = rng.random((n, 3))
    pos = s @ H.T
    radius = rng.uniform(3e-6, 6e-6, n)
    skin = 1.5e-6
    pi, pj, shift = build_neighbor_list(pos, radius, H, [True] * 3, skin)
    got = set(zip(pi.tolist(), pj.tolist()))
    assert got == _brute_pairs(pos, radius, H, skin)
    keys = pi * n + pj
    assert np.all(np.diff(keys) > 0)  # sorted by pair key
    l = pos[pj] - pos[pi] - shift @ H.T
    assert np.all(np.linalg.norm(l, axis=1) < radius[pi] + radius[pj] + skin + 1e-18)


def test_history_follows_pair_keys():
    old_i, old_j = np.array([0, 0, 2, 5]), np.array([1, 3, 4, 6])
    hist = np.arange(12, dtype=float).reshape(4, 3)
    new_i, new_j = np.array([0, 1, 2, 5, 5]), np.array([3, 2, 4, 6, 7])
    h = transfer_history(old_i, old_j, hist, new_i, new_j, 10)
    np.testing.assert_array_equal(h, [[3, 4, 5], [0, 0, 0], [6, 7, 8], [9, 10, 11], [0, 0, 0]])


def _hertz_energy(pos, radius, H, E_star):
    U = 0.0
    Hinv = np.linalg.inv(H)
    for i in range(len(radius)):
        d = pos[i + 1 :] - pos[i]
        s = d @ Hinv.T
        s -= np.floor(s + 0.5)
        l = s @ H.T
        dist = np.linalg.norm(l, axis=1)
        rs = radius[i] + radius[i + 1 :]
        ov = rs - dist
        k = ov > 0
        r_eff = radius[i] * radius[i + 1 :][k] / rs[k]
        U += np.sum(8 / 15 * E_star * np.sqrt(r_eff) * ov[k] ** 2.5)
    return U


def test_love_weber_equals_energy_derivative(packing):
    """For elastic central forces the Love-Weber stress is the derivative of the stored energy with
    respect to an affine strain of cell and particles: sigma_ab = (1/V) dU/d eps_ab (independent
    check)."""
    pos, radius, H = packing
    m = get_material(friction=0.0, damping_ratio=0.0)
    sim = Simulation(pos, radius, m, ContactModel("hertz"), H=H, periodic=[True] * 3)
    x0, H0 = sim.pos.copy(), sim.H.copy()
    sim.run(1)  # forces (and the Love-Weber sum) are evaluated at x0
    sigma = sim.love_weber(abs(np.linalg.det(H0)))
    assert -np.trace(sigma) / 3 > 1e5  # the packing is loaded
    V = abs(np.linalg.det(H0))
    h = 1e-7
    fd = np.zeros((3, 3))
    for a in range(3):
        for b in range(3):
            E = np.zeros((3, 3))
            E[a, b] = h
            Up = _hertz_energy(x0 @ (np.eye(3) + E).T, radius, (np.eye(3) + E) @ H0, m.E_star)
            Um = _hertz_energy(x0 @ (np.eye(3) - E).T, radius, (np.eye(3) - E) @ H0, m.E_star)
            fd[a, b] = (Up - Um) / (2 * h) / V
    # the derivative w.r.t. displacement gradient is the (non-symmetric form of the) virial
    scale = np.abs(np.trace(sigma)) / 3
    assert np.max(np.abs(sigma - fd)) < 1e-5 * scale
    assert np.max(np.abs(sigma - sigma.T)) < 1e-9 * scale
    assert sim.elastic_energy == pytest.approx(_hertz_energy(x0, radius, H0, m.E_star), rel=1e-10)


def test_affine_compression_and_stress_response(packing):
    pos, radius, H = packing
    L = np.diag([0.0, 0.0, -2e3])
    ds = periodic(
        get_material(),
        ContactModel("hertz"),
        positions=pos,
        radii=radius,
        H=H,
        strain_rate=L,
        strain=0.004,
        n_output=8,
    )
    Hzz = ds.cell.values[:, 2, 2]
    t = ds.time.values
    # forward-Euler affine update: H_zz(t) = H_zz(0) (1 + L dt)^n -> exp(L t) to O(L^2 t dt)
    np.testing.assert_allclose(Hzz, Hzz[0] * np.exp(-2e3 * (t - t[0])), rtol=1e-6)
    np.testing.assert_allclose(ds.cell.values[:, 0, 0], H[0, 0], rtol=1e-12)
    # uniaxial compression: the axial stress grows more compressive, lateral stresses follow
    s = ds.stress.values
    assert s[-1, 2, 2] < 1.5 * s[0, 2, 2]
    assert s[-1, 2, 2] < s[-1, 0, 0]
    # mass over cell volume: the density follows the cell height exactly
    assert ds.relative_density.values[-1] == pytest.approx(
        ds.relative_density.values[0] * Hzz[0] / Hzz[-1], rel=1e-12
    )
    assert Hzz[0] / Hzz[-1] == pytest.approx(math.exp(0.004), rel=1e-4)
    assert ds.stress.attrs["units"] == "Pa"


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs two numba threads")
def test_same_result_on_one_and_two_threads(packing, monkeypatch):
    from multisinter.dem import simulation

    monkeypatch.setattr(
        simulation.THREADS, "mode", "fixed"
    )  # two threads even on a loaded host (dem.threads)
    pos, radius, H = packing
    out = []
    for th in (1, 2, 1):
        numba.set_num_threads(th)
        sim = Simulation(
            pos, radius, get_material(), ContactModel("hertz"), H=H, periodic=[True] * 3
        )
        sim.set_velocity_gradient(np.diag([1e3, -1e3, 0.0]))
        sim.run(800)
        out.append((sim.pos.copy(), sim.vel.copy(), sim.hist.copy()))
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)
    for a, b in zip(out[0], out[1]):
        np.testing.assert_array_equal(a, b)
    for a, b in zip(out[0], out[2]):
        np.testing.assert_array_equal(a, b)


def test_thin_periodic_cell_is_rejected():
    # interaction range 2 r + skin = 6.16 um, cell 12 um < 2 x 6.16 um: minimum image would be
    # ambiguous
    pos = np.array([[3e-6, 3e-6, 3e-6], [9e-6, 3e-6, 3e-6]])
    with pytest.raises(ValueError, match="periodic cell width"):
        Simulation(
            pos,
            [2.8e-6, 2.8e-6],
            get_material(),
            ContactModel(),
            H=np.eye(3) * 12e-6,
            periodic=[True] * 3,
        )


def test_history_survives_rebuilds_skin_invariance(packing):
    """Friction history is carried across neighbour-list rebuilds by pair key: a run that rebuilds
    often (tiny skin) and one that never rebuilds give the same trajectory up to the round-off of
    re-wrapping positions into the cell (a lost tangential force would change positions by O(1e-9
    m))."""
    pos, radius, H = packing
    res = []
    for skin in (0.005 * radius.min(), 0.4 * radius.min()):
        sim = Simulation(
            pos,
            radius,
            get_material(friction=0.3),
            ContactModel("hertz"),
            H=H,
            periodic=[True] * 3,
            skin=skin,
            dt=2e-9,
        )
        sim.set_velocity_gradient(np.array([[0, 1e4, 0], [0, 0, 0], [0, 0, 0]]))  # simple shear
        sim.run(600)
        res.append((sim.rebuilds, sim.pos.copy(), sim.omega.copy(), sim.H.copy()))
    assert res[0][0] >= 10 * res[1][0]
    np.testing.assert_array_equal(
        res[0][3], res[1][3]
    )  # the cell moves by the imposed gradient alone
    L, Hs = H[0, 0], res[0][3]
    # same particle, possibly wrapped differently: by whole columns of the sheared cell (wrapped
    # across y, a particle shifts by H[:, 1], which carries the shear H[0, 1] = 1.2e-2 L here)
    s = np.linalg.solve(Hs, (res[0][1] - res[1][1]).T).T
    d = (s - np.round(s)) @ Hs.T
    assert np.max(np.abs(d)) < 1e-12 * L
    np.testing.assert_allclose(res[0][2], res[1][2], rtol=1e-7, atol=1e-9 * np.abs(res[1][2]).max())


def test_mass_scaling_stretches_the_critical_step(packing):
    pos, radius, H = packing
    dts = [
        Simulation(
            pos,
            radius,
            get_material(),
            ContactModel("linear"),
            H=H,
            periodic=[True] * 3,
            mass_scaling=s,
        ).dt
        for s in (1.0, 4.0)
    ]
    assert dts[1] / dts[0] == pytest.approx(2.0, rel=1e-12)
