"""The bulk and shear viscosities and the sintering stress of a simple cubic lattice of equal
sintering spheres in closed form, against the identification (homogenization.identify) from RVE
runs of that lattice and against the table built from them (homogenization.table).

Closed form. A simple cubic lattice of spheres of radius ``r`` with spacings ``d_a`` (a = x, y,
z), one sphere and three contacts (one per axis) per cell of volume ``V = d_x d_y d_z``, Maxwell
contacts with normal forces only (tangential forces are off while sintering, SPEC 3.3). Every
sphere sees the same six neighbours, so the lattice deforms affinely (no fluctuations) and a
contact along ``a`` approaches at ``delta_a' = -D_aa d_a`` under the strain rate ``D``; an
off-diagonal ``D_ab`` moves its contacts tangentially only. In the viscous limit (the elastic
part ``N_M' / k`` of the approach below 2e-4 of it at the loads used here, module constants) the
contact force is ``N_a = eta_a delta_a' - F_s,a``, ``eta = pi a^4 / (8 D_eff)`` (Eq. 14), ``F_s``
of Eq. 17, and the Love-Weber stress (SPEC 7, tension positive) is

    sigma_aa = -N_a d_a / V = (eta_a d_a^2 D_aa + F_s,a d_a) / V,    sigma_ab = 0 (a != b).

For the cubic state (``d_a = d``, one neck ``a``): ``sigma = (eta / d) diag(D) + (F_s / d^2) I``,
so with the law ``sigma = 2 G D' + K tr(D) I + sigma_s I`` (SPEC 8)

    K = eta / (3 d),    sigma_s = F_s / d^2,    G = eta / (2 d)

for a deviatoric rate along the lattice axes (``D' = diag``), and ``G = 0`` for a shear
``D_ab`` in the lattice axes: the lattice has cubic symmetry, its response to a shear in its own
axes is not resisted by normal contacts. ``K + 4/3 G = eta / d`` is the closed-die (uniaxial
strain) viscosity of the cubic state. With the paper's neck law for equal spheres ``a^2 =
2 r_eff delta = r delta`` (SPEC 3.3) the cubic state is a function of the relative density
``rho = (4 pi / 3) r^3 / d^3`` alone: ``d = r (4 pi / (3 rho))^(1/3)``, ``delta = 2 r - d``.

Free sintering and hydrostatic runs stay cubic, so the identification's line ``sigma_m = K e_dot +
sigma_s`` through them at a density must give ``K`` and ``sigma_s`` above. A closed die keeps the
lateral spacing ``d_0`` and shortens ``d_z = V / d_0^2`` only, so at a density its axial necks are
larger than the cubic state's: the deviatoric run builds a fabric, and the ``G`` the
identification takes from it (``sigma_zz - sigma_s = (K + 4/3 G) e_dot``, its decision) is the
closed form of that path,

    G_cd = 3/4 [(p + sigma_s) eta_z d_z / (p d_0^2 + F_s,z) - K],

(``sigma_zz = -p``, ``e_dot = D_zz = -(p d_0^2 + F_s,z) / (eta_z d_z)``), which is
``eta / (2 d)`` at the cubic state the die starts from and grows above it as the fabric
develops: 10-11 times the cubic state's ``eta / (2 d)`` at the bins (printed; ``eta ~ delta^2``
and the die puts all the approach on one axis). The identification is checked against
``G_cd``; no deviatoric run reaches a bin in the cubic state, so ``eta / (2 d)`` itself is not
what a table from such runs holds.

The RVE runs use the implicit scheme (no inertia; the controlled stress met in every step), at
1400 degC from the 27-sphere lattice of spacing ``(2 - 1e-3) R``.
"""

import math

import numpy as np
import pytest
import xarray as xr

from multisinter.dem.material import K_BOLTZMANN, R_GAS, T_ROOM, T_SINTER, get_material
from multisinter.dem.simulation import ContactModel
from multisinter.homogenization.identify import identify_table
from multisinter.homogenization.rve import RVE, Control
from multisinter.homogenization.table import TableMaterial

R = 10e-6
N = 3  # lattice cells per side
OVERLAP0 = 1e-3  # initial overlap / R
P_LOW, P_HIGH = 0.5e6, 2.0e6  # hydrostatic levels [Pa], 3x and 11x the sintering stress F_s/d^2
P_DIE = 1.0e6  # closed die [Pa]
RHO_END = 0.58
# the bins: from past the switch transient (the free pair's neck is ratcheted at its start until
# the overlap has recovered, up to rho ~ 0.526) to below the runs' end
BINS = np.round(np.arange(0.535, 0.5751, 0.0025), 6)


def _D_eff(m, T):
    return (m.D0_gb * math.exp(-m.dH_gb / (R_GAS * T)) * m.gb_width * m.atomic_volume) / (
        K_BOLTZMANN * T
    )


