"""Olevsky material point (SPEC 8) and the material-point interface."""

import numpy as np
import pytest

from multisinter.dem import get_material
from multisinter.dem.schedule import Stage
from multisinter.homogenization.material_point import (
    COMPACTION,
    VISCOUS,
    MaterialPoint,
    MaterialState,
    ProcessSchedule,
)
from multisinter.homogenization.olevsky import OlevskyMaterial


def test_coefficients_match_the_closed_form():
    m = OlevskyMaterial(eta0_ref=1e11, T_ref=1673.15, particle_radius=7.5e-6)
    rho = np.array([0.6, 0.8, 0.95])
    th = 1.0 - rho
    c = m.viscous_coefficients(rho, 1673.15)
    # at T_ref eta0 = eta0_ref exactly, so these are the printed formulas of SPEC 8 (round-off only)
    np.testing.assert_allclose(c.shear_viscosity, 1e11 * (1 - th) ** 2, rtol=1e-14)
    np.testing.assert_allclose(c.bulk_viscosity, 4 / 3 * 1e11 * (1 - th) ** 3 / th, rtol=1e-14)
    np.testing.assert_allclose(c.sintering_stress, 3 * 1.57 / 7.5e-6 * (1 - th) ** 2, rtol=1e-14)
    assert isinstance(m, MaterialPoint)


def test_eta0_follows_the_grain_boundary_diffusivity():
    # eta0 ~ 1/D_eff(T) (SPEC 8): the ratio between two temperatures is D_eff(T2)/D_eff(T1)
    mat = get_material()
    m = OlevskyMaterial(material=mat)
    T1, T2 = 1273.15, 1673.15
    assert m.eta0(T1) / m.eta0(T2) == pytest.approx(mat.D_eff(T2) / mat.D_eff(T1), rel=1e-12)
    assert OlevskyMaterial(arrhenius=False).eta0(500.0) == pytest.approx(2e10, rel=0)


def test_update_closed_die_viscous_and_density():
    m = OlevskyMaterial()
    rho = np.full((2, 3), 0.7)
    c = m.viscous_coefficients(rho, 1673.15)
    ezz = c.closed_die_strain_rate(30e6)
    D = np.zeros((2, 3, 3, 3))
    D[..., 1, 1] = ezz
    stress, new = m.update(MaterialState.initial(rho), 1673.15, D, 2.0, VISCOUS)
    np.testing.assert_allclose(stress[..., 1, 1], -30e6, rtol=1e-13)
    # lateral stress: sigma_rr = -2/3 G ezz*... = (K - 2/3 G) ezz + sigma_s
    np.testing.assert_allclose(
        stress[..., 0, 0],
        (c.bulk_viscosity - 2 / 3 * c.shear_viscosity) * ezz + c.sintering_stress,
        rtol=1e-13,
    )
    np.testing.assert_allclose(new.relative_density, 0.7 * np.exp(-ezz * 2.0), rtol=1e-15)


def test_compaction_tangent_reproduces_heckel_in_a_closed_die():
    m = OlevskyMaterial(heckel_coefficient=5e-9, lateral_stress_ratio=0.4)
    rho = np.array([0.6, 0.7])
    t = m.compaction_tangent(rho)
    M = t.bulk_modulus + 4 / 3 * t.shear_modulus
    lam = t.bulk_modulus - 2 / 3 * t.shear_modulus
    np.testing.assert_allclose(M, rho / (5e-9 * (1 - rho)), rtol=1e-14)
    np.testing.assert_allclose(lam / M, 0.4, rtol=1e-14)
    # integrate the incremental update along a closed-die path to 30 MPa: Heckel density, k0 ratio
    st = MaterialState.initial(np.array(0.6))
    n = 4000
    for _ in range(n):
        M = float(
            np.sum(m.compaction_tangent(st.relative_density).bulk_modulus)
            + 4 / 3 * m.compaction_tangent(st.relative_density).shear_modulus
        )
        D = np.zeros((3, 3))
        D[1, 1] = -(30e6 / n) / M
        _, st = m.update(st, 293.15, D, 1.0, COMPACTION)
    # first-order (forward Euler) path: error ~ (d rho)/n, well below 1e-5
    assert float(st.relative_density) == pytest.approx(m.closed_die_density(30e6, 0.6), abs=1e-5)
    assert st.stress[1, 1] == pytest.approx(-30e6, rel=1e-12)
    assert st.stress[0, 0] / st.stress[1, 1] == pytest.approx(0.4, rel=1e-12)
    assert m.closed_die_axial_stress(m.closed_die_density(30e6, 0.6), 0.6) == pytest.approx(
        30e6, rel=1e-12
    )


@pytest.mark.parametrize("rho", [0.0, 1.0, -0.1, 1.2, np.nan])
def test_non_physical_density_is_rejected(rho):
    with pytest.raises(ValueError, match="relative_density"):
        OlevskyMaterial().viscous_coefficients(np.array([0.5, rho]), 1500.0)


@pytest.mark.parametrize("T", [0.0, -10.0, np.inf])
def test_non_physical_temperature_is_rejected(T):
    with pytest.raises(ValueError, match="temperature"):
        OlevskyMaterial().viscous_coefficients(0.7, T)


