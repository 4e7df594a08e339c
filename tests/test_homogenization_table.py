"""Constitutive tables as material points: interpolation, temperature scaling, bad input, I/O,
the compaction tangent (homogenization/table.py, SPEC 8); the temperature scaling of an
identified table with its runs' material and the table of another D_eff (homogenization/identify.py,
issue 17). Synthetic tables and runs with known closed forms, so every number here has an
independent reference."""

import json
import math

import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp

from multisinter.dem.material import K_BOLTZMANN, R_GAS, get_material
from multisinter.homogenization.table import TableExtrapolationWarning, TableMaterial

MAT = get_material()


def d_eff(T, dH=MAT.dH_gb, D0=MAT.D0_gb, width=MAT.gb_width, omega=MAT.atomic_volume):
    """SPEC 2, written out independently of dem.material: D0 delta Omega / (k_B T) exp(-dH / R
    T)."""
    return D0 * width * omega / (K_BOLTZMANN * T) * np.exp(-dH / (R_GAS * T))


def synthetic_table(T_ref=1673.15, temps=(1273.15, 1473.15, 1673.15)):
    rho = np.linspace(0.64, 0.90, 14)
    T = np.asarray(temps)
    K_ref = 1e9 * np.exp(20 * (rho - 0.64))  # exponential in rho: log-linear interpolation is exact
    G_ref = 0.4 * K_ref
    ss = 2e5 + 1e6 * (rho - 0.64)  # linear in rho: linear interpolation is exact
    scale = d_eff(T_ref) / d_eff(T)
    rc = np.linspace(0.64, 0.66, 11)
    sax = 1e6 * np.exp(150 * (rc - 0.64))  # closed-die axial stress
    return xr.Dataset(
        {
            "bulk_viscosity": (
                ("relative_density", "temperature"),
                K_ref[:, None] * scale[None, :],
            ),
            "shear_viscosity": (
                ("relative_density", "temperature"),
                G_ref[:, None] * scale[None, :],
            ),
            "sintering_stress": (
                ("relative_density", "temperature"),
                np.repeat(ss[:, None], len(T), 1),
            ),
            "compaction_axial_stress": (("compaction_density",), sax),
            "compaction_lateral_ratio": (("compaction_density",), np.full(len(rc), 0.6)),
        },
        coords={"relative_density": rho, "temperature": T, "compaction_density": rc},
    )


def test_interpolation_log_space_and_one_over_T():
    tab = TableMaterial(synthetic_table())
    rho = np.array([0.6513, 0.7777, 0.8999])
    T = np.array([1673.15, 1573.15, 1300.0])  # 1573/1300 K lie between table temperatures
    c = tab.viscous_coefficients(rho, T)
    K_exact = 1e9 * np.exp(20 * (rho - 0.64)) * d_eff(1673.15) / d_eff(T)
    # ln K linear in rho and ln(K/T) linear in 1/T: both interpolations are exact (round-off only)
    np.testing.assert_allclose(c.bulk_viscosity, K_exact, rtol=1e-10)
    np.testing.assert_allclose(c.shear_viscosity / c.bulk_viscosity, 0.4, rtol=1e-12)
    np.testing.assert_allclose(c.sintering_stress, 2e5 + 1e6 * (rho - 0.64), rtol=1e-12)
    # at a table temperature the D_eff scaling is reproduced to round-off
    c0 = tab.viscous_coefficients(0.7, 1473.15)
    np.testing.assert_allclose(
        c0.bulk_viscosity, 1e9 * math.exp(20 * 0.06) * d_eff(1673.15) / d_eff(1473.15), rtol=1e-12
    )


def test_outside_the_table_is_an_error_or_a_flagged_clamp(tmp_path):
    ds = synthetic_table()
    tab = TableMaterial(ds)
    with pytest.raises(
        ValueError, match=r"relative_density 0\.95.*outside the table \[0\.64, 0\.9\]"
    ):
        tab.viscous_coefficients(np.array([0.7, 0.95]), 1673.15)
    with pytest.raises(ValueError, match=r"temperature 1700.*outside the table"):
        tab.viscous_coefficients(0.7, 1700.0)
    with pytest.raises(ValueError, match="relative_density must lie in"):
        tab.viscous_coefficients(1.2, 1673.15)
    with pytest.raises(ValueError, match="temperature must be a finite positive"):
        tab.viscous_coefficients(0.7, -5.0)
    flag = TableMaterial(ds, extrapolation="clamp")
    with pytest.warns(TableExtrapolationWarning, match="clamped"):
        c = flag.viscous_coefficients(np.array([0.95, 0.7]), 1673.15)
    assert flag.extrapolated == 1
    edge = TableMaterial(ds).viscous_coefficients(0.9, 1673.15)
    assert c.bulk_viscosity[0] == pytest.approx(float(edge.bulk_viscosity), rel=1e-12)
    with pytest.raises(ValueError, match="extrapolation must be one of"):
        TableMaterial(ds, extrapolation="linear")
    bad = ds.copy()
    bad["bulk_viscosity"] = bad["bulk_viscosity"] * 0.0
    with pytest.raises(ValueError, match="bulk_viscosity has non-finite or non-positive"):
        TableMaterial(bad)
    path = tmp_path / "table.nc"
    ds.to_netcdf(path)
    again = TableMaterial(str(path)).viscous_coefficients(0.8, 1473.15)
    assert float(again.bulk_viscosity) == float(
        tab.viscous_coefficients(0.8, 1473.15).bulk_viscosity
    )