def _contact(m, T, delta):
    """``eta`` and ``F_s`` of a contact of overlap ``delta`` between spheres of radius ``r(T)``
    (law "paper": ``a^2 = r delta``)."""
    r = R * (1 + m.thermal_expansion * (T - T_ROOM))
    psi2 = 0.5 * math.radians(m.dihedral_angle_deg)
    a = np.sqrt(r * delta)
    eta = math.pi * a**4 / (8 * _D_eff(m, T))
    Fs = math.pi * m.surface_energy * (4 * (r / 2) * (1 - math.cos(psi2)) + a * math.sin(psi2))
    return eta, Fs


def closed_form(m, rho, T):
    """``K``, ``G`` (axial deviatoric) [Pa s], ``sigma_s`` [Pa] of the cubic state at ``rho``."""
    r = R * (1 + m.thermal_expansion * (T - T_ROOM))
    d = r * (4 * math.pi / (3 * np.asarray(rho))) ** (1 / 3)
    eta, Fs = _contact(m, T, 2 * r - d)
    return eta / (3 * d), eta / (2 * d), Fs / d**2


def closed_form_die(m, rho, T, p):
    """``G_cd`` of the closed die at ``p`` (module docstring) and its axial rate ``D_zz`` [1/s]."""
    r = R * (1 + m.thermal_expansion * (T - T_ROOM))
    d0 = (2 - OVERLAP0) * r
    dz = (4 * math.pi / 3) * r**3 / np.asarray(rho) / d0**2
    eta_z, Fs_z = _contact(m, T, 2 * r - dz)
    K, _, ss = closed_form(m, rho, T)
    G_cd = 0.75 * ((p + ss) * eta_z * dz / (p * d0**2 + Fs_z) - K)
    return G_cd, -(p * d0**2 + Fs_z) / (eta_z * dz)


def _lattice(m):
    d0 = (2 - OVERLAP0) * R
    g = (np.arange(N) + 0.5) * d0
    pos = np.array([[x, y, z] for x in g for y in g for z in g])
    rve = RVE(
        pos, [R] * len(pos), np.eye(3) * N * d0, m, ContactModel("hertz"), integrator="implicit"
    )
    rve.set_temperature(T_SINTER)
    return rve


def _run(m, control, t_end, n=160):
    """One lattice run under ``control`` to ``t_end`` [s], recorded at ``t_end (k / n)^3``: about
    evenly in density (the approach grows as ``t^(1/3)``, the density with it). Each record is a
    :meth:`RVE.run` of its own interval (its stress the average over the interval, its strain rate
    the cell's over it), concatenated into one run as one call would record it."""
    rve = _lattice(m)
    times = t_end * (np.arange(n + 1) / n) ** 3
    parts = [rve.run(control, duration=b - a, n_output=1) for a, b in zip(times[:-1], times[1:])]
    ds = xr.concat(parts, dim="time", combine_attrs="override")
    ds.attrs["label"] = "fit"
    return ds


@pytest.fixture(scope="module")
def runs():
    """Free sintering, hydrostatic at two levels and a closed die, from rho = 0.524 to past the
    last bin (durations from rho 0.58 reached at 4700, 1360, 430 and 17 600 s)."""
    m = get_material()
    out = [
        _run(m, Control.free_sintering(), 4800.0),
        _run(m, Control.hydrostatic(P_LOW), 1400.0),
        _run(m, Control.hydrostatic(P_HIGH), 450.0),
        _run(m, Control.closed_die(P_DIE), 18000.0),
    ]
    for ds in out:
        assert ds.relative_density.values[-1] > BINS[-1] + 0.002
    return m, out


@pytest.fixture(scope="module")
def table(runs):
    m, out = runs
    return identify_table(out, density_bins=BINS)


def test_identification_recovers_the_closed_form(runs, table):
    """K and sigma_s at every bin against the cubic state's closed form, G against the closed
    die's, within 3e-3: measured 7e-4, 6e-4 and 4e-4 with 160 records per run (1e-2, 2e-3 and
    1e-3 with 80, 1e-2 with 40: the error is that of averaging each record over its interval,
    second order in the record spacing; the implicit step is not its source, tol_neck 0.0125 for
    0.05 changes it by 15 %); 3e-3 is 4x the measured error."""
    m, _ = runs
    t = table.sel(temperature=T_SINTER)
    rho = t.relative_density.values
    np.testing.assert_array_equal(rho, BINS)  # every bin identified
    K, G, ss = closed_form(m, rho, T_SINTER)
    G_cd, _ = closed_form_die(m, rho, T_SINTER, P_DIE)
    err = {
        "K": np.abs(t.bulk_viscosity.values / K - 1),
        "sigma_s": np.abs(t.sintering_stress.values / ss - 1),
        "G": np.abs(t.shear_viscosity.values / G_cd - 1),
    }
    print({k: f"{v.max():.2e}" for k, v in err.items()})
    print("G_cd / G of the cubic state", np.round(G_cd / G, 3))
    for k, v in err.items():
        assert v.max() < 3e-3, k


