"""FE^2 runs: live DEM RVEs as the cluster micro models of :class:`fem.fe2.FE2Coupling`.

The coupling method is :mod:`fem.fe2`; this module runs it with RVEs:

- :class:`RVESpec`: everything that builds a cluster's RVE (plain data, travels with every task);
- the RVE tasks :func:`initial_state`, :func:`probe_task`, :func:`advance_task` and
  :func:`catch_up_task`: pure functions of ``(RVESpec, state Dataset, inputs)``, so a task that a
  dead worker lost is rerun by dask from the same inputs with the same result (the RVE is
  deterministic for its state with one numba thread);
- :class:`RVEClusters`: the :class:`fem.fe2.MicroModel` that submits those tasks to a dask client
  (or runs them in this process with ``client=None``);
- :func:`run_fe2`: a coupled run of the sintering window, or of a whole protocol with an
  ``outside`` table for the stages below the switch temperature (:func:`sintering_window`,
  :func:`loaded_state`, :func:`identify_outside_table`), with a checkpoint after every step (the FE
  state as JSON,
  floats written exactly, and every cluster's ``RVE.state()`` as netCDF, then a manifest,
  atomically and last; the step before is then deleted) and ``resume`` from the last manifest,
  which gives the same numbers as a run that was not interrupted;
- :func:`run_fe2_workflow`: a ``kind = "fe2"`` workflow (``multisinter fe2 WORKFLOW.toml -o DIR``).

FE axes ``(r, z, theta)`` map to RVE axes ``(x, z, y)`` (:data:`FE_TO_RVE`).
"""

from __future__ import annotations

import json
import os
import time as _time
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
import xarray as xr

from multisinter.dem.quasistatic import TOL_NECK
from multisinter.fem.die import DieConfig, DieModel
from multisinter.fem.fe2 import (
    DT_MAX,
    FE2Coupling,
    FE2Error,
    FE2State,
    check_coupling_options,
    coupled_model,
    coupling_dataset,
    outside_diagnostics,
)
from multisinter.homogenization.rve import RVE, Control, cached_packing

from .scenefile import write_atomic