def test_bad_parameters_and_step():
    with pytest.raises(ValueError, match="eta0_ref"):
        OlevskyMaterial(eta0_ref=0.0)
    with pytest.raises(ValueError, match="lateral_stress_ratio"):
        OlevskyMaterial(lateral_stress_ratio=1.0)
    with pytest.raises(ValueError, match="dt"):
        OlevskyMaterial().update(MaterialState.initial(0.7), 1500.0, np.zeros((3, 3)), 0.0)
    with pytest.raises(ValueError, match="regime"):
        OlevskyMaterial().update(
            MaterialState.initial(0.7), 1500.0, np.zeros((3, 3)), 1.0, "plastic"
        )
    # a step that would take the density past 1 names the step
    D = -np.eye(3)
    with pytest.raises(ValueError, match="after the step"):
        OlevskyMaterial().update(MaterialState.initial(0.9), 1500.0, D, 1.0)


def test_schedule_is_reexported():
    assert ProcessSchedule.hot_pressing().names[0] == "loading"


# -- the helpers of homogenization.olevsky: parameters, table, closed-die history ---------------
def test_olevsky_from_params_takes_the_law_keys_and_the_material():
    from dataclasses import fields

    from multisinter.homogenization.olevsky import OLEVSKY_KEYS, olevsky_from_params

    # the keys a workflow may set are the law's own fields
    assert set(OLEVSKY_KEYS) == {f.name for f in fields(OlevskyMaterial)} - {"material", "name"}
    m = olevsky_from_params(
        {"eta0_ref": 3e10, "arrhenius": False, "not_a_key": 1},
        {"preset": "NiAl", "surface_energy": 2.0},
    )
    assert m.eta0_ref == 3e10 and m.arrhenius is False and m.material.surface_energy == 2.0
    assert olevsky_from_params() == OlevskyMaterial()  # defaults: the NiAl preset


def test_olevsky_table_is_the_closed_form_on_its_grid():
    from multisinter.homogenization.olevsky import olevsky_table

    eta, r0, gamma, kH, rho0 = 4e10, 5e-6, 1.57, 5e-9, 0.6
    rho = np.array([0.55, 0.6, 0.7, 0.9])
    t = olevsky_table(
        {"eta0_ref": eta, "arrhenius": False, "particle_radius": r0},
        None,
        rho0,
        rho,
        [1500.0, 1600.0],
    )
    th = (1 - rho)[:, None]
    # SPEC 8 as printed (theta the porosity); one formula evaluated two ways: round-off only
    np.testing.assert_allclose(
        t["shear_viscosity"].values, eta * (1 - th) ** 2 * np.ones((1, 2)), rtol=1e-14
    )
    np.testing.assert_allclose(
        t["bulk_viscosity"].values, 4 / 3 * eta * (1 - th) ** 3 / th * np.ones((1, 2)), rtol=1e-14
    )
    np.testing.assert_allclose(
        t["sintering_stress"].values, 3 * gamma / r0 * (1 - th) ** 2 * np.ones((1, 2)), rtol=1e-14
    )
    # Heckel above the fill, 0 at and below it
    heckel = np.where(rho > rho0, np.log((1 - rho0) / (1 - rho)) / kH, 0.0)
    np.testing.assert_allclose(t["compaction_axial_stress"].values, heckel, rtol=1e-12, atol=0)
    assert t["temperature"].attrs["units"] == "K" and t["bulk_viscosity"].attrs["units"] == "Pa s"


def test_olevsky_closed_die_follows_its_closed_form():
    """Isothermal hold at constant pressure, eta0 constant: with 4/3 G + K = 4/3 eta rho^2/(1 - rho)
    the closed-die law separates, t(rho) = int_rho0^rho 4 eta r / (3 (1 - r)(p + c r^2)) dr with
    c = 3 gamma_s / r0 (the sintering stress over rho^2): quadrature instead of the ODE. Tolerance
    1e-6 of the hold: LSODA at rtol 1e-8 over the whole hold (measured: 4e-8)."""
    from scipy.integrate import quad

    from multisinter.homogenization.olevsky import olevsky_closed_die

    eta, p, rho0, hold, T = 2e10, 30e6, 0.62, 600.0, 1673.15
    c = 3 * 1.57 / 7.5e-6
    sched = ProcessSchedule((Stage("sintering", hold, T, T, p, p),))
    ds = olevsky_closed_die(sched, {"eta0_ref": eta, "arrhenius": False}, None, rho0, n_output=20)
    rho, t = ds["relative_density"].values, ds["time"].values
    assert t.size == 21 and rho[0] == rho0 and np.all(np.diff(rho) > 0)
    t_of = [
        quad(
            lambda r: 4 * eta * r / (3 * (1 - r) * (p + c * r * r)), rho0, x, epsabs=0, epsrel=1e-12
        )[0]
        for x in rho
    ]
    np.testing.assert_allclose(t_of, t, rtol=0, atol=1e-6 * hold)
    assert ds.attrs["stage_names"] == "sintering" and ds.attrs["fill_density"] == rho0


def test_olevsky_closed_die_loading_is_heckel_and_the_task_is_the_same_run():
    from multisinter.homogenization.olevsky import olevsky_closed_die
    from multisinter.workflows.tasks import olevsky_closed_die_task

    sched = ProcessSchedule.hot_pressing(pressure=20e6, hold=300.0)
    ds = olevsky_closed_die(sched, fill_density=0.6, n_output=8)
    load = ds["stage"].values == "loading"
    np.testing.assert_allclose(
        ds["relative_density"].values[load],
        1 - 0.4 * np.exp(-5e-9 * ds["pressure"].values[load]),
        rtol=1e-15,
    )
    assert list(dict.fromkeys(ds["stage"].values)) == list(sched.names)
    # the registered task reads the same schedule from a [protocol] table
    task = olevsky_closed_die_task({"pressure": 20e6, "hold": 300.0}, fill_density=0.6, n_output=8)
    import xarray as xr

    xr.testing.assert_identical(task, ds)