def test_olevsky_extrapolation_above_the_table_closes_the_pores_asymptotically():
    import warnings

    ds = synthetic_table()
    tab = TableMaterial(ds, extrapolation="olevsky")
    edge = TableMaterial(ds).viscous_coefficients(0.9, 1673.15)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", TableExtrapolationWarning)
        c = tab.viscous_coefficients(np.array([0.7, 0.95, 0.99]), 1673.15)
    assert tab.extrapolated == 2  # flagged and counted as a clamp is
    inside = TableMaterial(ds).viscous_coefficients(0.7, 1673.15)
    assert c.bulk_viscosity[0] == float(inside.bulk_viscosity)  # inside the table: unchanged
    x = np.array([0.95, 0.99]) / 0.9
    # Olevsky (SPEC 8): G ~ (1 - theta)^2, K ~ (1 - theta)^3 / theta, sigma_s ~ (1 - theta)^2, theta
    # = 1 - rho
    np.testing.assert_allclose(
        c.shear_viscosity[1:], float(edge.shear_viscosity) * x**2, rtol=1e-12
    )
    np.testing.assert_allclose(
        c.bulk_viscosity[1:],
        float(edge.bulk_viscosity) * x**3 * 0.1 / np.array([0.05, 0.01]),
        rtol=1e-12,
    )
    np.testing.assert_allclose(
        c.sintering_stress[1:], float(edge.sintering_stress) * x**2, rtol=1e-12
    )
    # a closed die at 30 MPa driven far past the table: d rho/dt = -rho e_dot, e_dot = -(p + s)/(4/3
    # G + K);
    # near rho = 1, K ~ 1/(1 - rho) so the porosity decays exponentially: rho stays below 1
    from scipy.integrate import solve_ivp

    def rhs(t, y):  # y = ln(1 - rho): the porosity's logarithm, finite as long as rho < 1
        rho = 1.0 - math.exp(float(y[0]))
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", TableExtrapolationWarning)
            v = tab.viscous_coefficients(rho, 1673.15)
        rate = (
            rho
            * (30e6 + float(v.sintering_stress))
            / (4 / 3 * float(v.shear_viscosity) + float(v.bulk_viscosity))
        )
        return [-rate / (1.0 - rho)]

    # K ~ K_e (1/0.9)^3 0.1 / theta: theta decays with the time constant 0.137 K_e / p; over K_e / p
    # (7.3 time constants) from theta = 0.1 to ~7e-5
    t_end = float(edge.bulk_viscosity) / 30e6
    sol = solve_ivp(rhs, (0, t_end), [math.log(0.1)], rtol=1e-10, atol=1e-12, method="LSODA")
    # ln(1 - rho) falls at most linearly in time (K ~ 1/(1 - rho)): rho approaches 1 and never
    # reaches it
    assert sol.success and 0.99 < 1 - math.exp(sol.y[0, -1]) < 1.0
    slope = np.diff(sol.y[0]) / np.diff(sol.t)
    assert (
        np.all(slope < 0) and slope[-1] > 2 * slope.min()
    )  # the decay rate of the porosity stays bounded


def test_compaction_tangent_reproduces_the_closed_die_curve():
    """Integrating the tangent along a closed-die path, d sigma_zz = (K_t + 4/3 G_t) d eps_zz with
    d eps_zz = -d rho / rho, recovers the table's (piecewise-linear) axial stress curve: an ODE
    solved by scipy, to its tolerance; the curve itself is within 1 % of the exponential it
    samples (linear interpolation error (h 150)^2 / 8 = 1.1 % for the 0.002 spacing)."""
    tab = TableMaterial(synthetic_table())

    def rhs(rho, y):
        t = tab.compaction_tangent(rho)
        return [(float(t.bulk_modulus) + 4.0 / 3.0 * float(t.shear_modulus)) / rho]

    sol = solve_ivp(
        rhs,
        (0.641, 0.659),
        [float(tab.closed_die_axial_stress(0.641))],
        rtol=1e-10,
        atol=1e-3,
        dense_output=True,
        max_step=1e-4,
    )
    for r in (0.645, 0.65, 0.659):
        assert sol.sol(r)[0] == pytest.approx(float(tab.closed_die_axial_stress(r)), rel=1e-6)
        assert float(tab.closed_die_axial_stress(r)) == pytest.approx(
            1e6 * math.exp(150 * (r - 0.64)), rel=0.012
        )
    t = tab.compaction_tangent(0.65)
    # lateral ratio k0 = 0.6: K_t / G_t = 2 (1 + 2 k0) / (3 (1 - k0))
    assert float(t.bulk_modulus / t.shear_modulus) == pytest.approx(2 * 2.2 / (3 * 0.4), rel=1e-12)
    assert tab.fill_density == pytest.approx(0.64)


