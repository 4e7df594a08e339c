"""The scikit-fem die model (SPEC 9) driven by the Olevsky material point."""
import dataclasses

import meshio
import numpy as np
import pytest
import xarray as xr
from scipy.integrate import solve_ivp
from skfem import Basis, ElementTriP1

from dem.schedule import Stage
from fem import DieConfig, DieModel, MaterialError, MeshError, StepError, die_mesh, plot_density, run_die
from fem.output import write_vtu_series, write_xdmf
from homogenization.material_point import CompactionTangent, LinearViscous, ProcessSchedule
from homogenization.olevsky import OlevskyMaterial

MAT = OlevskyMaterial()


def short_schedule(p=30e6, hold=900.0):
    """Loading at room temperature, then a hold at 1400 C (the heating ramp left out for speed)."""
    return ProcessSchedule((Stage("loading", 60.0, 293.15, 293.15, 0.0, p),
                            Stage("sintering", hold, 1673.15, 1673.15, p, p)))


def closed_die_ode(material, schedule, rho0, times):
    """The material's own closed-die response, integrated independently of the FE code.

    Loading (Heckel tangent): d rho/dt = k_H (1 - rho) dp/dt. Viscous stages:
    d rho/dt = rho (p + sigma_s) / (4/3 G + K)  (sigma_zz = -p, no lateral strain).
    """
    b = schedule.boundaries
    out = np.empty_like(times)
    rho = rho0
    for k, st in enumerate(schedule.stages):
        if st.name == "loading":
            pdot = (st.p_end - st.p_start) / st.duration
            f = lambda t, y: [material.heckel_coefficient * (1 - y[0]) * pdot]  # noqa: E731
        else:
            def f(t, y):
                T, p = schedule.temperature(t), schedule.pressure(t)
                eta0 = material.eta0(T)
                G, K = eta0 * y[0] ** 2, 4 / 3 * eta0 * y[0] ** 3 / (1 - y[0])
                ss = 3 * material.material.surface_energy / material.particle_radius * y[0] ** 2
                return [y[0] * (p + ss) / (4 / 3 * G + K)]
        sol = solve_ivp(f, (b[k], b[k + 1]), [rho], method="DOP853", rtol=1e-12, atol=1e-14, dense_output=True)
        sel = (times >= b[k]) & (times <= b[k + 1])
        out[sel] = sol.sol(times[sel])[0]
        rho = sol.y[0, -1]
    return out


@pytest.fixture(scope="module")
def frictionless():
    s = ProcessSchedule.hot_pressing(30e6)
    return run_die(MAT, s, DieConfig(order=1, nr=2, nz=1, method="dp54", rtol=1e-7)), s


def test_frictionless_is_homogeneous_and_matches_the_closed_die_ode(frictionless):
    ds, s = frictionless
    assert list(np.unique(ds.stage.values)) == sorted(s.names)
    # homogeneous: one density in all cells (round-off), no radial flow
    assert np.ptp(ds.relative_density.values, axis=1).max() < 1e-12
    assert np.abs(ds.velocity.sel(component="r")).max() < 1e-12 * np.abs(ds.velocity.sel(component="z")).max()
    # stress: sigma_zz = -p in every cell at every time (the punch force is imposed exactly)
    szz = ds.stress.sel(i="z", j="z").values
    assert np.abs(szz + ds.pressure.values[:, None]).max() < 1e-6 * 30e6
    # the whole protocol against the independent ODE: 1e-6 required, dp54 at rtol 1e-7 gives ~5e-8
    ref = closed_die_ode(MAT, s, 0.6, ds.time.values)
    err = np.abs(ds.mean_relative_density.values - ref).max()
    assert err < 1e-6, err
    # and the end values are the physically expected ones (0.60 fill, 30 MPa)
    assert ds.mean_relative_density.values[-1] == pytest.approx(0.98599, abs=1e-4)


@pytest.fixture(scope="module")
def with_friction(tmp_path_factory):
    out = tmp_path_factory.mktemp("die")
    cfg = DieConfig(nr=6, nz=3, order=2, wall_friction=0.3, method="dp54", rtol=1e-3)
    ds = run_die(MAT, short_schedule(), cfg, output=out / "die.nc")
    return ds, out


def _regions(ds, n):
    X = ds.position.values[n]
    cen = X[ds.cells.values].mean(axis=1)
    r, z = cen[:, 0] / 0.06, cen[:, 1] / ds.height.values[n]
    rho = ds.relative_density.values[n]
    return rho, r, z


