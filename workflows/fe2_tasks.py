"""The RVE of an FE^2 cluster and the tasks that run it (on dask workers or in this process).

- :class:`RVESpec`: everything that builds a cluster's RVE (plain data, travels with every task);
- the RVE tasks :func:`initial_state`, :func:`loaded_state`, :func:`probe_task`,
  :func:`advance_task`, :func:`catch_up_task` and :func:`rve_case_task`: pure functions of
  ``(RVESpec, state Dataset, inputs)``, so a task that a dead worker lost is rerun by dask from the
  same inputs with the same result (the RVE is deterministic for its state with one numba thread).
  They are module-level functions: dask workers import them by name.

FE axes ``(r, z, theta)`` map to RVE axes ``(x, z, y)`` (:data:`FE_TO_RVE`, :func:`to_rve`,
:func:`to_fe`).
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field

import numpy as np
import xarray as xr

from multisinter.dem.material import get_material
from multisinter.dem.quasistatic import TOL_NECK
from multisinter.dem.simulation import ContactModel
from multisinter.fem.fe2 import FE2Error
from multisinter.homogenization.rve import RVE, Control, cached_packing, run_rve_case

__all__ = [
    "FE_TO_RVE",
    "RVESpec",
    "to_rve",
    "to_fe",
    "initial_state",
    "loaded_state",
    "probe_task",
    "advance_task",
    "catch_up_task",
    "rve_case_task",
]

FE_TO_RVE = np.array([0, 2, 1])  # RVE axis (x, y, z) <- FE component (r, theta, z)


@dataclass(frozen=True, eq=False)
class RVESpec:
    """Everything that builds a cluster's RVE (plain data; travels with every task).

    Parameters
    ----------
    positions, radii, H : numpy.ndarray
        The packing: particle positions (n, 3) [m], radii (n,) [m], periodic cell matrix (3, 3) [m].
    seed : int
        The RVE's seed.
    elastic : str
        Elastic contact law, ``"hertz"`` or ``"linear"``.
    material : dict
        Overrides of the NiAl preset (``dem.material.get_material``).
    inertia_target : float
        Inertia number the RVE's time scaling aims at [1].
    probe_strain : float
        Strain of each probe run of :func:`probe_task` [1].
    integrator : str
        The RVE's scheme above the switch temperature, ``"explicit"`` (default) or ``"implicit"``
        (:class:`homogenization.rve.RVE`).
    implicit_tol : float
        The implicit scheme's step rule (largest relative change of a neck area per step) [1].
    """

    positions: np.ndarray
    radii: np.ndarray
    H: np.ndarray
    seed: int = 0
    elastic: str = "hertz"
    material: dict = field(default_factory=dict)
    inertia_target: float = 2e-3
    probe_strain: float = 2e-3
    integrator: str = "explicit"
    implicit_tol: float = TOL_NECK

    @classmethod
    def from_packing(
        cls,
        n_particles: int = 250,
        seed: int = 0,
        jamming_pressure: float = 0.1e6,
        elastic: str = "hertz",
        material: dict | None = None,
        **kw,
    ) -> "RVESpec":
        """The spec of the jammed packing of :func:`homogenization.rve.generate_rve`
        (:func:`homogenization.rve.cached_packing`: generated once per process).

        Parameters
        ----------
        n_particles : int
            Number of particles, at least 20.
        seed : int
            Packing and RVE seed.
        jamming_pressure : float
            Pressure the packing is jammed at [Pa].
        elastic, material
            As the fields of the same name.
        **kw
            The other fields (``inertia_target``, ``probe_strain``, ``integrator``,
            ``implicit_tol``).

        Returns
        -------
        RVESpec
        """
        if int(n_particles) < 20:
            raise FE2Error(f"RVESpec: n_particles must be >= 20, got {n_particles!r}")
        pos, rad, H = cached_packing(
            int(n_particles),
            int(seed),
            float(jamming_pressure),
            elastic,
            json.dumps(material or {}, sort_keys=True),
        )
        return cls(
            np.array(pos),
            np.array(rad),
            np.array(H),
            int(seed),
            elastic,
            dict(material or {}),
            **kw,
        )

    def build(self, state: xr.Dataset | None = None) -> RVE:
        """A new :class:`homogenization.rve.RVE` of this spec, restored from a copy of ``state``
        (an ``RVE.state()`` Dataset) if given."""
        rve = RVE(
            self.positions,
            self.radii,
            self.H,
            get_material(**self.material),
            ContactModel(self.elastic),
            seed=self.seed,
            inertia_target=self.inertia_target,
            integrator=self.integrator,
            implicit_tol=self.implicit_tol,
        )
        if state is not None:
            # a deep copy: RVE.restore keeps the Dataset's arrays as the simulation's own, and
            # RVE.state() returns views of them, so running would change the caller's Dataset
            rve.restore(state.copy(deep=True))
        return rve

    @staticmethod
    def snapshot(rve: RVE) -> xr.Dataset:
        """``rve.state()`` detached from the running simulation."""
        return rve.state().copy(deep=True)


def to_rve(D):
    """A 3x3 tensor in FE order ``(r, z, theta)`` as RVE axes ``(x, y, z)``."""
    D = np.asarray(D, dtype=float)
    return D[np.ix_(FE_TO_RVE, FE_TO_RVE)]


def to_fe(S):
    """A 3x3 tensor on RVE axes ``(x, y, z)`` in FE order ``(r, z, theta)``."""
    inv = np.argsort(FE_TO_RVE)
    return np.asarray(S)[np.ix_(inv, inv)]


def _at_temperature(rve, T):
    """Set the RVE's temperature to ``T`` [K] unless it is there already (to 1e-9 K)."""
    if abs(rve.temperature - T) > 1e-9:
        rve.set_temperature(T)


