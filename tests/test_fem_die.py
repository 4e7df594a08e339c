"""The scikit-fem die model (SPEC 9) driven by the Olevsky material point."""

import dataclasses

import meshio
import numpy as np
import pytest
import xarray as xr
from closed_die_reference import closed_die_density, hot_pressing_stages
from skfem import Basis

from multisinter.dem.schedule import Stage
from multisinter.fem import (
    DieConfig,
    DieModel,
    MaterialError,
    MeshError,
    StepError,
    die_mesh,
    plot_density,
    run_die,
)
from multisinter.fem.output import write_vtu_series, write_xdmf
from multisinter.homogenization.material_point import (
    CompactionTangent,
    LinearViscous,
    ProcessSchedule,
)
from multisinter.homogenization.olevsky import OlevskyMaterial

MAT = OlevskyMaterial()
# the order-1 runs below are deliberate (homogeneous or failure tests): no locking there
pytestmark = pytest.mark.filterwarnings("ignore::multisinter.fem.errors.LockingWarning")


def short_schedule(p=30e6, hold=900.0):
    """Loading at room temperature, then a hold at 1400 C (the heating ramp left out for speed)."""
    return ProcessSchedule(
        (
            Stage("loading", 60.0, 293.15, 293.15, 0.0, p),
            Stage("sintering", hold, 1673.15, 1673.15, p, p),
        )
    )


@pytest.fixture(scope="module")
def frictionless():
    s = ProcessSchedule.hot_pressing(30e6)
    return run_die(MAT, s, DieConfig(order=1, nr=2, nz=1, method="dp54", rtol=1e-7)), s


def test_frictionless_is_homogeneous_and_matches_the_closed_die_ode(frictionless):
    ds, s = frictionless
    assert list(np.unique(ds.stage.values)) == sorted(s.names)
    # homogeneous: one density in all cells (round-off), no radial flow
    assert np.ptp(ds.relative_density.values, axis=1).max() < 1e-12
    assert (
        np.abs(ds.velocity.sel(component="r")).max()
        < 1e-12 * np.abs(ds.velocity.sel(component="z")).max()
    )
    # stress: sigma_zz = -p in every cell at every time (the punch force is imposed exactly)
    szz = ds.stress.sel(i="z", j="z").values
    assert np.abs(szz + ds.pressure.values[:, None]).max() < 1e-6 * 30e6
    # the whole protocol (Heckel loading, heating through D_eff(T), hold, cooling, unloading)
    # against the closed-die ODE written out and integrated in tests/closed_die_reference.py from
    # SPEC 6's stages and SPEC 8's formulas. The difference is the FE time integration's: measured
    # 2.4e-7 / 4.1e-8 / 4.6e-9 at dp54 rtol 1e-6 / 1e-7 / 1e-8 (it falls with rtol, so no
    # modelling difference is left in it); 4e-7 is 10x the error of this rtol 1e-7 run
    ref = closed_die_density(hot_pressing_stages(30e6), ds.time.values, fill=0.60)
    err = np.abs(ds.mean_relative_density.values - ref).max()
    assert err < 4e-7, err
    # mass over the whole protocol (conserved by construction: rho dV per quadrature point)
    assert np.abs(ds.mass.values / ds.mass.values[0] - 1).max() < 1e-10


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


