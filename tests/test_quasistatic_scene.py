"""The quasi-static implicit scheme in the hot-pressing die (``numerics.integrator = "implicit"``,
issue 17): a small die through the whole protocol with the implicit scheme above T_switch, and what
must hold for every implicit trajectory."""

import numpy as np
import pytest

from multisinter.dem.material import get_material
from multisinter.dem.scenes import generate_die_packing, hot_pressing
from multisinter.dem.scenes.hot_pressing import HotPressingParams, _implicit_end
from multisinter.dem.schedule import ProcessSchedule
from multisinter.dem.simulation import ContactModel

P = 30e6


@pytest.fixture(scope="module")
def runs():
    """The 150-particle die of tests/test_dem_hot_pressing.py (seed 2, 30 MPa, a 2 min hold, 20
    K/min):
    the implicit window is heating past the switch, the hold and cooling down to it, about 74 min of
    process time (about 55 s of CPU for the implicit run on one core)."""
    m = get_material()
    pk = generate_die_packing(150, 100e-6, material=m, seed=2)
    sched = ProcessSchedule.hot_pressing(pressure=P, hold=120.0)
    out = {
        "implicit": hot_pressing(
            pk, m, ContactModel("hertz"), schedule=sched, n_output=8, integrator="implicit"
        )
    }
    return out, sched, m


def _implicit_records(ds, sched, m):
    """The records inside the implicit window (after the switch, above T_switch)."""
    t = ds.time.values
    t_on = (
        sched.boundaries[1]
        + (m.T_switch - sched.stages[1].T_start)
        / (sched.stages[1].T_end - sched.stages[1].T_start)
        * sched.stages[1].duration
    )
    return (t > t_on) & (t < _implicit_end(sched, m.T_switch) * (1 - 1e-12))


@pytest.mark.slow
def test_the_punch_carries_the_load_in_every_implicit_step(runs):
    """The punch speed is an unknown of the implicit system with p A on its right-hand side: at the
    end of every step the wall contacts carry the load to the tolerance of the fixed point that
    takes the necks and the wall linearisation to the end of the step (``iter_tol`` = 1e-3 on the
    necks' change between the last two iterates, ``max_iter`` 6): measured 1e-8 of the load where it
    converged and 4.9e-5 at one record of 28 (not analysed: a fixed point stopped at ``max_iter`` or
    a
    wall contact dropped in its last iterate), against 3e-3 to 7e-2 of the explicit servo (2 % band)
    on the same die. The absolute drag eps_a B_med w on the punch (eps_a = 1e-6) is below that."""
    out, sched, m = runs
    ds = out["implicit"]
    sel = _implicit_records(ds, sched, m)
    assert sel.sum() >= 8  # heating past the switch, the hold, cooling down to it
    np.testing.assert_allclose(ds.punch_stress_top.values[sel], ds.pressure.values[sel], rtol=1e-3)
    # quasi-static: no kinetic energy, no time scaling in the implicit window
    assert np.all(ds.kinetic_energy.values[sel] == 0.0) and np.all(
        ds.time_scaling.values[sel] == 1.0
    )


@pytest.mark.slow
def test_implicit_densifies_monotonically_in_the_hold(runs):
    """Viscous flow under a constant load: the density rises at every record of the hold, and the
    bonds survive cooling and unloading (the explicit scheme takes over below T_switch)."""
    out, sched, m = runs
    ds = out["implicit"]
    st = ds.stage.values
    rho = ds.relative_density.values
    assert list(dict.fromkeys(st.tolist())) == [
        "loading",
        "heating",
        "sintering",
        "cooling",
        "unloading",
    ]
    assert np.all(np.diff(rho[st == "sintering"]) > 0)
    assert rho[st == "sintering"][-1] > rho[st == "loading"][-1] + 0.05
    assert int(ds.bonded_contacts[-1]) > 150
    assert ds.attrs["integrator"] == "implicit" and ds.attrs["implicit_steps"] > 0


def test_integrator_checked():
    with pytest.raises(ValueError, match="numerics.integrator"):
        HotPressingParams(integrator="implict")
    with pytest.raises(ValueError, match="numerics.implicit_tol"):
        HotPressingParams(implicit_tol=0.0)
    with pytest.raises(ValueError, match="checkpoint"):
        hot_pressing(None, integrator="implicit", checkpoint="/nonexistent/x.nc")