def test_friction_makes_the_wall_region_less_dense_and_forces_balance(with_friction):
    ds, _ = with_friction
    n = ds.sizes["time"] - 1
    rho, r, z = _regions(ds, n)
    centre = rho[(r < 0.5) & (z > 0.3) & (z < 0.7)].mean()
    wall = rho[r > 0.85].mean()
    bottom_corner = rho[(r > 0.85) & (z < 0.35)].mean()
    assert wall < centre - 2e-3  # measured: about 0.006 lower
    assert bottom_corner < centre - 4e-3
    assert np.ptp(rho) > 5e-3
    # punch force = bottom reaction + wall friction (all in N), 1e-6 relative
    v = ds.regime.values == "viscous"
    F = ds.punch_force.values[v]
    imbalance = np.abs(F - ds.bottom_force.values[v] - ds.wall_friction_force.values[v]) / F
    assert imbalance.max() < 1e-6
    assert ds.wall_friction_force.values[v].min() > 0.02 * F.min()  # friction actually carries load
    assert np.all(ds.punch_force.values[v] == pytest.approx(30e6 * np.pi * 0.06**2, rel=1e-12))


def test_mass_is_conserved(with_friction):
    ds, _ = with_friction
    assert np.abs(ds.mass.values / ds.mass.values[0] - 1).max() < 1e-10
    # recomputed from the written fields: cell density x cell volume on the final moved mesh
    last = ds.isel(time=-1)
    mesh = die_mesh(nr=6, nz=3, order=2)
    mesh = dataclasses.replace(mesh, doflocs=last.position.values.T)
    b = Basis(mesh, mesh.elem(), intorder=5)
    vol = (2 * np.pi * b.mapping.F(b.X)[0] * b.dx).sum(axis=1)
    m_end = np.sum(last.relative_density.values * vol)
    m0 = 0.6 * np.pi * 0.06**2 * 0.03
    assert m_end == pytest.approx(m0, rel=1e-10)
    assert ds.volume.values[-1] < 0.70 * ds.volume.values[0]  # it did densify


def test_outputs_netcdf_vtu_xdmf_plot(with_friction):
    ds, out = with_friction
    back = xr.open_dataset(out / "die.nc")
    for name in ("relative_density", "stress", "strain_rate", "velocity", "height", "punch_force", "mean_relative_density"):
        assert "units" in back[name].attrs and "long_name" in back[name].attrs
    assert back.stress.dims == ("time", "cell", "i", "j")
    np.testing.assert_allclose(back.relative_density.values, ds.relative_density.values)
    back.close()
    pvd = write_vtu_series(ds, out / "vtu", stride=10)
    first = meshio.read(out / "vtu" / "die_00000.vtu")
    assert "relative_density" in first.cell_data and first.points.shape[1] == 3
    assert pvd.endswith(".pvd") and "die_00000.vtu" in open(pvd).read()
    xdmf = write_xdmf(ds, out / "die.xdmf", stride=10)
    with meshio.xdmf.TimeSeriesReader(xdmf) as r:
        r.read_points_cells()
        assert r.num_steps == len(range(0, ds.sizes["time"], 10))
    png = plot_density(ds, out / "density.png")
    assert (out / "density.png").stat().st_size > 1000 and png.endswith(".png")


def test_mesh_and_step_convergence_table():
    """Punch displacement with wall friction under mesh refinement (P1, h halved), and the
    frictionless density under step refinement of the fixed-step Euler update
    rho <- rho exp(-e_dot dt) (expected order 1) against the adaptive dp54 reference."""
    s = short_schedule(hold=600.0)
    rows = []
    disp = []
    for n in (2, 4, 8):
        ds = run_die(MAT, s, DieConfig(order=1, nr=2 * n, nz=n, wall_friction=0.3, method="dp54", rtol=1e-5))
        disp.append(0.03 - ds.height.values[-1])
    e1, e2 = abs(disp[0] - disp[1]), abs(disp[1] - disp[2])
    rows.append(("mesh", e1, e2, np.log2(e1 / e2)))
    ref = run_die(MAT, s, DieConfig(order=1, nr=1, nz=1, method="dp54", rtol=1e-9)).mean_relative_density.values[-1]
    errs = []
    for nsteps in (8, 16, 32):
        ds = run_die(MAT, s, DieConfig(order=1, nr=1, nz=1, method="euler", adaptive=False, dt_fixed=600.0 / nsteps))
        errs.append(abs(ds.mean_relative_density.values[-1] - ref))
    rows.append(("step", errs[0] - 0, errs[2], np.log2(errs[1] / errs[2])))
    print("\nconvergence   coarse-diff   fine-diff   observed order")
    for r in rows:
        print(f"{r[0]:>10s}   {r[1]:.3e}   {r[2]:.3e}   {r[3]:.2f}")
    assert e2 < e1  # converging under mesh refinement
    assert rows[0][3] > 0.8  # measured ~1.4 (wall-friction corner singularity limits P1)
    assert 0.9 < np.log2(errs[0] / errs[1]) < 1.2 and 0.9 < rows[1][3] < 1.1  # first order in dt