def test_friction_density_field_and_forces_balance(with_friction):
    """Single-action pressing, mu_w = 0.3, frictionless punch faces, end of a 900 s hold.

    What holds for this model, and what does not (named points and all punch options:
    benchmarks/results/fem_friction_field.md). The wall drags the material next to it, so the
    material near the wall is compressed less, and the less the farther it is from the moving
    punch: the wall band is less dense than the centre and the bottom-wall corner is the least
    dense region (every option). The issue's "lower near the moving punch" does *not* hold
    here, for two reasons:

    - the wall's influence does not reach the axis. Away from the wall the specimen is a
      closed-die column with no shear; a wall disturbance decays like exp(-pi d / h) with the
      distance d from the wall (h the height: 60 mm against 20-30 mm, 1e-4), so the axis column
      is uniform in z (the point under the punch on the axis equals the centre to 1e-4 for a
      rigid punch with or without punch-face friction, at the end of loading and of the hold);
    - under a linear viscous law (and the hypoelastic Heckel tangent of loading) the local
      densification rate is set by the local mean stress, ``e = (sigma_m - sigma_s)/K``, and
      friction on the wall only takes axial force away with depth (Janssen): no mechanism puts
      less stress under the punch than below it. The low-density zone under the punch of
      powder compaction (Train 1957) comes from pressure-dependent plasticity (a shear cone /
      arching from the punch edge), which this material law does not have. Even a tall
      specimen (H/D = 1, where the wall does reach the axis) is denser under the punch than at
      the centre (+113e-4 with a frictionless rigid punch, +48e-4 with punch friction 0.3,
      +210e-4 with a flexible punch; full protocol, end of the hold).

    Measured (P2 6x3, here): centre 0.89478, under the punch +1.9e-4, bottom core -2.3e-4,
    wall band -2.2e-3, top-wall corner +0.011, bottom-wall corner -0.018. Tolerance 1e-3 on
    |top - centre|: 5x the measured value and 3x the field's mesh error at this resolution
    (test_mesh_convergence_orders).
    """
    ds, _ = with_friction
    n = ds.sizes["time"] - 1
    rho, r, z = _regions(ds, n)
    centre = rho[(r < 0.5) & (z > 0.3) & (z < 0.7)].mean()
    under_punch = rho[(r < 0.5) & (z > 0.8)].mean()
    bottom = rho[(r < 0.5) & (z < 0.2)].mean()
    wall = rho[r > 0.85].mean()
    top_corner = rho[(r > 0.85) & (z > 0.7)].mean()
    bottom_corner = rho[(r > 0.85) & (z < 0.3)].mean()
    assert wall < centre - 1e-3  # measured -2.2e-3
    assert bottom_corner < centre - 0.01  # measured -0.018: the least dense region
    lo, hi = int(np.argmin(rho)), int(np.argmax(rho))
    assert (
        r[lo] > 0.85 and z[lo] < 0.3 and r[hi] > 0.85 and z[hi] > 0.7
    )  # extremes in those corners
    assert top_corner > centre + 0.005  # measured +0.011: the densest region
    assert abs(under_punch - centre) < 1e-3 and under_punch > bottom  # not lower under the punch
    # punch force = bottom reaction + wall friction (all in N), 1e-6 relative, in every stage
    F = ds.punch_force.values[1:]
    imbalance = np.abs(F - ds.bottom_force.values[1:] - ds.wall_friction_force.values[1:]) / F
    for regime in ("compaction", "viscous"):
        sel = ds.regime.values[1:] == regime
        assert sel.sum() >= 5 and imbalance[sel].max() < 1e-6, (regime, imbalance[sel].max())
    v = ds.regime.values == "viscous"
    assert ds.wall_friction_force.values[v].min() > 0.02 * F.min()  # friction actually carries load
    assert np.all(ds.punch_force.values[v] == pytest.approx(30e6 * np.pi * 0.06**2, rel=1e-12))
    # loading stage: the integrated stress carries the applied punch force, its interior nodes
    # carry nothing (measured 1e-14; 4e-4 without the initial-stress rate term)
    c = ds.regime.values == "compaction"
    assert ds.equilibrium_error.values[c].max() < 1e-6
    np.testing.assert_allclose(
        ds.punch_force.values[c], ds.applied_punch_force.values[c], rtol=1e-6, atol=1e-6
    )
    lf = ds.wall_friction_force.values[c][-1] / ds.punch_force.values[c][-1]
    assert 0.05 < lf < 0.2  # measured 0.099: friction also carries load while loading


def test_punch_face_friction_opposes_and_arrests_radial_slip():
    """Without punch friction the material under the rigid punch flows inward (toward the axis)
    at up to 2.2 % of the punch speed (the wall holds back the outer material); Coulomb friction
    mu = 0.3 on the punch face acts outward on the body, stays below mu N, and nearly sticks the
    face (slip < 2e-4 of the punch speed, the regularization scale is 1e-3)."""
    from multisinter.homogenization.material_point import COMPACTION, VISCOUS

    for regime, t, k in ((COMPACTION, 30.0, 0), (VISCOUS, 100.0, 1)):
        out = {}
        for mu_p in (0.0, 0.3):
            m = DieModel(
                MAT, short_schedule(), DieConfig(nr=8, nz=4, wall_friction=0.3, punch_friction=mu_p)
            )
            X = m.mesh0.doflocs.copy()
            ev = m.evaluate(t, X, np.zeros((4,) + m.mass_q.shape), regime, k)
            top = np.unique(m.mesh0.facets[:, m.mesh0.boundaries["top"]])
            out[mu_p] = (ev, m, ev["V"][0, top] / abs(ev["sol"].punch_velocity))
        slip0, slip1 = out[0.0][2], out[0.3][2]
        assert slip0.min() < -0.015 and slip0.max() <= 1e-12  # inward flow, ~2.2 %
        assert np.abs(slip1).max() < 2e-4
        ev, m = out[0.3][:2]
        (surf,) = [f for f in m.dofs.friction if f.name == "top"]
        ft = ev["sol"].friction_force[surf.tangential]
        vt = ev["sol"].u[surf.tangential]
        N = -ev["sol"].reaction[surf.normal]
        assert np.all(N > 0)  # the punch presses on every face node
        assert (
            np.all(ft * vt <= 0) and np.sum(ft) > 0
        )  # opposes the (inward) slip: outward on the body
        assert np.all(np.abs(ft) <= 0.3 * N * (1 + 1e-12))  # regularized Coulomb bound