# ------------------------------------------------------------------------------------------------
# the D_eff of the runs' material (identify_table) and the table of another D_eff (rescale_table)
# ------------------------------------------------------------------------------------------------
T_REF = 1673.15
K_LAW, G_LAW, SS_LAW = 1e10, 4e9, 1e6  # Pa s, Pa s, Pa: the linear law the synthetic runs obey


def synthetic_run(control, pressure, material, n=20):
    """A run of the law ``sigma_m - sigma_s = K e_dot`` (closed die: ``sigma_zz - sigma_s =
    (K + 4/3 G) e_dot``) from density 0.65 to 0.75, with the attrs an RVE run carries (the
    material as ``homogenization.rve.RVE.run`` writes it: ``material_`` +
    ``Material.as_attrs()``)."""
    rho = np.linspace(0.65, 0.75, n)
    S, D = np.zeros((n, 3, 3)), np.zeros((n, 3, 3))
    if control == "closed_die":
        S[:, 0, 0] = S[:, 1, 1] = -0.5 * pressure
        S[:, 2, 2] = -pressure
        D[:, 2, 2] = (-pressure - SS_LAW) / (K_LAW + 4.0 / 3.0 * G_LAW)
    else:
        for k in range(3):
            S[:, k, k] = -pressure
            D[:, k, k] = (-pressure - SS_LAW) / K_LAW / 3.0
    attrs = {
        "control": control,
        "case_pressure": float(pressure),
        "label": "fit",
        "initial_density": 0.649,
    }
    attrs |= {f"material_{k}": v for k, v in material.as_attrs().items()}
    return xr.Dataset(
        {
            "relative_density": ("time", rho),
            "stress": (("time", "i", "j"), S),
            "strain_rate": (("time", "i", "j"), D),
            "temperature": ("time", np.full(n, T_REF)),
        },
        coords={"time": np.arange(n, dtype=float)},
        attrs=attrs,
    )


def synthetic_runs(material):
    return [
        synthetic_run("free_sintering", 0.0, material),
        synthetic_run("hydrostatic", 5e6, material),
        synthetic_run("hydrostatic", 30e6, material),
        synthetic_run("closed_die", 30e6, material),
    ]


def test_identified_table_scales_with_the_runs_material():
    """Issue 17: the table of runs of a material with another dH_gb (the calibrated 163 kJ/mol) is
    scaled to the other temperatures with that dH_gb, not with the NiAl preset's 184 kJ/mol (the
    two differ by x 4.5 at 1400 degC and x 3e3 at room temperature, far outside round-off); the
    material is recorded in the table. The law is exact in the synthetic runs, so K, G, sigma_s at
    the reference temperature are the law's to round-off."""
    from multisinter.homogenization.identify import identify_table, table_material

    other = get_material(dH_gb=163e3)
    tab = identify_table(synthetic_runs(other))
    T = tab["temperature"].values
    assert T_REF in T and len(T) >= 4
    K = tab["bulk_viscosity"].isel(relative_density=5)
    np.testing.assert_allclose(K.sel(temperature=T_REF), K_LAW, rtol=1e-9)
    np.testing.assert_allclose(
        tab["shear_viscosity"].isel(relative_density=5).sel(temperature=T_REF), G_LAW, rtol=1e-9
    )
    np.testing.assert_allclose(tab["sintering_stress"].isel(relative_density=5), SS_LAW, rtol=1e-9)
    np.testing.assert_allclose(
        K.values / float(K.sel(temperature=T_REF)),
        d_eff(T_REF, dH=163e3) / d_eff(T, dH=163e3),
        rtol=1e-12,
    )
    assert tab.attrs["material_dH_gb"] == 163e3 and table_material(tab) == other
    # runs of two materials in one fit are refused
    with pytest.raises(ValueError, match=r"different materials.*dH_gb"):
        identify_table(synthetic_runs(other)[:3] + synthetic_runs(MAT)[3:])