# -- bad input --------------------------------------------------------------------------------
def test_inverted_input_mesh_is_rejected():
    mesh = die_mesh(nr=3, nz=2)
    p = mesh.doflocs.copy()
    k = int(np.argmin(np.abs(p[0] - 0.02) + np.abs(p[1] - 0.015)))  # an interior node
    p[0, k] = 0.07  # pushed beyond the wall: folds its elements
    bad = dataclasses.replace(mesh, doflocs=p)
    with pytest.raises(MeshError, match="inverted"):
        DieModel(MAT, short_schedule(), DieConfig(), mesh=bad)


def test_bad_config_values_are_named():
    with pytest.raises(ValueError, match="fill_density"):
        DieConfig(fill_density=0.0)
    with pytest.raises(ValueError, match="wall_friction"):
        DieConfig(wall_friction=-0.1)
    with pytest.raises(ValueError, match="dt_fixed"):
        DieConfig(method="euler", adaptive=False)


class NegativeViscosity(OlevskyMaterial):
    """A broken backing: the shear viscosity turns negative above relative density 0.62."""

    def viscous_coefficients(self, relative_density, temperature):
        c = super().viscous_coefficients(relative_density, temperature)
        G = np.where(np.asarray(relative_density) > 0.62, -1.0, 1.0) * c.shear_viscosity
        return LinearViscous(G, c.bulk_viscosity, c.sintering_stress)


def test_non_positive_viscosity_names_it_and_writes_the_last_good_state(tmp_path):
    path = tmp_path / "last_good.nc"
    with pytest.raises(MaterialError, match="non-positive or non-finite shear viscosity") as info:
        run_die(NegativeViscosity(), short_schedule(p=5e6), DieConfig(order=1, nr=2, nz=1, last_good_path=str(path)))
    assert info.value.time is not None and str(path) in str(info.value)
    ds = xr.open_dataset(path)
    assert "failed" in ds.attrs["status"]
    assert ds.time.values[-1] <= info.value.time and ds.mean_relative_density.values[-1] <= 0.62 + 1e-3
    ds.close()


class ConstantTangent(OlevskyMaterial):
    """A broken backing: a constant 1 MPa compaction stiffness, so 30 MPa needs rho > 1."""

    def compaction_tangent(self, relative_density, temperature=None):
        one = np.ones_like(np.asarray(relative_density))
        return CompactionTangent(0.3e6 * one, 0.6e6 * one)


def test_density_beyond_one_names_it(tmp_path):
    with pytest.raises(MaterialError, match="relative density .* outside") as info:
        run_die(ConstantTangent(), short_schedule(), DieConfig(order=1, nr=2, nz=1, dt_min=1e-2, last_good_path=str(tmp_path / "a.nc")))
    assert info.value.last_good_path is not None and "loading" in str(info.value)
    ds = xr.open_dataset(info.value.last_good_path)
    assert 0.6 < ds.mean_relative_density.values[-1] < 1.0
    ds.close()


def test_step_that_inverts_the_mesh_fails_with_the_last_good_state(tmp_path):
    # a fixed step longer than height / punch velocity (~2400 s here): the elements fold through
    path = tmp_path / "inv.nc"
    cfg = DieConfig(order=1, nr=4, nz=2, wall_friction=0.3, method="euler", adaptive=False, dt_fixed=4000.0,
                    last_good_path=str(path))
    with pytest.raises(StepError, match="inverted") as info:
        run_die(MAT, short_schedule(hold=8000.0), cfg)
    assert "dt = 4000" in str(info.value) and "sintering" in str(info.value)
    ds = xr.open_dataset(path)
    assert ds.sizes["time"] >= 1 and "failed" in ds.attrs["status"]
    ds.close()