def test_flexible_punch_face_friction_takes_its_normal_force_from_the_traction():
    """A flexible punch is a prescribed traction, with no normal reaction: its face friction takes
    N from the traction's nodal load. Without it the face slips inward at 4 % of the punch speed;
    with mu = 0.3 the slip drops below 3e-4 (measured 2.6e-4; regularization scale 1e-3)."""
    from skfem import FacetBasis, asm

    from multisinter.fem.forms import punch_traction
    from multisinter.homogenization.material_point import COMPACTION, VISCOUS

    for regime, t, k in ((COMPACTION, 30.0, 0), (VISCOUS, 100.0, 1)):
        slips = {}
        for mu_p in (0.0, 0.3):
            m = DieModel(
                MAT,
                short_schedule(),
                DieConfig(nr=8, nz=4, punch="flexible", wall_friction=0.3, punch_friction=mu_p),
            )
            ev = m.evaluate(t, m.mesh0.doflocs.copy(), np.zeros((4,) + m.mass_q.shape), regime, k)
            top = np.unique(m.mesh0.facets[:, m.mesh0.boundaries["top"]])
            slips[mu_p] = ev["V"][0, top] / np.abs(ev["V"][1, top]).max()
        assert slips[0.0].min() < -0.03 and np.abs(slips[0.3]).max() < 3e-4
        (surf,) = [f for f in m.dofs.friction if f.name == "top"]
        fb = FacetBasis(m.mesh0, m.element, facets=m.mesh0.boundaries["top"], intorder=m.intorder)
        N = -asm(punch_traction, fb, pressure=ev["load"])[surf.normal]
        ft, vt = ev["sol"].friction_force[surf.tangential], ev["sol"].u[surf.tangential]
        assert np.all(N > 0) and np.all(ft * vt <= 0) and np.sum(ft) > 0
        assert np.all(np.abs(ft) <= 0.3 * N * (1 + 1e-12))


def test_flexible_punch_force_and_density_field():
    """The flexible punch is a pressure -p n on the current face: its z-resultant is p pi R^2
    however friction bends the face (a dead load -p e_z per current area gave 2 % more, and the
    force balance failed by that much). Balance 1e-6 relative in the viscous stages (measured
    1e-14). Known gap, not asserted: in the loading stage the rate problem lacks the pressure's
    load-stiffness term (d(n dA)/dt), so the integrated stress drifts from equilibrium by
    3e-3 of p pi R^2 with a flexible punch (1e-14 with the rigid one)."""
    from skfem import FacetBasis, asm

    from multisinter.fem.forms import punch_traction

    cfg = DieConfig(nr=4, nz=2, punch="flexible", wall_friction=0.3, punch_friction=0.3, rtol=1e-3)
    m = DieModel(MAT, short_schedule(hold=300.0), cfg)
    ds = m.run()
    top_z = ds.position.values[-1, np.unique(m.mesh0.facets[:, m.mesh0.boundaries["top"]]), 1]
    assert np.ptp(top_z) > 1e-3 * ds.height.values[-1]  # the face did bend
    mesh = dataclasses.replace(m.mesh0, doflocs=ds.position.values[-1].T)
    fb = FacetBasis(mesh, m.element, facets=mesh.boundaries["top"], intorder=m.intorder)
    fz = asm(punch_traction, fb, pressure=30e6)[1::2].sum()
    assert fz == pytest.approx(-30e6 * np.pi * 0.06**2, rel=1e-12)
    v = ds.regime.values == "viscous"
    F = ds.punch_force.values[v]
    assert (
        np.max(np.abs(F - ds.bottom_force.values[v] - ds.wall_friction_force.values[v]) / F) < 1e-6
    )
    assert ds.wall_friction_force.values[v].min() > 0.02 * F.min()
    # the field: a flexible punch does not force the outer ring down, so the whole wall band,
    # top-wall corner included, is less dense than the centre; still no low-density zone under
    # the punch (away from the wall). Region means, this 4x2 run (6x3 in brackets): centre
    # 0.7821 (0.7819), wall band -0.0143 (-0.0120), bottom-wall corner -0.0237 (-0.0246),
    # top-wall corner -0.0049 (-0.0012), under the punch +0.0020 (+0.0024).
    rho, r, z = _regions(ds, ds.sizes["time"] - 1)
    centre = rho[(r < 0.5) & (z > 0.3) & (z < 0.7)].mean()
    assert rho[r > 0.85].mean() < centre - 5e-3
    assert rho[(r > 0.85) & (z < 0.3)].mean() < centre - 0.01
    assert rho[(r > 0.85) & (z > 0.7)].mean() < centre
    assert rho[(r < 0.5) & (z > 0.8)].mean() > centre