def _interpolation_error(f, lo, hi, mid):
    """The error of interpolating ``f`` (positive) linearly in ``ln f`` between ``lo`` and ``hi``
    at ``mid``, relative: the table's own interpolation (homogenization.table) applied to the
    closed form."""
    w = (mid - lo) / (hi - lo)
    return np.abs(np.exp((1 - w) * np.log(f(lo)) + w * np.log(f(hi))) / f(mid) - 1)


def test_table_reproduces_the_closed_form(runs, table):
    """The table (TableMaterial) between its bins at the reference temperature: K, sigma_s against
    the cubic state's closed form, G against the closed die's, the closed-die densification rate
    against the lattice's, each within the identification's 3e-3 (above) plus the closed form's own
    interpolation error between the bins (computed here from the closed form: up to 1e-2 for K
    and G at the lowest bins, 1e-4 for sigma_s).
    100 K below: K and G scaled by D_eff(T_ref) / D_eff(T) (SPEC 8) against the closed form at that
    temperature, whose smaller spheres (thermal contraction) make K ~ r^3 and sigma_s ~ 1 / r differ
    from that scaling by 0.35 % and 0.1 %: within 1 % (the 3e-3 above plus that offset, with a
    margin of 3e-3)."""
    m, _ = runs
    mat = TableMaterial(table)
    lo, hi = BINS[:-1], BINS[1:]
    mid = 0.5 * (lo + hi)
    lv = mat.viscous_coefficients(mid, T_SINTER)
    K, G, ss = closed_form(m, mid, T_SINTER)
    G_cd, rate = closed_form_die(m, mid, T_SINTER, P_DIE)

    def interp(k):
        return lambda x: closed_form(m, x, T_SINTER)[k]

    e_K = _interpolation_error(interp(0), lo, hi, mid)
    e_s = np.abs((closed_form(m, lo, T_SINTER)[2] + closed_form(m, hi, T_SINTER)[2]) / 2 / ss - 1)
    e_G = _interpolation_error(lambda x: closed_form_die(m, x, T_SINTER, P_DIE)[0], lo, hi, mid)
    err_K = np.abs(lv.bulk_viscosity / K - 1)
    err_s = np.abs(lv.sintering_stress / ss - 1)
    err_G = np.abs(lv.shear_viscosity / G_cd - 1)
    err_r = np.abs(lv.closed_die_strain_rate(P_DIE) / rate - 1)
    print(
        f"between bins: K {err_K.max():.2e} (interpolation {e_K.max():.1e}), sigma_s "
        f"{err_s.max():.2e} ({e_s.max():.1e}), G {err_G.max():.2e} ({e_G.max():.1e}), closed-die "
        f"rate {err_r.max():.2e}"
    )
    assert np.all(err_K < 3e-3 + e_K)
    assert np.all(err_s < 3e-3 + e_s)
    assert np.all(err_G < 3e-3 + e_G)
    assert np.all(err_r < 3e-3 + e_G + e_K)
    # 100 K below the reference temperature (a table temperature: no interpolation in T)
    T2 = T_SINTER - 100.0
    assert np.any(np.isclose(table.temperature.values, T2))
    lv2 = mat.viscous_coefficients(BINS, T2)
    K2, G2, ss2 = closed_form(m, BINS, T2)
    G2_cd, _ = closed_form_die(m, BINS, T2, P_DIE)
    e2 = {
        "K": np.abs(lv2.bulk_viscosity / K2 - 1).max(),
        "sigma_s": np.abs(lv2.sintering_stress / ss2 - 1).max(),
        "G": np.abs(lv2.shear_viscosity / G2_cd - 1).max(),
    }
    print("100 K below:", {k: f"{v:.2e}" for k, v in e2.items()})
    assert max(e2.values()) < 1e-2
    # not a trivial check: over those 100 K the closed form's viscosities grow by a factor 2.2
    assert np.all(K2 / closed_form(m, BINS, T_SINTER)[0] > 2)


@pytest.mark.xfail(
    strict=True,
    reason="RVE.run with final_density and no duration moves to the next density mark once per "
    "record: an implicit step that crosses several marks runs past final_density "
    "(homogenization/rve.py; this lattice ends at 0.7575, the neck cap)",
)
def test_a_density_target_stops_the_run_there():
    """``RVE.run(final_density=0.58)`` without a duration stops at that density: the last record
    at most 0.005 above it. The lattice's implicit steps change the density by about 5e-4 per
    record of the duration-driven runs above (160 records from 0.524 to 0.60), so 0.005 is ten
    such steps."""
    ds = _lattice(get_material()).run(Control.free_sintering(), final_density=0.58, n_output=120)
    rho_end = float(ds.relative_density.values[-1])
    assert 0.58 <= rho_end <= 0.585