# -- the tasks (pure functions of their arguments) ------------------------------------------------
def initial_state(spec: RVESpec, temperature: float, pressure: float, presinter: float):
    """The RVE state every cluster starts from: the packing after a closed-die run.

    The jammed packing has no necks: its first response to a load is the instantaneous contact
    indentation, not a linear viscous law, so the FE^2 run starts once the necks carry the load.

    Parameters
    ----------
    spec : RVESpec
    temperature : float
        Temperature of the run [K].
    pressure : float
        Closed-die axial pressure [Pa].
    presinter : float
        Duration of the run [s], > 0.

    Returns
    -------
    (xarray.Dataset, dict)
        The RVE state and its operating point ``{"stress": 3x3 [Pa], "strain_rate": 3x3 [1/s]}``
        (FE order r, z, theta) over the last part of the run.
    """
    rve = spec.build()
    rve.set_temperature(float(temperature))
    if presinter <= 0:
        raise FE2Error(
            f"presinter must be > 0 s (the operating point of the first step), got {presinter!r}"
        )
    ds = rve.run(Control.closed_die(float(pressure)), duration=float(presinter), n_output=1)
    return RVESpec.snapshot(rve), {
        "stress": to_fe(ds["stress"].values[-1]),
        "strain_rate": to_fe(ds["strain_rate"].values[-1]),
    }