def test_linear_elements_warn_about_locking():
    from multisinter.fem import LockingWarning

    with pytest.warns(LockingWarning, match="lock"):
        DieModel(MAT, short_schedule(), DieConfig(order=1, nr=2, nz=1))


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
    for name in (
        "relative_density",
        "stress",
        "strain_rate",
        "velocity",
        "height",
        "punch_force",
        "mean_relative_density",
    ):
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
    assert not list(out.rglob("*.part"))  # every file written atomically (dem.atomic), no leftovers


def _conv_schedule():
    return short_schedule(hold=120.0)


def test_mesh_convergence_orders():
    """Default element (P2 triangles), wall friction 0.3, h halved: (4x2, 8x4, 16x8). Punch
    displacement and the density field (on the material cells of the 4x2 mesh,
    ``fem.convergence``) at the end of the hold. Expected order 2, not the 3 of smooth P2: the
    friction traction changes sign (within v_eps) at the bottom-wall corner and the slip jumps
    at the top-wall corner, so the solution is not smooth there. Measured 2.17 and 2.08
    (benchmarks/out/fem_convergence.md); the time error is below 1e-10 (test below)."""
    from multisinter.fem.convergence import coarse_mesh, refinement_table

    runs = [
        run_die(
            MAT,
            _conv_schedule(),
            DieConfig(
                nr=2 * n,
                nz=n,
                wall_friction=0.3,
                rtol=1e-7,
                dt_initial_fraction=0.02,
                dt_max_fraction=0.5,
            ),
        )
        for n in (2, 4, 8)
    ]
    tab = refinement_table(runs, coarse_mesh(DieConfig(), 4, 2))
    print("\nmesh  displacement diff  order   density-field diff  order")
    print(f"h->h/2  {tab['displacement_diff'][0]:.3e}          {tab['field_diff'][0]:.3e}")
    print(
        f"h/2->h/4 {tab['displacement_diff'][1]:.3e} {tab['displacement_order'][0]:.2f}  "
        f"{tab['field_diff'][1]:.3e} {tab['field_order'][0]:.2f}"
    )
    assert 1.6 < tab["displacement_order"][0] < 3.2
    assert 1.6 < tab["field_order"][0] < 3.2
    assert tab["displacement_diff"][-1] < 1e-3 * tab["displacement"][-1]


@pytest.mark.parametrize(
    "method,dts,lo,hi",
    [
        ("dp54", (60.0, 30.0, 15.0), 4.5, 7.0),  # order 5; measured 6.2 then 5.7, 5.4 (-> 5)
        ("euler", (60.0, 30.0, 15.0), 0.9, 1.3),  # order 1; measured 1.17 then 1.08, 1.04
    ],
)
def test_step_convergence_orders(method, dts, lo, hi):
    """Fixed steps (halved) of the RK pair on P2 4x2 with wall friction: punch displacement
    and density field at the end of the hold converge at the pair's order."""
    from multisinter.fem.convergence import coarse_mesh, refinement_table

    runs = [
        run_die(
            MAT,
            _conv_schedule(),
            DieConfig(nr=4, nz=2, wall_friction=0.3, method=method, adaptive=False, dt_fixed=dt),
        )
        for dt in dts
    ]
    tab = refinement_table(runs, coarse_mesh(DieConfig(), 4, 2))
    assert lo < tab["displacement_order"][0] < hi, tab["displacement_order"]
    assert lo < tab["field_order"][0] < hi, tab["field_order"]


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
        run_die(
            NegativeViscosity(),
            short_schedule(p=5e6),
            DieConfig(order=1, nr=2, nz=1, last_good_path=str(path)),
        )
    assert info.value.time is not None and str(path) in str(info.value)
    ds = xr.open_dataset(path)
    assert "failed" in ds.attrs["status"]
    assert (
        ds.time.values[-1] <= info.value.time and ds.mean_relative_density.values[-1] <= 0.62 + 1e-3
    )
    ds.close()


