"""The die model against any MaterialPoint backing (not only Olevsky), and bad material values."""

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp
from scipy.interpolate import CubicSpline

from multisinter.dem.schedule import Stage
from multisinter.fem import DieConfig, MaterialError, run_die
from multisinter.homogenization.material_point import (
    CompactionTangent,
    LinearViscous,
    MaterialPointBase,
    ProcessSchedule,
)

R_GAS = 8.314462618


class TabulatedMaterial(MaterialPointBase):
    """A table-backed material point built only on the MaterialPoint protocol: coefficients on a
    density grid, interpolated by cubic splines in log space, one Arrhenius factor for the
    viscosities (SPEC 8: K, G ~ 1/D_eff(T), sigma_s T-independent). The laws are made up (not
    Olevsky): the FE model must not care."""

    name = "tabulated-test"

    def __init__(self):
        self.rho = np.linspace(0.5, 0.999, 60)
        self.log_G = np.log(2.5e10 * self.rho**3)
        self.log_K = np.log(2.5e10 * self.rho**4 / (1.0 - self.rho))
        self.log_s = np.log(2e5 * self.rho**1.5)
        self.log_M = np.log(
            4e7 * self.rho / (1.0 - self.rho) ** 2
        )  # closed-die constrained modulus
        self.k0 = 0.35
        # smooth in rho: a piecewise-linear (kinked) table costs the explicit RK its order at
        # every node it crosses (60 nodes, rtol 1e-7: 4.8e-6 against the ODE instead of 3e-7)
        self._splines = {}

    def _at(self, table, rho):
        key = id(table)
        if key not in self._splines:
            self._splines[key] = CubicSpline(self.rho, table)
        return np.exp(self._splines[key](np.asarray(rho, float)))

    def viscous_coefficients(self, relative_density, temperature):
        a = np.exp(150e3 / R_GAS * (1.0 / np.asarray(temperature, float) - 1.0 / 1673.15))
        return LinearViscous(
            a * self._at(self.log_G, relative_density),
            a * self._at(self.log_K, relative_density),
            self._at(self.log_s, relative_density),
        )

    def compaction_tangent(self, relative_density, temperature=None):
        M = self._at(self.log_M, relative_density)
        return CompactionTangent(M * (1 - self.k0) / 2, M * (1 + 2 * self.k0) / 3)

    def attrs(self):
        return {"material_point": self.name, "k0": self.k0}


def closed_die_ode(material, schedule, compaction_stages, rho0, times):
    """Closed-die density history from the material's own calls only.

    Compaction: d sigma_zz = (K_t + 4/3 G_t) d eps_zz, sigma_zz = -p, d eps_zz = -d rho / rho
    => d rho/dt = rho dp/dt / (K_t + 4/3 G_t). Viscous: sigma_zz = (4/3 G + K) e + sigma_s = -p
    => d rho/dt = -rho e = rho (p + sigma_s) / (4/3 G + K).
    """
    b = schedule.boundaries
    out = np.full_like(times, np.nan)
    rho = rho0
    for k, st in enumerate(schedule.stages):
        if st.name in compaction_stages:
            pdot = (st.p_end - st.p_start) / st.duration

            def f(t, y):
                c = material.compaction_tangent(y[0], schedule.temperature(t))
                return [y[0] * pdot / (c.bulk_modulus + 4 / 3 * c.shear_modulus)]
        else:

            def f(t, y):
                c = material.viscous_coefficients(y[0], schedule.temperature(t))
                return [-y[0] * float(c.closed_die_strain_rate(schedule.pressure(t)))]

        sol = solve_ivp(
            f, (b[k], b[k + 1]), [rho], method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True
        )
        sel = (times >= b[k]) & (times <= b[k + 1])
        out[sel] = sol.sol(times[sel])[0]
        rho = sol.y[0, -1]
    return out


