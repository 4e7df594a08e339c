"""The live RVE as a material point (SPEC 8): each point owns a periodic DEM cell that carries its
own history (necks, contacts, fabric) from call to call.

:class:`RVEMaterial` follows the :class:`homogenization.material_point.MaterialPoint` protocol:

- :meth:`RVEMaterial.update` advances every point's RVE by ``dt`` with the given mechanical
  strain rate (strain-rate control of all components) at the given temperature and returns the
  stress averaged over the step, with the new state. A ``control`` (a
  :class:`homogenization.rve.Control`) replaces the strain rate by stress or mixed control; the
  strain rate the RVE took is then in ``last_strain_rate``.
- :meth:`RVEMaterial.viscous_coefficients` measures ``G``, ``K`` and ``sigma_s`` of the current
  microstructure by probing copies of the RVE (two isotropic strain rates and one deviatoric
  one, each for a small strain; the RVE itself is not advanced): the tangent an FE code needs.

The density of the state must agree with the RVE's own (they follow the same kinematics,
``rho exp(-tr(D) dt)``); a mismatch above ``density_tol`` is an error, because it means the
caller and the microstructure have parted ways.
"""

from __future__ import annotations

import numpy as np

from .material_point import (
    VISCOUS,
    LinearViscous,
    MaterialPointBase,
    MaterialState,
    check_relative_density,
    check_temperature,
    deviator,
)
from .rve import RVE, Control

__all__ = ["RVEMaterial"]


class RVEMaterial(MaterialPointBase):
    """Material points backed by live RVEs, one per point (``rves``: an RVE or a sequence)."""

    name = "rve"

    def __init__(self, rves, *, density_tol: float = 1e-3, probe_strain: float = 2e-3):
        self.rves = [rves] if isinstance(rves, RVE) else list(rves)
        if not self.rves or not all(isinstance(r, RVE) for r in self.rves):
            raise TypeError("RVEMaterial needs one or more homogenization.rve.RVE objects")
        self.density_tol = float(density_tol)
        self.probe_strain = float(probe_strain)
        self.last_strain_rate = None
        self.history = [[] for _ in self.rves]  # per point: the Datasets of its steps

    @property
    def shape(self):
        return (len(self.rves),)

    def initial_state(self) -> MaterialState:
        return MaterialState.initial(np.array([r.relative_density for r in self.rves]))

    def _points(self, relative_density, temperature):
        rho = np.atleast_1d(check_relative_density(relative_density, self.name))
        T = np.broadcast_to(np.atleast_1d(check_temperature(temperature, self.name)), rho.shape)
        if rho.shape != self.shape:
            raise ValueError(
                f"{self.name}: {rho.shape[0]} points given, this material has {len(self.rves)} RVEs"
            )
        for k, r in enumerate(self.rves):
            if abs(r.relative_density - rho[k]) > self.density_tol:
                raise ValueError(
                    f"{self.name}: point {k} has relative density {rho[k]:.6f}, its RVE "
                    f"{r.relative_density:.6f} (tolerance {self.density_tol})"
                )
        return rho, T

    def update(
        self,
        state: MaterialState,
        temperature,
        strain_rate=None,
        dt: float = None,
        regime: str = VISCOUS,
        control: Control | None = None,
    ):
        """Advance each RVE by ``dt`` [s]: ``strain_rate`` (points, 3, 3) [1/s] or a ``control``.
        Returns ``(stress (points, 3, 3), MaterialState)``. ``regime`` is accepted for the
        protocol; the RVE knows its own (its contacts switch with the temperature)."""
        if dt is None or not np.isfinite(dt) or dt <= 0:
            raise ValueError(f"dt must be > 0 s, got {dt!r}")
        rho, T = self._points(state.relative_density, temperature)
        if control is None:
            if strain_rate is None:
                raise ValueError("RVEMaterial.update needs a strain_rate or a control")
            D = np.asarray(strain_rate, dtype=float).reshape(self.shape + (3, 3))
        stress = np.zeros(self.shape + (3, 3))
        rates = np.zeros(self.shape + (3, 3))
        rho_new = np.zeros(self.shape)
        for k, r in enumerate(self.rves):
            if abs(r.temperature - T[k]) > 1e-9:
                r.set_temperature(T[k])
            c = control if control is not None else Control.rate(0.5 * (D[k] + D[k].T))
            ds = r.run(c, duration=float(dt), n_output=1)  # one record: the means over the step
            self.history[k].append(ds)
            stress[k] = ds["stress"].values[-1]
            rates[k] = ds["strain_rate"].values[-1]
            rho_new[k] = r.relative_density
        self.last_strain_rate = rates
        return stress, MaterialState(rho_new, stress)

    def viscous_coefficients(self, relative_density, temperature, *, rate=None) -> LinearViscous:
        """Probe each RVE (copies; the RVE is left as it was): isotropic strain rates ``e1`` and
        ``2 e1`` give ``K`` and ``sigma_s`` from ``sigma_m = K e_dot + sigma_s``; a deviatoric rate
        of the same size gives ``G = sigma' : D' / (2 D' : D')``. ``rate`` [1/s]: ``|e1|``, by
        default the RVE's last strain rate (or 1e-4 1/s)."""
        rho, T = self._points(relative_density, temperature)
        G = np.zeros(self.shape)
        K = np.zeros(self.shape)
        s = np.zeros(self.shape)
        for k, r in enumerate(self.rves):
            if abs(r.temperature - T[k]) > 1e-9:
                raise ValueError(
                    f"{self.name}: point {k} is at {r.temperature:.2f} K, asked at {T[k]:.2f} K; "
                    "update it to that temperature first"
                )
            e1 = rate
            if e1 is None:
                last = (
                    None
                    if self.last_strain_rate is None
                    else abs(float(np.trace(self.last_strain_rate[k])))
                )
                e1 = last if last else 1e-4
            e1 = abs(float(e1))
            saved = r.state()
            saved_time, saved_st = r.time, r.s_t
            out = []
            for D in (-e1 / 3 * np.eye(3), -2 * e1 / 3 * np.eye(3), e1 * np.diag([0.5, 0.5, -1.0])):
                ds = r.run(Control.rate(D), duration=self.probe_strain / e1, n_output=2)
                S = ds["stress"].values[
                    1
                ]  # the mean over the second half: the contacts have relaxed
                out.append((D, S))
                r.restore(saved)
                r.time, r.s_t = saved_time, saved_st
            (D1, S1), (D2, S2), (D3, S3) = out
            sm1, sm2 = np.trace(S1) / 3, np.trace(S2) / 3
            K[k] = (sm2 - sm1) / (np.trace(D2) - np.trace(D1))
            s[k] = sm1 - K[k] * np.trace(D1)
            Sd, Dd = deviator(S3), deviator(D3)
            G[k] = float(np.sum(Sd * Dd) / (2.0 * np.sum(Dd * Dd)))
        return LinearViscous(shear_viscosity=G, bulk_viscosity=K, sintering_stress=s)

    def compaction_tangent(self, relative_density, temperature):
        raise NotImplementedError(
            "RVEMaterial: the loading stage is advanced with update() (rate control); "
            "a tabulated compaction tangent comes from homogenization.table.TableMaterial"
        )

    def attrs(self) -> dict:
        r = self.rves[0]
        return {
            "material_point": self.name,
            "n_points": len(self.rves),
            "n_particles": len(r.sim.radius0),
            "inertia_target": r.inertia_target,
            "probe_strain": self.probe_strain,
        }
