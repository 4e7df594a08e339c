"""Worked example: a material point called from your own continuum code (SPEC 8).

Run it: ``python -m multisinter.homogenization.example_material_point`` (it prints the closed-die
density
history of the three backings). The tests run :func:`closed_die_history` and check it against an
independently integrated ODE.

The contract an FE code sees (``homogenization.material_point``):

1. Keep one :class:`~homogenization.material_point.MaterialState` per quadrature point (density,
   last stress): ``state = MaterialState.initial(rho_fill)`` with arrays shaped like your points.
2. Each step, ask for the tangent at the start-of-step state:
   ``c = material.viscous_coefficients(state.relative_density, T)``; it has ``G``, ``K`` and
   ``sigma_s`` per point, and ``c.stress(D)`` is the stress of a strain rate ``D`` (points, 3, 3).
   Assemble with it and solve for the velocities (here: one closed-die point, solved by hand).
3. Commit the step: ``stress, state = material.update(state, T, D, dt)``; the density follows
   ``rho exp(-tr(D) dt)`` (mass conservation, exact for the step's rate).

Backings, all with the same calls:

- ``OlevskyMaterial()``: closed form (``homogenization.olevsky``), for checks and quick runs;
- ``TableMaterial(path_or_dataset)``: the table identified from RVE runs
  (``homogenization.identify.identify_table``), out-of-range states raise (or are clamped and
  flagged with ``extrapolation="clamp"``);
- ``RVEMaterial(rves)``: live periodic RVEs, one per point, that carry their own history;
  ``update`` accepts a ``control`` (stress or mixed, :class:`homogenization.rve.Control`) in
  place of the strain rate, e.g. ``Control.closed_die(p)``, and reports the rate it took in
  ``material.last_strain_rate``.

Bad input fails early with the offending value: a density outside (0, 1), a non-positive
temperature, a non-positive step, a strain rate of the wrong shape.
"""

from __future__ import annotations

import numpy as np

from .material_point import MaterialState
from .olevsky import OlevskyMaterial

__all__ = ["closed_die_history"]


def closed_die_history(
    material,
    *,
    pressure: float,
    temperature: float,
    rho0: float,
    duration: float,
    n_steps: int = 200,
):
    """Densify one material point in a frictionless closed die (lateral strain rates 0, axial stress
    ``-pressure``) for ``duration`` seconds in ``n_steps`` equal steps. Returns ``(times,
    densities)``.

    The "solve" of this one-point FE code: with the linear viscous tangent the axial stress is
    ``sigma_zz = (K + 4/3 G) e + sigma_s`` for ``D = diag(0, 0, e)``, so ``sigma_zz = -p`` gives
    ``e = -(p + sigma_s) / (K + 4/3 G)`` (``LinearViscous.closed_die_strain_rate``).
    """
    state = MaterialState.initial(np.array([rho0]))
    dt = duration / n_steps
    times, rhos = [0.0], [rho0]
    for k in range(n_steps):
        c = material.viscous_coefficients(
            state.relative_density, temperature
        )  # tangent at the start
        D = np.zeros((1, 3, 3))
        D[0, 2, 2] = float(c.closed_die_strain_rate(pressure)[0])
        stress, state = material.update(state, temperature, D, dt)
        times.append((k + 1) * dt)
        rhos.append(float(state.relative_density[0]))
    return np.array(times), np.array(rhos)


def main():  # pragma: no cover - the printout of the example
    t, rho = closed_die_history(
        OlevskyMaterial(), pressure=30e6, temperature=1673.15, rho0=0.65, duration=1800.0
    )
    print("Olevsky, 30 MPa, 1400 degC, closed die:")
    for k in range(0, len(t), 40):
        print(f"  t = {t[k]:7.1f} s   relative density {rho[k]:.4f}")


if __name__ == "__main__":  # pragma: no cover
    main()