__all__ = [
    "RVESpec",
    "FE2Error",
    "probe_task",
    "advance_task",
    "catch_up_task",
    "initial_state",
    "RVEClusters",
    "run_fe2",
    "FE_TO_RVE",
    "FE2Incomplete",
    "loaded_state",
    "sintering_window",
    "outside_table_cases",
    "identify_outside_table",
    "run_fe2_workflow",
    "check_fe2_checkpoint",
    "fe2_fingerprint",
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
        from multisinter.dem.material import get_material
        from multisinter.dem.simulation import ContactModel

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


def _to_rve(D):
    D = np.asarray(D, dtype=float)
    return D[np.ix_(FE_TO_RVE, FE_TO_RVE)]


def _to_fe(S):
    inv = np.argsort(FE_TO_RVE)
    return np.asarray(S)[np.ix_(inv, inv)]


def _at_temperature(rve, T):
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
        "stress": _to_fe(ds["stress"].values[-1]),
        "strain_rate": _to_fe(ds["strain_rate"].values[-1]),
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
        "stress": _to_fe(ds["stress"].values[-1]),
        "strain_rate": _to_fe(ds["strain_rate"].values[-1]),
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
    D = _to_rve(strain_rate_fe)
    ds = rve.run(Control.rate(0.5 * (D + D.T)), duration=float(dt), n_output=1)
    return RVESpec.snapshot(rve), {
        "stress": _to_fe(ds["stress"].values[-1]),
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
        "stress": _to_fe(ds["stress"].values[-1]),
        "strain_rate": _to_fe(ds["strain_rate"].values[-1]),
    }


# -- the micro models of the coupling: RVE tasks, here or on a dask cluster ------------------------
class _Runner:
    """Submit tasks to a dask client, or run them here."""

    def __init__(self, client, retries):
        self.client, self.retries = client, retries
        self.n_tasks = 0
        self._held = []  # the last map's futures

    def map(self, fn, arglists):
        self.n_tasks += len(arglists)
        if self.client is None:
            return [fn(*a) for a in arglists]
        from .tasks import run_pinned

        # one message for the map's tasks, and the last map's futures released after it: the
        # client sends at most one message per 10 ms to the scheduler, so a second submit, or a
        # submit just after a release, waited up to 10 ms (16 % of an FE^2 run of 25-130 ms maps)
        futs = self.client.map(
            run_pinned, [fn] * len(arglists), *zip(*arglists), pure=False, retries=self.retries
        )
        self._held = futs
        return self.client.gather(futs)


class RVEClusters:
    """The clusters' RVEs as a :class:`fem.fe2.MicroModel`: each request becomes one RVE task.

    Parameters
    ----------
    spec : RVESpec
        The RVE every cluster runs.
    client : distributed.Client or None
        Where the tasks run (``None``: in this process, one after the other).
    retries : int
        dask retries of a task whose worker died.
    fault_path : str, optional
        Tests: see :func:`advance_task`.
    """

    def __init__(self, spec: RVESpec, client=None, retries: int = 2, fault_path: str | None = None):
        self.spec, self.fault_path = spec, fault_path
        self.runner = _Runner(client, retries)

    @property
    def n_tasks(self) -> int:
        """Tasks submitted so far."""
        return self.runner.n_tasks

    def initial(self, temperature: float, pressure: float, presinter: float):
        """:func:`initial_state` as a task: ``(state, operating point)``."""
        return self.runner.map(initial_state, [(self.spec, temperature, pressure, presinter)])[0]

    def loaded(self, requests):
        """:func:`loaded_state` as tasks; requests ``(density, loading_time, temperature, pressure,
        presinter)``, results ``(state, operating point)``."""
        return self.runner.map(loaded_state, [(self.spec,) + tuple(r) for r in requests])

    def probe(self, requests):
        return self.runner.map(probe_task, [(self.spec, s, T, rate) for s, T, rate in requests])

    def advance(self, requests):
        return self.runner.map(
            advance_task, [(self.spec, s, T, D, dt, self.fault_path) for s, T, D, dt in requests]
        )

    def catch_up(self, requests):
        return self.runner.map(
            catch_up_task, [(self.spec, s, T, p, rho) for s, T, p, rho in requests]
        )


# -- checkpoint -----------------------------------------------------------------------------------
CHECKPOINT_FORMAT = 2  # 1: the FE state as a pickle (not read any more); 2: JSON


def _to_json(obj):
    """Plain JSON data for the FE state: arrays as ``{"__array__": dtype, "shape", "data"}``,
    tuples tagged; floats are written by ``repr`` (exact round trip, NaN/inf as JSON extensions)."""
    if isinstance(obj, np.ndarray):
        return {"__array__": obj.dtype.str, "shape": list(obj.shape), "data": obj.ravel().tolist()}
    if isinstance(obj, dict):
        bad = [k for k in obj if not isinstance(k, str)]
        if bad:
            raise FE2Error(f"checkpoint: dict key {bad[0]!r} is not a string")
        return {k: _to_json(v) for k, v in obj.items()}
    if isinstance(obj, tuple):
        return {"__tuple__": [_to_json(v) for v in obj]}
    if isinstance(obj, list):
        return [_to_json(v) for v in obj]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    if obj is None or isinstance(obj, str):
        return obj
    raise FE2Error(f"checkpoint: cannot store a {type(obj).__name__} in JSON")


def _from_json(obj):
    if isinstance(obj, dict):
        if "__array__" in obj:
            return np.array(obj["data"], dtype=np.dtype(obj["__array__"])).reshape(obj["shape"])
        if "__tuple__" in obj:
            return tuple(_from_json(v) for v in obj["__tuple__"])
        return {k: _from_json(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_from_json(v) for v in obj]
    return obj


def _write_json(obj, path):
    with open(path, "w") as f:
        json.dump(obj, f)


def _write_checkpoint(folder, step, fe, states, records, diag):
    os.makedirs(folder, exist_ok=True)
    tag = f"step{step:06d}"
    for j, st in enumerate(states):
        write_atomic(os.path.join(folder, f"{tag}_rve{j:03d}.nc"), st.to_netcdf)
    write_atomic(
        os.path.join(folder, f"{tag}_fe.json"),
        lambda tmp: _write_json(_to_json({"fe": fe, "records": records, "diag": diag}), tmp),
    )
    man = os.path.join(folder, "manifest.json")
    old = None
    if os.path.exists(man):
        with open(man) as f:
            old = json.load(f).get("tag")
    # the manifest last: a step counts only once it is complete
    write_atomic(
        man,
        lambda tmp: _write_json(
            {"format": CHECKPOINT_FORMAT, "step": step, "tag": tag, "n_clusters": len(states)}, tmp
        ),
    )
    if old and old != tag:  # the step before is superseded
        for name in os.listdir(folder):
            if name.startswith(old + "_"):
                os.remove(os.path.join(folder, name))


def _read_checkpoint(folder):
    man = os.path.join(folder, "manifest.json")
    if not os.path.exists(man):
        return None
    with open(man) as f:
        m = json.load(f)
    if m.get("format") != CHECKPOINT_FORMAT:
        raise FE2Error(
            f"checkpoint {folder!r}: format {m.get('format', 1)!r}, this version reads format "
            f"{CHECKPOINT_FORMAT} only (start the run again without resume=True)"
        )
    with open(os.path.join(folder, f"{m['tag']}_fe.json")) as f:
        d = _from_json(json.load(f))
    states = [
        xr.load_dataset(os.path.join(folder, f"{m['tag']}_rve{j:03d}.nc"))
        for j in range(m["n_clusters"])
    ]
    return d["fe"], states, d["records"], d["diag"]


# -- the driver -----------------------------------------------------------------------------------
def sintering_window(schedule, T_switch: float):
    """``(t_on, t_off)`` [s]: the part of ``schedule`` at or above ``T_switch`` [K], its ends moved
    inward to round-off so that the temperature there is not below ``T_switch`` (an RVE at a
    temperature a round-off below it would leave the Maxwell law). ``FE2Error`` if the schedule
    never reaches it."""
    try:
        w = schedule.window_at_or_above(float(T_switch))
    except ValueError as exc:
        raise FE2Error(str(exc)) from None
    if w is None:
        raise FE2Error(
            f"the schedule never reaches the switch temperature {T_switch:.2f} K: no sintering "
            "stage "
            "for the RVEs"
        )
    t_on, t_off = w
    while float(schedule.temperature(t_on)) < T_switch:
        t_on = float(np.nextafter(t_on, np.inf))
    while float(schedule.temperature(t_off)) < T_switch:
        t_off = float(np.nextafter(t_off, -np.inf))
    return t_on, t_off


def run_fe2(
    spec: RVESpec,
    schedule,
    config: DieConfig = DieConfig(),
    *,
    n_clusters: int = 1,
    presinter: float = 0.3,
    strain_step: float = 0.005,
    dt_max: float | None = None,
    table=None,
    trusted_density=None,
    client=None,
    retries: int = 2,
    checkpoint_dir=None,
    resume: bool = False,
    max_steps: int = 10_000,
    fault_path: str | None = None,
    initial: xr.Dataset | None = None,
    progress: bool = False,
    iterations: int = 4,
    tolerance: float = 0.05,
    outside=None,
    dT_max: float = DT_MAX,
    shape=None,
) -> xr.Dataset:
    """Run the die model with live RVEs (FE^2; with ``table``: adaptive),
    :class:`fem.fe2.FE2Coupling`.

    Two kinds of run:

    - **the sintering window only** (``outside`` not given): every stage of ``schedule`` is
      viscous and at or above the material's switch temperature; every cluster starts from
      :func:`initial_state` and the die's fill density is the RVE's after ``presinter``;
    - **a whole protocol** (``outside`` given, e.g. ``ProcessSchedule.hot_pressing``): outside
      the window ``[t_on, t_off]`` where the temperature is at or above ``T_switch``
      (:func:`sintering_window`: the loading at room temperature, the heating up to the switch,
      the cooling below it, the unloading) the RVE's response is not a viscous law, and the die
      runs on ``outside`` (its adaptive steps, ``config``'s options, the fill density the start
      of its compaction curve). At ``t_on`` the clusters come from a pilot solve with
      ``outside``'s coefficients, and each cluster's RVE is compacted at room temperature to the
      cluster's density, heated and presintered at the
      cluster's mean axial stress (:func:`loaded_state`); in the window the run
      is coupled as in the first kind; from ``t_off`` on ``outside`` again.

    Parameters
    ----------
    spec : RVESpec
        The RVE of every cluster.
    schedule
        The process schedule (e.g. ``dem.schedule.ProcessSchedule``).
    config : fem.DieConfig
        The die model; its ``fill_density`` is replaced by the RVE's after ``presinter`` (or by
        ``outside``'s fill density).
    n_clusters : int
        Number of clusters (at most; empty ones are dropped).
    presinter : float
        Closed-die run of the RVE at the window's first temperature and pressure before the
        first coupled step [s] (:func:`initial_state`, :func:`loaded_state`).
    strain_step : float
        Largest volumetric strain of a point per step, in (0, 0.05] [1].
    dt_max : float, optional
        Largest step [s] (default: a tenth of the window).
    table : homogenization.table.TableMaterial, optional
        Points inside its trusted region take its coefficients (adaptive FE^2).
    trusted_density : (float, float), optional
        Narrows the table's density range [1].
    client : distributed.Client, optional
        Where the RVE tasks run (``None``: in this process).
    retries : int
        dask retries of a task whose worker died.
    checkpoint_dir : str, optional
        Folder of the checkpoint written after every coupled step (a resumed whole protocol
        runs its part before the window again: it is the same, deterministic die run).
    resume : bool
        Continue from the checkpoint in ``checkpoint_dir`` (if there is one).
    max_steps : int
        Stop after this many coupled steps (a whole protocol then stops inside its window).
    fault_path : str, optional
        Tests: see :func:`advance_task`.
    initial : (xarray.Dataset, dict), optional
        The result of :func:`initial_state`, if already computed (the window-only kind).
    progress : bool
        Show a progress bar.
    iterations : int
        Most solves and RVE advances per step (1: explicit coupling).
    tolerance : float
        Accept a step once every RVE's step-mean stress is within ``tolerance`` x the punch
        pressure of the FE stress at its cluster (:func:`fem.fe2.coupling_residual`) [1].
    outside : homogenization.table.TableMaterial, optional
        The die's material outside the sintering window (a whole protocol): a table with a
        compaction curve when the schedule has a stage of ``config.compaction_stages``, best
        identified from runs of the same RVE.
    dT_max : float
        Largest temperature change of a coupled step [K] (the RVEs and the solve take the
        temperature of the step's start).
    shape : material point or False, optional
        Carries each cluster's coefficients to its points' densities by its density dependence
        (:class:`fem.fe2.FE2Coupling`; default: ``outside`` in a whole protocol, where the
        points of a cluster drift apart in density over the hold, else none; ``False``: none).

    Returns
    -------
    xarray.Dataset
        The die Dataset of :func:`fem.output.to_dataset` plus the FE^2 diagnostics
        (:func:`fem.fe2.coupling_dataset`; ``rve_coupled`` 0 outside the window) and attrs
        ``fe2_*``.
    """
    opts = dict(
        n_clusters=n_clusters,
        strain_step=strain_step,
        dt_max=dt_max,
        iterations=iterations,
        tolerance=tolerance,
        table=table,
        trusted_density=trusted_density,
        dT_max=dT_max,
    )
    t_on, t_off = _check_inputs(spec, schedule, config, presinter, outside, opts)
    if outside is not None and initial is not None:
        raise FE2Error(
            "initial is the start of a window-only run; a whole protocol (outside given) starts "
            "every "
            "cluster's RVE from loaded_state"
        )
    with warnings.catch_warnings():
        if (
            outside is not None
        ):  # the outside table's clamped points are counted, not warned about one by one
            from multisinter.homogenization.table import TableExtrapolationWarning

            warnings.simplefilter("ignore", TableExtrapolationWarning)
            if hasattr(outside, "extrapolated"):
                outside.extrapolated = 0
        micro = RVEClusters(spec, client, retries, fault_path)
        wall0 = _time.perf_counter()
        b = np.asarray(schedule.boundaries, float)
        saved = _read_checkpoint(checkpoint_dir) if (resume and checkpoint_dir) else None
        pre = post = None
        if outside is not None:
            rho_fill = (
                float(outside.fill_density)
                if getattr(outside, "has_compaction", False)
                else config.fill_density
            )
            out_cfg = replace(config, fill_density=rho_fill)
            if t_on > b[0]:
                pre = DieModel(outside, schedule, out_cfg)
                pre.run(t_stop=t_on)
        elif saved is None:
            T0, p0 = float(schedule.temperature(t_on)), float(schedule.pressure(t_on))
            s0, op0 = initial if initial is not None else micro.initial(T0, p0, presinter)
            rho_fill = spec.build(s0).relative_density
        else:
            rho_fill = saved[0]["rho_fill"]
        window = t_off - t_on
        model = coupled_model(schedule, config, rho_fill, _provenance(spec, presinter, **opts))
        coupling = FE2Coupling(
            model,
            micro,
            schedule,
            strain_step=strain_step,
            dt_max=float(dt_max) if dt_max is not None else 0.1 * window,
            iterations=iterations,
            tolerance=tolerance,
            max_steps=max_steps,
            table=table,
            trusted_density=trusted_density,
            dT_max=dT_max,
            t_start=t_on,
            t_stop=t_off,
            shape=(outside if shape is None else shape) or None,
        )
        if saved is not None:
            st, diag = _restored(saved, model)
        elif outside is None:
            st, diag = coupling.start(s0, op0, n_clusters), []
        else:
            st, diag = (
                _start_window(
                    coupling, micro, outside, pre, t_on, n_clusters, presinter, schedule, config
                ),
                [],
            )
        st, diag = _march(coupling, st, diag, checkpoint_dir, rho_fill, progress)
        k, nq = len(st.states), int(model.mass_q.size)
        if outside is not None:
            if st.t >= t_off * (1 - 1e-12) and t_off < b[-1] * (1 - 1e-12):
                post = DieModel(outside, schedule, out_cfg)
                post.run(t_start=t_off, X0=st.X)
            before = (
                pre.records[:-1] if pre is not None else []
            )  # its last state is the window's first
            after = post.records[1:] if post is not None else []
            model.records = before + model.records + after
            diag = (
                outside_diagnostics(before, k, nq)
                + diag
                + outside_diagnostics(after, k, nq, int(diag[-1]["catch_ups"]))
            )
        model.wall_time = _time.perf_counter() - wall0
        ds = coupling_dataset(model, diag, st.labels)
        ds.attrs |= {
            "fe2_tasks": int(micro.n_tasks),
            "fe2_rve_catch_ups": int(diag[-1]["catch_ups"]),
            "fe2_n_clusters_used": int(k),
            "fe2_steps": int(st.step),
            "fe2_initial_relative_density": float(rho_fill),
            "fe2_window_start_s": float(t_on),
            "fe2_window_end_s": float(t_off),
            "fe2_dT_max_K": float(dT_max),
            "fe2_outside_material": ""
            if outside is None
            else getattr(outside, "name", type(outside).__name__),
            "fe2_shape_material": ""
            if coupling.shape is None
            else getattr(coupling.shape, "name", type(coupling.shape).__name__),
        }
        if outside is not None:
            ds.attrs |= {
                f"fe2_outside_{key}": v
                for key, v in outside.attrs().items()
                if key != "material_point"
            }
            ds.attrs["fe2_outside_extrapolated_points"] = int(getattr(outside, "extrapolated", 0))
        return ds


def outside_table_cases(
    spec: RVESpec,
    pressure: float = 30e6,
    final_density: float = 0.88,
    compaction_pressure: float = 50e6,
    max_strain: float = 0.4,
    n_output: int = 20,
) -> list:
    """The RVE runs (keyword arguments of :func:`homogenization.rve.run_rve_case`) of the table a
    whole-protocol FE^2 run takes outside its window: the packing and scheme of ``spec``; free
    sintering (to 0.70), hydrostatic at 5 and 30 MPa and at ``pressure`` (the fit of ``K`` and
    ``sigma_s`` above the free-sintering run needs two levels at least), closed die at
    ``pressure`` (each to ``final_density``) and a room-temperature closed-die compaction to
    ``compaction_pressure`` (above the process pressure, so that the loading stays on the curve)
    [Pa]."""
    material = dict(spec.material) or None  # the spec's packing: the same key of cached_packing
    common = dict(
        n_particles=int(len(spec.radii)),
        seed=int(spec.seed),
        elastic=spec.elastic,
        material=material,
        inertia_target=float(spec.inertia_target),
        integrator=spec.integrator,
        implicit_tol=float(spec.implicit_tol),
        n_output=int(n_output),
        max_strain=float(max_strain),
    )
    levels = sorted({5e6, 30e6, float(pressure)})
    return (
        [dict(control="free_sintering", final_density=0.70, **common)]
        + [
            dict(control="hydrostatic", pressure=q, final_density=float(final_density), **common)
            for q in levels
        ]
        + [
            dict(
                control="closed_die",
                pressure=float(pressure),
                final_density=float(final_density),
                **common,
            ),
            dict(control="compaction", pressure=float(compaction_pressure), **common),
        ]
    )


def identify_outside_table(spec: RVESpec, client=None, **kw) -> xr.Dataset:
    """The table of :func:`outside_table_cases` (``kw``), its runs as dask tasks on ``client``
    (``None``: here), identified by :func:`homogenization.identify.identify_table`."""
    from multisinter.homogenization.identify import identify_table

    cases = outside_table_cases(spec, **kw)
    if client is None:
        runs = [_run_case(c) for c in cases]
    else:
        from .tasks import run_pinned

        runs = client.gather([client.submit(run_pinned, _run_case, c, pure=False) for c in cases])
    return identify_table(runs)


def _run_case(case: dict) -> xr.Dataset:
    from multisinter.homogenization.rve import run_rve_case

    return run_rve_case(**case)


def _start_window(coupling, micro, outside, pre, t_on, n_clusters, presinter, schedule, config):
    """The coupling state at ``t_on`` of a whole protocol: the clusters of a pilot solve with the
    outside material's coefficients on the die's state there, each cluster's RVE loaded to its
    density and presintered at its mean axial stress in that solve (:func:`loaded_state`)."""
    model = coupling.model
    X = pre.records[-1]["X"].copy() if pre is not None else model.mesh0.doflocs.copy()
    T, p = float(schedule.temperature(t_on)), float(schedule.pressure(t_on))
    dV = model.point_volumes(X)
    c = outside.viscous_coefficients(np.minimum(model.mass_q / dV, 1.0 - 1e-9), T)
    labels, ev = coupling.pilot_labels(
        t_on, X, (c.shear_viscosity, c.bulk_viscosity, c.sintering_stress), n_clusters, solve=True
    )
    k = int(labels.max()) + 1
    rho_c = [float(np.sum(model.mass_q[labels == j]) / np.sum(dV[labels == j])) for j in range(k)]
    # each RVE's presinter at its cluster's mean axial stress (with wall friction below the punch's)
    p_c = [
        float(-np.sum(ev["sigma"][1][labels == j] * dV[labels == j]) / np.sum(dV[labels == j]))
        for j in range(k)
    ]
    b = np.asarray(schedule.boundaries, float)
    loading = (
        sum(
            float(min(b[i + 1], t_on) - b[i])
            for i, n in enumerate(schedule.names)
            if n in config.compaction_stages and b[i] < t_on
        )
        or 60.0
    )
    got = micro.loaded(
        [(rho, loading, T, max(pc, 1e-3 * p), presinter) for rho, pc in zip(rho_c, p_c)]
    )
    return FE2State(X, t_on, 0, labels, [g[0] for g in got], [g[1] for g in got], np.zeros(k, bool))


def _check_inputs(spec, schedule, config, presinter, outside, opts):
    """Every input of :func:`run_fe2` checked before any work: :class:`FE2Error` naming the first
    bad one. Returns the coupled window ``(t_on, t_off)`` [s]."""
    if not isinstance(spec, RVESpec):
        raise FE2Error(f"spec must be a workflows.fe2.RVESpec, got {type(spec).__name__}")
    if not (np.isfinite(presinter) and presinter >= 0):
        raise FE2Error(f"presinter must be >= 0 s, got {presinter!r}")
    from multisinter.dem.material import get_material

    mat = get_material(**spec.material)
    b = np.asarray(schedule.boundaries, float)
    if outside is None:
        check_coupling_options(schedule, config, **opts)
        T0 = float(schedule.temperature(0.0))
        if T0 < mat.T_switch:
            raise FE2Error(
                f"schedule starts at {T0:.2f} K, below the switch temperature {mat.T_switch:.2f} K "
                "of the "
                "viscous contacts: FE^2 needs a sintering state (or give `outside`, the die's "
                "material "
                "outside the sintering window, for a whole protocol)"
            )
        return float(b[0]), float(b[-1])
    if not hasattr(outside, "viscous_coefficients") or not hasattr(outside, "compaction_tangent"):
        raise FE2Error(
            f"outside must be a material point (e.g. a homogenization.table.TableMaterial), got "
            f"{type(outside).__name__}"
        )
    t_on, t_off = sintering_window(schedule, mat.T_switch)
    check_coupling_options(schedule, config, window=(t_on, t_off), **opts)
    comp = [
        n for n, t0 in zip(schedule.names, b[:-1]) if n in config.compaction_stages and t0 < t_on
    ]
    if comp and not getattr(outside, "has_compaction", True):
        raise FE2Error(
            f"outside has no compaction curve, and the schedule's stages {comp} are compaction "
            "stages "
            "of the die model: give a table identified with a 'compaction' RVE run"
        )
    if not presinter > 0:
        raise FE2Error(
            f"presinter must be > 0 s (the operating point of the first step), got {presinter!r}"
        )
    return t_on, t_off


def _provenance(
    spec, presinter, *, n_clusters, strain_step, iterations, tolerance, table, **_
) -> dict:
    """The attrs the coupled model's material reports (``material_point``, ``fe2_*``)."""
    attrs = {
        "material_point": "fe2" if table is None else "fe2_adaptive",
        "fe2_n_clusters": int(n_clusters),
        "fe2_n_particles": int(len(spec.radii)),
        "fe2_seed": int(spec.seed),
        "fe2_presinter_s": float(presinter),
        "fe2_strain_step": float(strain_step),
        "fe2_probe_strain": float(spec.probe_strain),
        "fe2_integrator": spec.integrator,
        "fe2_implicit_tol": float(spec.implicit_tol),
        "fe2_max_iterations": int(iterations),
        "fe2_tolerance": float(tolerance),
    }
    if table is not None:
        attrs |= {f"fe2_{k}": v for k, v in table.attrs().items() if k != "material_point"}
    return attrs


def _restored(saved, model):
    """The coupling state and diagnostics of a checkpoint; the model gets its records back."""
    fe, states, records, diag = saved
    model.records = list(records)
    catch_ups = int(diag[-1]["catch_ups"]) if diag else 0
    return FE2State(
        fe["X"], fe["t"], fe["step"], fe["labels"], states, fe["ops"], fe["idle"], catch_ups
    ), diag


def _march(coupling: FE2Coupling, st: FE2State, diag: list, checkpoint_dir, rho_fill, progress):
    """Step to the end of the schedule (or ``max_steps``), a checkpoint after every step.
    Returns the last state and the diagnostics of every recorded step."""
    from tqdm import tqdm

    bar = tqdm(
        total=coupling.t_end - coupling.t_begin,
        desc=f"FE2 k={len(st.states)}",
        disable=not progress,
        leave=False,
    )
    while True:
        new, d = coupling.step(st)
        diag.append(d)
        if new is None:
            break
        bar.update(new.t - st.t)
        st = new
        if checkpoint_dir:
            fe = {
                "X": st.X,
                "t": st.t,
                "step": st.step,
                "labels": st.labels,
                "ops": list(st.ops),
                "idle": st.idle.copy(),
                "rho_fill": rho_fill,
            }
            _write_checkpoint(checkpoint_dir, st.step, fe, st.states, coupling.model.records, diag)
    bar.close()
    return st, diag


# -- the workflow (``multisinter fe2 WORKFLOW.toml -o DIR``)
# ----------------------------------------
FE2_RESULT = "fe2.nc"  # DIR/fe2.nc
CHECKPOINT = (
    "checkpoint"  # DIR/checkpoint/ (manifest.json, the last step's FE state and RVE states)
)
CHECKPOINT_TAG = "workflow.json"  # in DIR/checkpoint/: the inputs the checkpoint belongs to


# DIR/density_vs_time.png: mean density, cells' range, Table 2 where it applies
FE2_PLOT = "density_vs_time.png"


def _plot_result(ds, path, log):
    """The mean relative density of an FE^2 result against process time, the cells' range, the
    stages, the coupled window's edges (a whole protocol) and the paper's measured points where
    they apply (a plotting failure is logged: the result is already written)."""
    try:
        from multisinter import workflows  # noqa: F401 - ds.sinter

        from .report import plot_density_history

        try:
            measured = ds.sinter.compare_measured()
        except (
            KeyError,
            ValueError,
        ):  # no heating and hold stage, or a pressure the paper did not measure
            measured = None
        window = None
        if ds.attrs.get("fe2_outside_material"):  # a whole protocol: mark the window of live RVEs
            window = (
                float(ds.attrs["fe2_window_start_s"]),
                float(ds.attrs["fe2_window_end_s"]),
                "RVEs coupled (T >= T_switch)",
            )
        plot_density_history(
            ds, path, comparison=measured, label="FE$^2$, mean relative density", window=window
        )
        log.info("plot: %s", path)
    except Exception as exc:  # noqa: BLE001
        log.warning("the plot %s was not written: %s", path, exc)


# DIR/outside_table.nc: the identified outside table of fe2.protocol = "full"
OUTSIDE_TABLE = "outside_table.nc"


def _outside_table(wf, spec, client, out, sched, resume):
    """The outside table of a ``fe2.protocol = "full"`` workflow: ``fe2.table`` read (relative to
    the workflow file), or identified from the clusters' RVE (:func:`identify_outside_table`, its
    runs on ``client``) and written to ``out/OUTSIDE_TABLE`` (read back when resuming)."""
    from pathlib import Path

    from multisinter.homogenization.table import TableMaterial

    from .logs import get_logger
    from .scenefile import SceneError

    log = get_logger("fe2")
    src = wf.section("fe2").get("table", "identify")
    if src == "identify":
        path = Path(out) / OUTSIDE_TABLE
        if resume and path.is_file():
            ds = xr.load_dataset(path)
            log.info("outside table: %s (identified by the interrupted run)", path)
        else:
            t0 = _time.perf_counter()
            ds = identify_outside_table(
                spec,
                client,
                pressure=float(np.max([s.p_end for s in sched.stages])),
                final_density=float(wf.section("fe2").get("table_final_density", 0.88)),
            )
            write_atomic(path, ds.to_netcdf)
            log.info(
                "outside table identified from the clusters' RVE in %.1f s: %s",
                _time.perf_counter() - t0,
                path,
            )
    else:
        path = Path(src).expanduser()
        if not path.is_absolute() and wf.path is not None:
            path = Path(wf.path).parent / path
        try:
            ds = xr.load_dataset(path)
        except (OSError, ValueError) as exc:
            raise SceneError(
                f"fe2.table: cannot read the constitutive table {path}: {exc}",
                path=wf.path,
                key="fe2.table",
                value=src,
            ) from None
        log.info("outside table: %s", path)
    try:
        return TableMaterial(ds, extrapolation="olevsky")
    except (KeyError, ValueError) as exc:
        raise SceneError(
            f"fe2.table: {path} is not a constitutive table: {exc}",
            path=wf.path,
            key="fe2.table",
            value=src,
        ) from None


class FE2Incomplete(RuntimeError):
    """The run stopped before the end of its schedule (``fe2.max_steps``); its checkpoint is
    kept."""


def fe2_fingerprint(wf) -> dict:
    """The inputs that decide an FE^2 run's numbers.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        A validated ``kind = "fe2"`` workflow.

    Returns
    -------
    dict
        Its configuration without [cluster] (where the tasks run), ``fe2.max_steps`` (how far it
        goes) and the run's name and description.
    """
    from .store import canonical_json

    cfg = json.loads(canonical_json(wf.config))
    cfg.pop("cluster", None)
    cfg.get("fe2", {}).pop("max_steps", None)
    for k in ("name", "description"):
        cfg.get("workflow", {}).pop(k, None)
    return cfg


def check_fe2_checkpoint(wf, out, resume: bool):
    """Check the checkpoint folder before any work.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        The workflow to run.
    out : str or pathlib.Path
        The output folder.
    resume : bool
        ``True``: ``out/checkpoint`` must hold the checkpoint of a run of the same inputs
        (:func:`fe2_fingerprint`); ``False``: it must hold none (a run that was interrupted).

    Returns
    -------
    pathlib.Path
        The checkpoint folder. A problem is a :class:`workflows.scenefile.SceneError`.
    """
    from pathlib import Path

    from .scenefile import SceneError

    ck = Path(out) / CHECKPOINT
    man = ck / "manifest.json"
    if resume:
        if not man.is_file():
            raise SceneError(
                f"--resume: there is no checkpoint {ck} to continue from (start the run without "
                "--resume)"
            )
        tag = ck / CHECKPOINT_TAG
        if tag.is_file():
            try:
                written = json.loads(tag.read_text())
            except (OSError, ValueError):
                written = None
            now = fe2_fingerprint(wf)
            if written is not None and written != now:
                diff = sorted(
                    f"{s}.{k}"
                    for s in set(written) | set(now)
                    for k in set(written.get(s, {})) | set(now.get(s, {}))
                    if written.get(s, {}).get(k) != now.get(s, {}).get(k)
                )
                raise SceneError(
                    f"--resume: the checkpoint {ck} was written for other inputs (differs in "
                    f"{', '.join(diff[:5]) or 'its sections'}); resume with the same workflow and "
                    "--set (fe2.max_steps and [cluster] may change), or remove it to start afresh",
                    path=wf.path,
                )
    elif man.exists():
        raise SceneError(
            f"-o {out}: holds the checkpoint of an FE^2 run that did not finish ({ck}): give "
            "--resume "
            "to continue from it, or remove it to start afresh",
            path=wf.path,
        )
    return ck


def run_fe2_workflow(
    wf,
    out,
    client=None,
    scheduler=None,
    n_workers=None,
    retries=None,
    resume: bool = False,
    progress: bool = True,
) -> xr.Dataset:
    """Run a ``kind = "fe2"`` workflow into a folder.

    :func:`run_fe2` of its [fe2], [protocol] (the hold, or the whole schedule with
    ``fe2.protocol = "full"``: :meth:`workflows.workflow.Workflow.fe2_schedule`; then the outside
    table of ``fe2.table``, by default identified into ``out/outside_table.nc``), [material] and
    [fem]; checkpoints in
    ``out/checkpoint/`` after every step, the result in ``out/fe2.nc`` (atomic; the checkpoint
    is removed then), the log in ``out/run.log``.

    Parameters
    ----------
    wf : workflows.workflow.Workflow
        The validated workflow.
    out : str or pathlib.Path
        The output folder.
    client : distributed.Client or False, optional
        Where the tasks run (``False``: in this process).
    scheduler : str, optional
        Without ``client``: the address of a dask scheduler (else [cluster]).
    n_workers : int, optional
        Without ``client`` and scheduler: workers of a local cluster (else [cluster], else
        ``min(cores, n_clusters)``; one worker runs the tasks in this process).
    retries : int, optional
        dask retries of a lost task (default: the workflow's).
    resume : bool
        Continue from the checkpoint (the same numbers as a run that was not interrupted).
    progress : bool
        Show a progress bar.

    Returns
    -------
    xarray.Dataset
        The result written to ``out/fe2.nc``. A run that reaches ``fe2.max_steps`` before the
        end of the schedule raises :class:`FE2Incomplete` (its checkpoint kept).
    """
    import shutil
    from pathlib import Path

    from .logs import get_logger, run_log
    from .pipeline import _prepare
    from .scenefile import SceneError
    from .sweep import available_cores, dask_client

    if wf.kind != "fe2":
        raise SceneError(
            f"workflow.kind is {wf.kind!r}; an FE^2 run is a kind = 'fe2' workflow",
            path=wf.path,
            key="workflow.kind",
            value=wf.kind,
        )
    out = Path(out)
    ck = check_fe2_checkpoint(wf, out, resume)
    spec_kw, run_kw = wf.fe2_options()
    sched = wf.fe2_schedule()
    cfg = DieConfig(
        **{k: (tuple(v) if isinstance(v, list) else v) for k, v in wf.fem_config().items()}
    )
    cl = wf.section("cluster")
    address = scheduler or cl.get("scheduler")
    workers = (
        n_workers or cl.get("n_workers") or min(available_cores(), int(run_kw.get("n_clusters", 1)))
    )
    retries = wf.retries if retries is None else retries
    log = get_logger("fe2")
    _prepare(out, wf)
    with run_log(out):
        log.info(
            "FE^2 workflow %r into %s (%s)",
            wf.name,
            out,
            "resumed from its checkpoint" if resume else "started",
        )
        ck.mkdir(parents=True, exist_ok=True)
        write_atomic(ck / CHECKPOINT_TAG, lambda tmp: _write_json(fe2_fingerprint(wf), tmp))
        spec = RVESpec.from_packing(**spec_kw)

        def go(c):
            kw = dict(run_kw)
            if wf.fe2_protocol == "full":
                kw["outside"] = _outside_table(wf, spec, c, out, sched, resume)
            return run_fe2(
                spec,
                sched,
                cfg,
                client=c,
                retries=retries,
                checkpoint_dir=str(ck),
                resume=resume,
                progress=progress,
                **kw,
            )

        try:
            if client is not None:
                ds = go(client or None)
            elif address is None and workers == 1:
                log.info("the RVE tasks run in this process (one worker)")
                ds = go(None)
            else:
                with dask_client(address, None if address else workers) as c:
                    ds = go(c)
        except BaseException:
            if (ck / "manifest.json").is_file():
                log.warning(
                    "the run stopped; its checkpoint %s is kept (--resume continues from it)", ck
                )
            raise
        t_end = float(sched.duration)
        t = float(ds["time"].values[-1])
        if t < t_end * (1 - 1e-9):
            msg = (
                f"fe2.max_steps = {run_kw.get('max_steps', 10_000)} steps reached at t = {t:.6g} s "
                "of the "
                f"{t_end:g} s {'schedule' if wf.fe2_protocol == 'full' else 'hold'}; the "
                f"checkpoint {ck} is kept: run again with --resume (and a larger "
                "fe2.max_steps) to continue"
            )
            log.error(msg)
            raise FE2Incomplete(msg)
        ds.attrs.update({"workflow": wf.name, "workflow_file": str(wf.path) if wf.path else ""})
        write_atomic(out / FE2_RESULT, ds.to_netcdf)
        shutil.rmtree(ck)
        _plot_result(ds, out / FE2_PLOT, log)
        log.info(
            "FE^2: %s (mean relative density %.4f at the end, %d coupled steps)",
            out / FE2_RESULT,
            float(ds["mean_relative_density"].values[-1]),
            int(ds.attrs["fe2_steps"]),
        )
    return ds