def loaded_state(
    spec: RVESpec,
    density: float,
    loading_time: float,
    temperature: float,
    pressure: float,
    presinter: float,
):
    """A cluster's RVE state at the start of the sintering window of a whole protocol (pure).

    The room-temperature loading of the protocol brought the cluster's points to ``density``
    (the die model with the outside material); the RVE follows it: the packing is compacted in
    closed die at room temperature to that density exactly (rate control of the axial strain
    over ``loading_time``; a packing already that dense is not compacted), heated to
    ``temperature`` (free thermal expansion; at ``T_switch`` the contacts bond) and held in
    closed die at ``pressure`` for ``presinter`` seconds for its operating point.

    Parameters
    ----------
    spec : RVESpec
    density : float
        The cluster's relative density at the start of the window [1].
    loading_time : float
        Duration of the room-temperature compaction [s], > 0.
    temperature : float
        Temperature at the start of the window [K] (at or above the switch temperature).
    pressure : float
        Closed-die axial pressure there [Pa].
    presinter : float
        Duration of the closed-die hold [s], > 0.

    Returns
    -------
    (xarray.Dataset, dict)
        As :func:`initial_state`, the operating point with ``"loaded_density"`` (after the
        compaction) [1] and ``"loaded_axial_stress"`` (its axial stress then, tension positive;
        NaN without compaction) [Pa].
    """
    if not (np.isfinite(loading_time) and loading_time > 0):
        raise FE2Error(f"loading_time must be > 0 s, got {loading_time!r}")
    if not (np.isfinite(presinter) and presinter > 0):
        raise FE2Error(
            f"presinter must be > 0 s (the operating point of the first step), got {presinter!r}"
        )
    rve = spec.build()
    gap = float(np.log(float(density) / rve.relative_density))
    s_zz = np.nan
    if gap > 1e-9:
        ds = rve.run(
            Control.rate(np.diag([0.0, 0.0, -gap / float(loading_time)])),
            duration=float(loading_time),
            n_output=1,
        )
        s_zz = float(ds["stress"].values[-1][2, 2])
    rho_loaded = rve.relative_density
    rve.set_temperature(float(temperature))
    ds = rve.run(Control.closed_die(float(pressure)), duration=float(presinter), n_output=1)
    op = {
        "stress": to_fe(ds["stress"].values[-1]),
        "strain_rate": to_fe(ds["strain_rate"].values[-1]),
        "loaded_density": rho_loaded,
        "loaded_axial_stress": s_zz,
    }
    return RVESpec.snapshot(rve), op


def probe_task(spec: RVESpec, state: xr.Dataset, temperature: float, rate: float) -> np.ndarray:
    """The linear viscous tangent of the RVE in ``state``, probed on copies (pure).

    Three runs from the same state at strain rates of magnitude ``rate`` for ``spec.probe_strain``
    each (two isotropic, one isochoric), the stress averaged over the second half of each (the
    contacts have relaxed): ``K`` from the two isotropic runs, ``sigma_s`` their intercept, ``G``
    from the isochoric one.

    Parameters
    ----------
    spec : RVESpec
    state : xarray.Dataset
        An ``RVE.state()``.
    temperature : float
        [K].
    rate : float
        Magnitude of the probe strain rates [1/s], > 0.

    Returns
    -------
    numpy.ndarray
        ``[G, K, sigma_s]`` ([Pa s], [Pa s], [Pa]).
    """
    e1 = abs(float(rate))
    if not (np.isfinite(e1) and e1 > 0):
        raise FE2Error(f"probe rate must be > 0 1/s, got {rate!r}")
    out = []
    rve = None
    for D in (-e1 / 3 * np.eye(3), -2 * e1 / 3 * np.eye(3), e1 * np.diag([0.5, 0.5, -1.0])):
        # every probe from the same state (the scheme of RVEMaterial.viscous_coefficients); implicit
        # RVEs are restored in place with a fresh step and the last factor kept (15 % of the task)
        if rve is None or spec.integrator != "implicit":
            rve = spec.build(state)
        else:
            rve.restore(state.copy(deep=True))
            rve.quasistatic.restart()
        _at_temperature(rve, float(temperature))
        ds = rve.run(Control.rate(D), duration=spec.probe_strain / e1, n_output=2)
        out.append(
            (D, ds["stress"].values[1])
        )  # the mean over the second half: the contacts have relaxed
    (D1, S1), (D2, S2), (D3, S3) = out
    sm1, sm2 = np.trace(S1) / 3, np.trace(S2) / 3
    K = (sm2 - sm1) / (np.trace(D2) - np.trace(D1))
    s = sm1 - K * np.trace(D1)
    Sd, Dd = S3 - np.trace(S3) / 3 * np.eye(3), D3 - np.trace(D3) / 3 * np.eye(3)
    G = float(np.sum(Sd * Dd) / (2.0 * np.sum(Dd * Dd)))
    return np.array([G, K, s])