def test_any_material_point_frictionless_matches_its_own_closed_die_response():
    """A five-stage protocol (heating and cooling ramps exercise the temperature argument) with a
    table-backed material that is not Olevsky. Tolerance 1e-6 (the issue's); dp54 at rtol 1e-7
    gives 3e-7 on the full SPEC 6 protocol."""
    mat = TabulatedMaterial()
    s = ProcessSchedule(
        (
            Stage("loading", 60.0, 293.15, 293.15, 0.0, 30e6),
            Stage("heating", 300.0, 1473.15, 1673.15, 30e6, 30e6),
            Stage("sintering", 600.0, 1673.15, 1673.15, 30e6, 30e6),
            Stage("cooling", 300.0, 1673.15, 1473.15, 30e6, 30e6),
            Stage("unloading", 60.0, 1373.15, 1373.15, 30e6, 0.0),
        )
    )
    ds = run_die(mat, s, DieConfig(nr=2, nz=1, rtol=1e-7))
    ref = closed_die_ode(mat, s, ("loading",), 0.6, ds.time.values)
    err = np.abs(ds.mean_relative_density.values - ref).max()
    assert err < 1e-6, err
    assert np.ptp(ds.relative_density.values, axis=1).max() < 1e-10
    assert ds.attrs["material_point"] == "tabulated-test"
    assert 0.7 < ds.mean_relative_density.values[-1] < 0.999
    assert np.abs(ds.mass.values / ds.mass.values[0] - 1).max() < 1e-10


def test_any_material_point_with_friction_balances_forces():
    mat = TabulatedMaterial()
    s = ProcessSchedule(
        (
            Stage("loading", 60.0, 293.15, 293.15, 0.0, 30e6),
            Stage("sintering", 120.0, 1673.15, 1673.15, 30e6, 30e6),
        )
    )
    ds = run_die(mat, s, DieConfig(nr=4, nz=2, wall_friction=0.3, rtol=1e-3))
    F = ds.punch_force.values[1:]
    assert (
        np.max(np.abs(F - ds.bottom_force.values[1:] - ds.wall_friction_force.values[1:]) / F)
        < 1e-6
    )
    assert ds.wall_friction_force.values[-1] > 0.02 * F[-1]


class Broken(TabulatedMaterial):
    """One coefficient goes bad above relative density ``at``."""

    def __init__(self, what, at):
        super().__init__()
        self.what, self.at = what, at

    def _bad(self, rho, good, bad_value):
        return np.where(np.asarray(rho) > self.at, bad_value, good)

    def viscous_coefficients(self, relative_density, temperature):
        c = super().viscous_coefficients(relative_density, temperature)
        G, K, s = c.shear_viscosity, c.bulk_viscosity, c.sintering_stress
        if self.what == "K":
            K = self._bad(relative_density, K, 0.0)
        if self.what == "sigma_s":
            s = self._bad(relative_density, s, np.nan)
        return LinearViscous(G, K, s)

    def compaction_tangent(self, relative_density, temperature=None):
        c = super().compaction_tangent(relative_density, temperature)
        G = (
            self._bad(relative_density, c.shear_modulus, -1e6)
            if self.what == "G_t"
            else c.shear_modulus
        )
        return CompactionTangent(G, c.bulk_modulus)


@pytest.mark.parametrize(
    "what,at,match,stage",
    [
        ("K", 0.75, "non-positive or non-finite bulk viscosity K", "sintering"),
        ("sigma_s", 0.75, "non-finite sintering stress", "sintering"),
        ("G_t", 0.615, "non-positive or non-finite compaction shear modulus G_t", "loading"),
    ],
)
def test_bad_material_value_names_what_where_when_and_writes_the_last_good_state(
    tmp_path, what, at, match, stage
):
    path = tmp_path / "last.nc"
    s = ProcessSchedule(
        (
            Stage("loading", 60.0, 293.15, 293.15, 0.0, 30e6),
            Stage("sintering", 900.0, 1673.15, 1673.15, 30e6, 30e6),
        )
    )
    with pytest.raises(MaterialError, match=match) as info:
        run_die(Broken(what, at), s, DieConfig(nr=2, nz=1, last_good_path=str(path)))
    msg = str(info.value)
    assert f"({stage} stage)" in msg and "element" in msg and "relative density" in msg
    assert "last good state: t = " in msg and str(path) in msg
    assert info.value.time is not None and info.value.last_good_path == str(path)
    ds = xr.open_dataset(path)
    assert "failed" in ds.attrs["status"] and ds.time.values[-1] <= info.value.time
    # the last good state is on the good side of the threshold (cell means below it)
    assert ds.relative_density.values[-1].max() <= at + 1e-2
    ds.close()


def test_bad_initial_state_says_nothing_was_written():
    s = ProcessSchedule((Stage("sintering", 100.0, 1673.15, 1673.15, 30e6, 30e6),))
    with pytest.raises(MaterialError, match="bulk viscosity K.*no state to write") as info:
        run_die(Broken("K", 0.5), s, DieConfig(nr=2, nz=1))
    assert info.value.last_good_path is None and info.value.time == 0.0