def test_rescale_table_is_the_table_of_the_other_d_eff():
    """K_2 / K_1 = D_eff,1 / D_eff,2 at every table temperature (at T_ref the diffusivity ratio f),
    i.e. the table of T_ref scaled with material 2's own 1/D_eff,2(T); sigma_s and the compaction
    curve unchanged; rescaling back gives the table again (round-off); the same as a table
    identified from runs of material 2 when those are material 1's in rescaled time (their strain
    rates f times larger at the same stresses)."""
    from multisinter.homogenization.identify import identify_table, rescale_table, table_material

    tab1 = identify_table(synthetic_runs(MAT))
    new = {
        "preset": "NiAl",
        "dH_gb": 163e3,
        "D0_gb": 5e-5,
        "gb_width": 0.4e-9,
        "atomic_volume": 1.3e-29,
    }
    tab2 = rescale_table(tab1, new)
    T = tab1["temperature"].values
    d1 = d_eff(T)
    d2 = d_eff(T, dH=163e3, D0=5e-5, width=0.4e-9, omega=1.3e-29)
    f = float(d_eff(T_REF, dH=163e3, D0=5e-5, width=0.4e-9, omega=1.3e-29) / d_eff(T_REF))
    assert tab2.attrs["diffusivity_ratio"] == pytest.approx(f, rel=1e-12)
    for k in ("bulk_viscosity", "shear_viscosity"):
        ratio = (tab2[k] / tab1[k]).transpose("relative_density", "temperature").values
        np.testing.assert_allclose(ratio, np.broadcast_to(d1 / d2, ratio.shape), rtol=1e-12)
        ref = tab2[k].sel(temperature=T_REF)
        np.testing.assert_allclose(ref, tab1[k].sel(temperature=T_REF) / f, rtol=1e-12)
        np.testing.assert_allclose(
            (tab2[k] / ref).transpose("relative_density", "temperature").values,
            np.broadcast_to(d2[T == T_REF] / d2, ratio.shape),
            rtol=1e-12,
        )
    np.testing.assert_array_equal(tab2["sintering_stress"].values, tab1["sintering_stress"].values)
    np.testing.assert_allclose(
        tab2["shear_viscosity_deviatoric"], tab1["shear_viscosity_deviatoric"] / f, rtol=1e-12
    )
    assert table_material(tab2) == get_material(**{k: v for k, v in new.items() if k != "preset"})
    src = json.loads(tab2.attrs["rescaled_from"])
    assert (
        src["dH_gb"] == MAT.dH_gb and src["D0_gb"] == MAT.D0_gb and src["units"]["dH_gb"] == "J/mol"
    )
    back = rescale_table(tab2, MAT)
    np.testing.assert_allclose(back["bulk_viscosity"], tab1["bulk_viscosity"], rtol=1e-12)
    # the runs of material 2 in rescaled time (same stresses, strain rates x f) identify the same
    # table
    runs2 = synthetic_runs(
        get_material(dH_gb=163e3, D0_gb=5e-5, gb_width=0.4e-9, atomic_volume=1.3e-29)
    )
    for r in runs2:
        r["strain_rate"] = r["strain_rate"] * f
    direct = identify_table(runs2)
    np.testing.assert_allclose(tab2["bulk_viscosity"], direct["bulk_viscosity"], rtol=1e-9)
    np.testing.assert_allclose(tab2["shear_viscosity"], direct["shear_viscosity"], rtol=1e-9)


def test_rescale_table_refuses_a_material_that_differs_in_another_field():
    from multisinter.homogenization.identify import identify_table, rescalable, rescale_table

    tab = identify_table(synthetic_runs(MAT))
    with pytest.raises(
        ValueError, match=r"differs from the table's in \['youngs_modulus'\].*own RVE runs"
    ):
        rescale_table(tab, {"preset": "NiAl", "youngs_modulus": 150e9, "dH_gb": 170e3})
    with pytest.raises(ValueError, match=r"\['surface_energy', 'dihedral_angle_deg'\]"):
        rescale_table(tab, get_material(surface_energy=2.0, dihedral_angle_deg=120.0))
    assert (
        rescalable(MAT, {"preset": "NiAl", "dH_gb": 1e5, "name": "other"}) == []
    )  # the name is no physics
    assert rescalable(MAT, get_material(density=6000.0, thermal_expansion=1e-5)) == [
        "density",
        "thermal_expansion",
    ]
    old = tab.copy()
    old.attrs = {
        k: v for k, v in tab.attrs.items() if not k.startswith("material_")
    }  # before issue 17
    with pytest.raises(ValueError, match="records no material.*source="):
        rescale_table(old, get_material(dH_gb=170e3))
    np.testing.assert_allclose(
        rescale_table(old, get_material(dH_gb=170e3), source=MAT)["bulk_viscosity"],
        rescale_table(tab, get_material(dH_gb=170e3))["bulk_viscosity"],
        rtol=0,
    )