def advance_task(
    spec: RVESpec,
    state: xr.Dataset,
    temperature: float,
    strain_rate_fe,
    dt: float,
    fault_path: str | None = None,
):
    """Advance the RVE in ``state`` under a prescribed strain rate (pure).

    Parameters
    ----------
    spec : RVESpec
    state : xarray.Dataset
        An ``RVE.state()``.
    temperature : float
        [K].
    strain_rate_fe : array_like
        3x3 strain rate [1/s] in FE order (r, z, theta); its symmetric part drives the cell.
    dt : float
        Duration [s].
    fault_path : str, optional
        Tests: if that file exists, delete it and kill this worker process (once).

    Returns
    -------
    (xarray.Dataset, dict)
        The new state and ``{"stress": 3x3 [Pa] (FE order, mean over the step),
        "relative_density": [1]}``.
    """
    if fault_path is not None:
        try:
            os.remove(fault_path)  # atomic: of tasks racing for the file exactly one removes it
        except FileNotFoundError:
            pass
        else:
            os._exit(1)
    rve = spec.build(state)
    _at_temperature(rve, float(temperature))
    D = to_rve(strain_rate_fe)
    ds = rve.run(Control.rate(0.5 * (D + D.T)), duration=float(dt), n_output=1)
    return RVESpec.snapshot(rve), {
        "stress": to_fe(ds["stress"].values[-1]),
        "relative_density": rve.relative_density,
    }


def catch_up_task(
    spec: RVESpec, state: xr.Dataset, temperature: float, pressure: float, density: float
):
    """Bring an idle RVE to ``density`` by a closed-die run (adaptive FE^2; pure).

    A cluster whose RVE was idle while its points used the table has no history at its new
    density; the die interior's path (closed die at the present pressure and temperature) brings
    it there, an approximation: stress control for the first 3/4 of the way, then the closed-die
    strain rate reached, to ``density`` exactly. Already there or beyond: a short closed-die run
    for the operating point.

    Parameters
    ----------
    spec : RVESpec
    state : xarray.Dataset
        An ``RVE.state()``.
    temperature : float
        [K].
    pressure : float
        Closed-die axial pressure [Pa].
    density : float
        Target relative density [1].

    Returns
    -------
    (xarray.Dataset, dict)
        The new state and its operating point ``{"stress": 3x3 [Pa], "strain_rate": 3x3 [1/s]}``.
    """
    rve = spec.build(state)
    _at_temperature(rve, float(temperature))
    rho = rve.relative_density
    if density > rho + 1e-6:
        # stress control to 3/4 of the way (it stops at the first check past its target), then
        # the rest at the closed-die strain rate it ended with: rate control sets the volume, so
        # the RVE arrives at ``density`` exactly
        ds = rve.run(
            Control.closed_die(float(pressure)),
            final_density=float(rho + 0.75 * (density - rho)),
            n_output=1,
        )
        ez = float(ds["strain_rate"].values[-1][2, 2])
        gap = np.log(float(density) / rve.relative_density)
        if gap > 0 and ez < 0:
            ds = rve.run(Control.rate(np.diag([0.0, 0.0, ez])), duration=gap / -ez, n_output=1)
    # already there (or beyond: flagged by the caller's density record): a short run for the
    # operating point
    else:
        ds = rve.run(
            Control.closed_die(float(pressure)), duration=1e-3 * max(rve.time, 1.0), n_output=1
        )
    return RVESpec.snapshot(rve), {
        "stress": to_fe(ds["stress"].values[-1]),
        "strain_rate": to_fe(ds["strain_rate"].values[-1]),
    }


def rve_case_task(case: dict) -> xr.Dataset:
    """One RVE run of a table, :func:`homogenization.rve.run_rve_case` of ``case`` (its keyword
    arguments): a module-level function, so that dask workers import it by name."""
    return run_rve_case(**case)
