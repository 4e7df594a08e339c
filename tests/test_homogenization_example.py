"""The worked material-point example (homogenization/example_material_point.py) runs and is right:
checked against the closed-die ODE integrated independently by scipy."""

import pytest
from scipy.integrate import solve_ivp

from multisinter.homogenization.example_material_point import closed_die_history
from multisinter.homogenization.olevsky import OlevskyMaterial
from multisinter.homogenization.table import TableMaterial
from tests.test_homogenization_table import synthetic_table

P, T, RHO0, DUR = 30e6, 1673.15, 0.65, 1800.0


def ode(coeffs, duration=DUR):
    """d rho/dt = rho (p + sigma_s)/(K + 4/3 G), coefficients from a callable rho -> (G, K, s)."""

    def f(t, y):
        G, K, s = coeffs(y[0])
        return [y[0] * (P + s) / (K + 4.0 / 3.0 * G)]

    return solve_ivp(f, (0, duration), [RHO0], rtol=1e-10, atol=1e-12).y[0][-1]


def test_example_olevsky_against_the_closed_form_ode():
    m = OlevskyMaterial()
    eta = float(m.eta0(T))
    gamma, r0 = m.material.surface_energy, m.particle_radius

    def olevsky(rho):  # SPEC 8 written out: theta = 1 - rho
        th = 1 - rho
        return eta * (1 - th) ** 2, 4 / 3 * eta * (1 - th) ** 3 / th, 3 * gamma / r0 * (1 - th) ** 2

    exact = ode(olevsky)
    _, r200 = closed_die_history(m, pressure=P, temperature=T, rho0=RHO0, duration=DUR, n_steps=200)
    _, r400 = closed_die_history(m, pressure=P, temperature=T, rho0=RHO0, duration=DUR, n_steps=400)
    e200, e400 = abs(r200[-1] - exact), abs(r400[-1] - exact)
    # explicit (start-of-step tangent): first order, the error halves with the step
    assert e400 < 2e-3
    assert e200 / e400 == pytest.approx(2.0, rel=0.15)
    assert exact - RHO0 > 0.2  # a real densification, not a flat line


def test_example_table_against_the_ode():
    tab = TableMaterial(synthetic_table())

    def coeffs(rho):
        c = tab.viscous_coefficients(min(rho, 0.9), T)
        return float(c.shear_viscosity), float(c.bulk_viscosity), float(c.sintering_stress)

    exact = ode(coeffs, 60.0)  # the synthetic table densifies fast: 60 s stay inside it
    _, r = closed_die_history(tab, pressure=P, temperature=T, rho0=RHO0, duration=60.0, n_steps=400)
    assert r[-1] == pytest.approx(exact, abs=1e-3)
    assert r[-1] - RHO0 > 0.05
    # leaving the table is an error that names the value, not a number
    with pytest.raises(ValueError, match="outside the table"):
        closed_die_history(tab, pressure=P, temperature=T, rho0=0.62, duration=10.0, n_steps=2)