class ConstantTangent(OlevskyMaterial):
    """A broken backing: a constant 1 MPa compaction stiffness, so 30 MPa needs rho > 1."""

    def compaction_tangent(self, relative_density, temperature=None):
        one = np.ones_like(np.asarray(relative_density))
        return CompactionTangent(0.3e6 * one, 0.6e6 * one)


def test_density_beyond_one_names_it(tmp_path):
    with pytest.raises(MaterialError, match="relative density .* outside") as info:
        run_die(
            ConstantTangent(),
            short_schedule(),
            DieConfig(order=1, nr=2, nz=1, dt_min=1e-2, last_good_path=str(tmp_path / "a.nc")),
        )
    assert info.value.last_good_path is not None and "loading" in str(info.value)
    ds = xr.open_dataset(info.value.last_good_path)
    assert 0.6 < ds.mean_relative_density.values[-1] < 1.0
    ds.close()


def test_step_that_inverts_the_mesh_fails_with_the_last_good_state(tmp_path):
    # a fixed step longer than height / punch velocity (~2400 s here): the elements fold through
    path = tmp_path / "inv.nc"
    cfg = DieConfig(
        order=1,
        nr=4,
        nz=2,
        wall_friction=0.3,
        method="euler",
        adaptive=False,
        dt_fixed=4000.0,
        last_good_path=str(path),
    )
    with pytest.raises(StepError, match="inverted") as info:
        run_die(MAT, short_schedule(hold=8000.0), cfg)
    assert "dt = 4000" in str(info.value) and "sintering" in str(info.value)
    ds = xr.open_dataset(path)
    assert ds.sizes["time"] >= 1 and "failed" in ds.attrs["status"]
    ds.close()


@pytest.mark.parametrize("element,order", [("tri", 2), ("quad", 1), ("quad", 2), ("tri", 1)])
def test_point_volumes_are_those_of_a_basis_on_the_moved_mesh(element, order):
    """DieModel.point_volumes keeps the topology's part between calls: the same numbers, bit for
    bit, as 2 pi r dx of a skfem Basis built on the moved mesh; the undeformed specimen's volume is
    pi R^2 H (straight-sided elements: exact up to round-off, 1e-12)."""
    import warnings

    from multisinter.fem.forms import TWO_PI

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # P1/Q1 locking warning
        model = DieModel(
            MAT,
            ProcessSchedule.hot_pressing(30e6),
            DieConfig(element=element, order=order, nr=3, nz=2),
        )
    X0 = model.mesh0.doflocs
    assert model.point_volumes(X0).sum() == pytest.approx(np.pi * 0.06**2 * 0.03, rel=1e-12)
    rng = np.random.default_rng(1)
    for _ in range(2):  # the second call reuses what the first kept
        X = X0 * (1 + 1e-3 * rng.standard_normal(X0.shape))
        b = Basis(
            dataclasses.replace(model.mesh0, doflocs=X), model.element, intorder=model.intorder
        )
        np.testing.assert_array_equal(model.point_volumes(X), TWO_PI * b.mapping.F(b.X)[0] * b.dx)


def test_a_specimen_driven_to_full_density_holds_there():
    """An Olevsky material 100 times faster than the default (near full density the porosity
    relaxes with tau = 4/3 eta0 / p ~ 9 s): 900 s at 30 MPa is ~100 tau, so the porosity would fall
    to ~1e-44, far below round-off. The points are evaluated at 1 - FULL_DENSITY_GAP, creep past 1
    at ~gap / tau, and the run ends fully dense, no point beyond 1 + FULL_DENSITY_OVERSHOOT (it
    stopped at 1 + gap, two tau after the cap, before)."""
    from multisinter.fem.die import FULL_DENSITY_GAP, FULL_DENSITY_OVERSHOOT

    fast = OlevskyMaterial(eta0_ref=2e8)
    res = run_die(
        fast, short_schedule(p=30e6, hold=900.0), DieConfig(order=1, nr=2, nz=1, rtol=1e-6)
    )
    rho = res["relative_density"].values
    assert rho[-1].min() > 1.0 - 1e3 * FULL_DENSITY_GAP  # fully dense, as the ODE says (1 - 1e-44)
    assert rho.max() <= 1.0 + FULL_DENSITY_OVERSHOOT
