"""Concurrent FE^2: live DEM RVEs as the material of the axisymmetric die model (issue 7).

The die model (``fem``) sees a material only through the material-point protocol; this module
drives it step by step and supplies, per step, coefficients measured on live RVEs:

- **Clusters.** The quadrature points are grouped into ``n_clusters`` clusters by state: 1-D
  k-means (volume weighted) of the volumetric strain rate of a pilot solve, i.e. the rate at
  which each point's density state moves (at t = 0 the fill is homogeneous, so density itself
  cannot separate the points; the rate does, and the density field follows it). Membership is
  fixed for the run, so each cluster's RVE carries the history of the same material. The
  clustering error is measured by running a finer ``n_clusters`` (``benchmarks/fe2_comparison.py``)
  and reported per run as the largest volume-weighted density spread inside a cluster
  (``cluster_density_spread``).
- **Step** (explicit Euler in the node positions, strain-adapted: ``dt = strain_step / max|tr D|``
  clipped to ``dt_max`` and the end of the schedule):

  1. every active cluster's RVE is probed (:meth:`homogenization.rve_material.RVEMaterial.viscous_coefficients`
     on a copy restored from the cluster's ``RVE.state()``) for ``G, K, sigma_s`` at the cluster's
     last strain rate;
  2. one quasi-static solve (``fem.DieModel.evaluate``) with those coefficients at the points;
  3. the mesh moves by ``dt v``; each cluster's RVE is advanced by ``dt`` under strain-rate
     control with the cluster's rate: volumetric part ``ln(V_c(t+dt)/V_c(t))/dt`` (exact, so the
     RVE's density is the cluster's mass-weighted density), deviatoric part the volume-weighted
     mean of the points' ``dev D``. FE axes ``(r, z, theta)`` map to RVE ``(x, z, y)``;
  4. implicit coupling (``iterations`` > 1): if an RVE's step-mean stress differs from the FE
     stress at its cluster by more than ``tolerance`` x p (:func:`coupling_residual`), its law is
     put through the RVE's new operating point (same probed tangent) and 2-3 are redone from the
     step's start state (a secant iteration on the cluster's rate). ``iterations=1`` is the
     explicit coupling, whose RVE stress oscillated step to step (-56 .. -13 MPa around -30 MPa
     in the frictionless one-cluster case; implicit: -31.3 .. -29.8 MPa).

- **Tasks.** Probes and advances are pure functions of ``(RVESpec, state Dataset, inputs)``
  (:func:`probe_task`, :func:`advance_task`); they run as dask tasks on a given client (or in
  this process with ``client=None``). A worker that dies mid-step only loses a task that dask
  reruns from the same inputs: the result is the same (the RVE is deterministic for its state
  and a thread count of 1).
- **Checkpoint** (``checkpoint_dir``): after every step the FE state (positions, time, step,
  records; JSON, floats written exactly) and every cluster's ``RVE.state()`` (netCDF) are
  written, then a manifest (atomic rename, last; the step before is then deleted);
  ``resume=True`` continues from the last manifest and gives the same numbers as a run that was
  not interrupted.
- **Adaptivity** (``table``): a point whose density and temperature lie inside the table's
  trusted region (``TableMaterial.density_range`` and temperatures, optionally narrowed by
  ``trusted_density``) takes the table's coefficients; only clusters with a point outside call
  their RVE. A cluster whose RVE was idle while its points used the table has no history at the
  new density: its RVE is brought there by a closed-die run at the present pressure and
  temperature (the die interior's path; an approximation, flagged in ``rve_catch_up``).
"""
from __future__ import annotations

import json
import os
import time as _time
from dataclasses import dataclass, field, replace

import numpy as np
import xarray as xr

from fem.die import DieConfig, DieModel
from fem.forms import TWO_PI, to_tensor
from fem.output import to_dataset
from homogenization.material_point import VISCOUS, LinearViscous, MaterialPointBase, check_relative_density
from homogenization.rve import RVE, Control, _cached_packing

from .scenefile import write_atomic

__all__ = ["RVESpec", "FE2Error", "probe_task", "advance_task", "catch_up_task", "initial_state", "operating_coefficients", "run_fe2",
           "cluster_1d", "FE_TO_RVE"]

FE_TO_RVE = np.array([0, 2, 1])  # RVE axis (x, y, z) <- FE component (r, theta, z)


class FE2Error(ValueError):
    """Bad input to the FE^2 driver (names the offending key and value)."""


@dataclass(frozen=True, eq=False)
class RVESpec:
    """Everything that builds a cluster's RVE (plain data; travels with every task)."""

    positions: np.ndarray
    radii: np.ndarray
    H: np.ndarray
    seed: int = 0
    elastic: str = "hertz"
    material: dict = field(default_factory=dict)
    inertia_target: float = 2e-3
    probe_strain: float = 2e-3

    @classmethod
    def from_packing(cls, n_particles: int = 250, seed: int = 0, jamming_pressure: float = 0.1e6,
                     elastic: str = "hertz", material: dict | None = None, **kw) -> "RVESpec":
        """The jammed packing of :func:`homogenization.rve.generate_rve` (cached per process)."""
        if int(n_particles) < 20:
            raise FE2Error(f"RVESpec: n_particles must be >= 20, got {n_particles!r}")
        pos, rad, H = _cached_packing(int(n_particles), int(seed), float(jamming_pressure), elastic,
                                      json.dumps(material or {}, sort_keys=True))
        return cls(np.array(pos), np.array(rad), np.array(H), int(seed), elastic, dict(material or {}), **kw)

    def build(self, state: xr.Dataset | None = None) -> RVE:
        from dem.material import get_material
        from dem.simulation import ContactModel

        rve = RVE(self.positions, self.radii, self.H, get_material(**self.material), ContactModel(self.elastic),
                  seed=self.seed, inertia_target=self.inertia_target)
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
    """The RVE state every cluster starts from: the packing at ``temperature`` after a closed-die
    run at ``pressure`` for ``presinter`` seconds (the jammed packing has no necks: its first
    response to the load is the instantaneous contact indentation, not a linear viscous law,
    so the FE^2 run starts once the necks carry the load). Returns ``(state, operating point)``:
    the stress and strain rate (3x3, FE order) of the last part of that run."""
    rve = spec.build()
    rve.set_temperature(float(temperature))
    if presinter <= 0:
        raise FE2Error(f"presinter must be > 0 s (the operating point of the first step), got {presinter!r}")
    ds = rve.run(Control.closed_die(float(pressure)), duration=float(presinter), n_output=1)
    return RVESpec.snapshot(rve), {"stress": _to_fe(ds["stress"].values[-1]), "strain_rate": _to_fe(ds["strain_rate"].values[-1])}


def probe_task(spec: RVESpec, state: xr.Dataset, temperature: float, rate: float) -> np.ndarray:
    """``[G, K, sigma_s]`` of the RVE in ``state`` (probed copies; pure)."""
    e1 = abs(float(rate))
    if not (np.isfinite(e1) and e1 > 0):
        raise FE2Error(f"probe rate must be > 0 1/s, got {rate!r}")
    out = []
    for D in (-e1 / 3 * np.eye(3), -2 * e1 / 3 * np.eye(3), e1 * np.diag([0.5, 0.5, -1.0])):
        rve = spec.build(state)  # every probe from the same state (the scheme of RVEMaterial.viscous_coefficients)
        _at_temperature(rve, float(temperature))
        ds = rve.run(Control.rate(D), duration=spec.probe_strain / e1, n_output=4)
        out.append((D, ds["stress"].values[2:].mean(axis=0)))  # the second half: the contacts have relaxed
    (D1, S1), (D2, S2), (D3, S3) = out
    sm1, sm2 = np.trace(S1) / 3, np.trace(S2) / 3
    K = (sm2 - sm1) / (np.trace(D2) - np.trace(D1))
    s = sm1 - K * np.trace(D1)
    Sd, Dd = S3 - np.trace(S3) / 3 * np.eye(3), D3 - np.trace(D3) / 3 * np.eye(3)
    G = float(np.sum(Sd * Dd) / (2.0 * np.sum(Dd * Dd)))
    return np.array([G, K, s])


def advance_task(spec: RVESpec, state: xr.Dataset, temperature: float, strain_rate_fe, dt: float,
                 fault_path: str | None = None):
    """Advance the RVE in ``state`` by ``dt`` under the strain rate ``strain_rate_fe`` (3x3, FE
    order r, z, theta). Returns ``(new state, {"stress": 3x3 FE order (mean over the step),
    "relative_density": ...})``. ``fault_path`` (tests): if that file exists, delete it and kill
    this worker process, once."""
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
    return RVESpec.snapshot(rve), {"stress": _to_fe(ds["stress"].values[-1]), "relative_density": rve.relative_density}


def catch_up_task(spec: RVESpec, state: xr.Dataset, temperature: float, pressure: float, density: float):
    """Bring an idle RVE to ``density`` by a closed-die run at ``pressure`` (adaptivity): stress
    control for the first 3/4, then the closed-die strain rate reached, to ``density`` exactly."""
    rve = spec.build(state)
    _at_temperature(rve, float(temperature))
    rho = rve.relative_density
    if density > rho + 1e-6:
        # stress control to 3/4 of the way (it stops at the first check past its target), then
        # the rest at the closed-die strain rate it ended with: rate control sets the volume, so
        # the RVE arrives at ``density`` exactly
        ds = rve.run(Control.closed_die(float(pressure)), final_density=float(rho + 0.75 * (density - rho)),
                     n_output=1)
        ez = float(ds["strain_rate"].values[-1][2, 2])
        gap = np.log(float(density) / rve.relative_density)
        if gap > 0 and ez < 0:
            ds = rve.run(Control.rate(np.diag([0.0, 0.0, ez])), duration=gap / -ez, n_output=1)
    else:  # already there (or beyond: flagged by the caller's density record): a short run for the operating point
        ds = rve.run(Control.closed_die(float(pressure)), duration=1e-3 * max(rve.time, 1.0), n_output=1)
    return RVESpec.snapshot(rve), {"stress": _to_fe(ds["stress"].values[-1]), "strain_rate": _to_fe(ds["strain_rate"].values[-1])}


def operating_coefficients(probe, op) -> np.ndarray:
    """``[G, K, sigma_s]`` for the next step from the probed tangent and the RVE's last operating
    point ``op`` (its stress and strain rate over the last step): ``K`` is the probed tangent,
    ``sigma_s = sigma_m - K e_dot`` puts the law through the operating point, and ``G`` is the
    secant ``sigma' : D' / (2 D' : D')`` there (the probed ``G`` where the deviator is negligible).
    Why: the RVE's rate response is not linear, so the intercept of two probes (the probed
    ``sigma_s``) is not the stress at the operating rate (it came out at -13 MPa for a 250-particle
    RVE at 0.65 and 1400 degC, where the closed-die run says the law must give -30 MPa at its own
    rate); through the operating point, one explicit step is one secant iteration on the rate."""
    G, K, _ = (float(v) for v in probe)
    S, D = np.asarray(op["stress"]), np.asarray(op["strain_rate"])
    e = float(np.trace(D))
    sig = float(np.trace(S)) / 3.0 - K * e
    Dd = D - e / 3 * np.eye(3)
    Sd = S - np.trace(S) / 3 * np.eye(3)
    nd = float(np.sum(Dd * Dd))
    if nd > (1e-2 * e) ** 2:
        g = float(np.sum(Sd * Dd)) / (2.0 * nd)
        if g > 0:
            G = g
    return np.array([G, K, sig])


def coupling_residual(S_rve, S_fe, D) -> float:
    """How far the RVE's step-mean stress ``S_rve`` is from the FE stress ``S_fe`` at its
    cluster (both 3x3), in the two components the linear viscous law can match at the cluster's
    rate ``D``: the mean stress and the deviator along ``dev D``. Returns
    ``sqrt(d_m^2 + d_dev^2)`` [Pa]."""
    S_rve, S_fe, D = (np.asarray(a, float) for a in (S_rve, S_fe, D))
    dm = (np.trace(S_rve) - np.trace(S_fe)) / 3.0
    Dd = D - np.trace(D) / 3 * np.eye(3)
    nd = float(np.sqrt(np.sum(Dd * Dd)))
    dd = 0.0
    if nd > 1e-2 * abs(float(np.trace(D))) and nd > 0:
        dS = S_rve - S_fe
        dd = float(np.sum((dS - np.trace(dS) / 3 * np.eye(3)) * Dd)) / nd
    return float(np.hypot(dm, dd))


# -- clustering -----------------------------------------------------------------------------------
def cluster_1d(values, weights, k: int, iterations: int = 50) -> np.ndarray:
    """Volume-weighted 1-D k-means; labels 0..k-1 ordered by the cluster mean. Deterministic."""
    v = np.asarray(values, float).ravel()
    w = np.asarray(weights, float).ravel()
    if k < 1 or k > v.size:
        raise FE2Error(f"n_clusters must lie in [1, {v.size}] (the number of quadrature points), got {k!r}")
    lo, hi = float(v.min()), float(v.max())
    c0 = lo + (np.arange(k) + 0.5) * (hi - lo) / k  # evenly spaced centres over the range to start
    labels = np.argmin(np.abs(v[:, None] - c0[None, :]), axis=1)
    for _ in range(iterations):
        c = np.array([np.average(v[labels == j], weights=w[labels == j]) if np.any(labels == j) else np.inf
                      for j in range(k)])
        new = np.argmin(np.abs(v[:, None] - c[None, :]), axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
    # relabel in order of the cluster means, drop empty clusters
    used = np.unique(labels)
    means = np.array([np.average(v[labels == j], weights=w[labels == j]) for j in used])
    remap = {int(j): i for i, j in enumerate(used[np.argsort(means, kind="stable")])}
    return np.array([remap[int(j)] for j in labels])


# -- the material the die model sees during one solve -------------------------------------------
class _StepCoefficients(MaterialPointBase):
    """Coefficients fixed for one solve, one per quadrature point (set by the driver)."""

    name = "fe2"

    def __init__(self, shape, attrs):
        self.G = np.ones(shape)
        self.K = np.ones(shape)
        self.s = np.zeros(shape)
        self._attrs = attrs

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        rho = check_relative_density(relative_density, self.name)
        if rho.shape != self.G.shape:
            raise FE2Error(f"fe2: coefficients for {self.G.shape} points, asked for {rho.shape}")
        return LinearViscous(self.G.copy(), self.K.copy(), self.s.copy())

    def compaction_tangent(self, relative_density, temperature):
        raise FE2Error("fe2: the FE^2 driver runs viscous stages only (no room-temperature loading stage)")

    def attrs(self):
        return dict(self._attrs)


def _geometry(model, X):
    from skfem import Basis

    basis = Basis(replace(model.mesh0, doflocs=X), model.element, intorder=model.intorder)
    r = basis.mapping.F(basis.X)[0]
    dV = TWO_PI * r * basis.dx
    return dV


class _Runner:
    """Submit tasks to a dask client, or run them here."""

    def __init__(self, client, retries):
        self.client, self.retries = client, retries
        self.n_tasks = 0

    def map(self, fn, arglists):
        self.n_tasks += len(arglists)
        if self.client is None:
            return [fn(*a) for a in arglists]
        futs = [self.client.submit(fn, *a, pure=False, retries=self.retries) for a in arglists]
        return self.client.gather(futs)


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
    write_atomic(os.path.join(folder, f"{tag}_fe.json"),
                 lambda tmp: _write_json(_to_json({"fe": fe, "records": records, "diag": diag}), tmp))
    man = os.path.join(folder, "manifest.json")
    old = None
    if os.path.exists(man):
        with open(man) as f:
            old = json.load(f).get("tag")
    # the manifest last: a step counts only once it is complete
    write_atomic(man, lambda tmp: _write_json({"format": CHECKPOINT_FORMAT, "step": step, "tag": tag,
                                                "n_clusters": len(states)}, tmp))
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
        raise FE2Error(f"checkpoint {folder!r}: format {m.get('format', 1)!r}, this version reads format "
                       f"{CHECKPOINT_FORMAT} only (start the run again without resume=True)")
    with open(os.path.join(folder, f"{m['tag']}_fe.json")) as f:
        d = _from_json(json.load(f))
    states = [xr.load_dataset(os.path.join(folder, f"{m['tag']}_rve{j:03d}.nc")) for j in range(m["n_clusters"])]
    return d["fe"], states, d["records"], d["diag"]


# -- the driver -----------------------------------------------------------------------------------
def run_fe2(spec: RVESpec, schedule, config: DieConfig = DieConfig(), *, n_clusters: int = 1,
            presinter: float = 0.3, strain_step: float = 0.005, dt_max: float | None = None,
            table=None, trusted_density=None, client=None, retries: int = 2, checkpoint_dir=None,
            resume: bool = False, max_steps: int = 10_000, fault_path: str | None = None,
            initial: xr.Dataset | None = None, progress: bool = False, iterations: int = 4,
            tolerance: float = 0.05) -> xr.Dataset:
    """Run the die model with live RVEs (FE^2; with ``table``: adaptive). Returns the die
    Dataset of ``fem.output.to_dataset`` plus the FE^2 diagnostics per time and cluster
    (``cluster_*`` variables, ``quadrature_cluster``) and attrs ``fe2_*``.

    ``schedule``: isothermal or not, but every stage viscous (the loading stage at room
    temperature is not an RVE sintering state). The fill density is the RVE's after
    ``presinter`` seconds of closed die at the first stage's pressure (``config.fill_density``
    is replaced by it). ``strain_step``: the largest volumetric strain of a point per step.
    ``table``: a ``homogenization.table.TableMaterial``; ``trusted_density`` (lo, hi) narrows its
    density range. ``iterations``: the most solves-and-advances per step (1: the explicit
    coupling, the law through the last step's operating point); the step is accepted once every
    active RVE's step-mean stress is within ``tolerance`` x the punch pressure of the FE stress at
    its cluster (:func:`coupling_residual`), or after ``iterations`` tries."""
    if not isinstance(spec, RVESpec):
        raise FE2Error(f"spec must be a workflows.fe2.RVESpec, got {type(spec).__name__}")
    if isinstance(n_clusters, bool) or not isinstance(n_clusters, (int, np.integer)) or n_clusters < 1:
        raise FE2Error(f"n_clusters must be a whole number >= 1, got {n_clusters!r}")
    if not (np.isfinite(strain_step) and 0 < strain_step <= 0.05):
        raise FE2Error(f"strain_step must lie in (0, 0.05], got {strain_step!r}")
    if isinstance(iterations, bool) or not isinstance(iterations, (int, np.integer)) or iterations < 1:
        raise FE2Error(f"iterations must be a whole number >= 1, got {iterations!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise FE2Error(f"tolerance must be > 0 (a fraction of the punch pressure), got {tolerance!r}")
    if not (np.isfinite(presinter) and presinter >= 0):
        raise FE2Error(f"presinter must be >= 0 s, got {presinter!r}")
    if dt_max is not None and not (np.isfinite(dt_max) and dt_max > 0):
        raise FE2Error(f"dt_max must be > 0 s, got {dt_max!r}")
    names = schedule.names
    bad = [n for n in names if n in config.compaction_stages]
    if bad:
        raise FE2Error(f"schedule stages {bad} are compaction stages of the die model; FE^2 runs viscous stages only "
                       f"(give a schedule that starts at the sintering temperature, or set DieConfig.compaction_stages=())")
    T0 = float(schedule.temperature(0.0))
    from dem.material import get_material
    mat = get_material(**spec.material)
    if T0 < mat.T_switch:
        raise FE2Error(f"schedule starts at {T0:.2f} K, below the switch temperature {mat.T_switch:.2f} K of the "
                       f"viscous contacts: FE^2 needs a sintering state")
    if trusted_density is not None:
        lo, hi = (float(v) for v in trusted_density)
        if not (0 < lo < hi < 1):
            raise FE2Error(f"trusted_density must be (lo, hi) with 0 < lo < hi < 1, got {trusted_density!r}")
        if table is None:
            raise FE2Error("trusted_density needs a table")
    if table is not None and not hasattr(table, "density_range"):
        raise FE2Error(f"table must be a homogenization.table.TableMaterial, got {type(table).__name__}")

    runner = _Runner(client, retries)
    wall0 = _time.perf_counter()
    b = np.asarray(schedule.boundaries, float)
    t_end = float(b[-1])
    dt_max = float(dt_max) if dt_max is not None else 0.1 * t_end

    state = _read_checkpoint(checkpoint_dir) if (resume and checkpoint_dir) else None
    if state is None:
        s0, op0 = initial if initial is not None else runner.map(
            initial_state, [(spec, T0, float(schedule.pressure(0.0)), presinter)])[0]
        rho_fill = spec.build(s0).relative_density
    else:
        rho_fill = state[0]["rho_fill"]
    cfg = replace(config, fill_density=float(rho_fill), adaptive=False, method="euler",
                  dt_fixed=config.dt_fixed or 1.0)
    attrs = {"material_point": "fe2" if table is None else "fe2_adaptive", "fe2_n_clusters": int(n_clusters),
             "fe2_n_particles": int(len(spec.radii)), "fe2_seed": int(spec.seed), "fe2_presinter_s": float(presinter),
             "fe2_strain_step": float(strain_step), "fe2_probe_strain": float(spec.probe_strain),
             "fe2_max_iterations": int(iterations), "fe2_tolerance": float(tolerance)}
    if table is not None:
        attrs |= {f"fe2_{k}": v for k, v in table.attrs().items() if k != "material_point"}
    mat_fe = _StepCoefficients((1, 1), attrs)
    model = DieModel(mat_fe, schedule, cfg)
    mat_fe.G, mat_fe.K, mat_fe.s = (np.ones(model.mass_q.shape), np.ones(model.mass_q.shape),
                                    np.zeros(model.mass_q.shape))
    nq = model.mass_q.shape
    if state is None:
        X = model.mesh0.doflocs.copy()
        t, step = float(b[0]), 0
        dV = _geometry(model, X)
        # pilot solve: the initial RVE's coefficients at every point
        c0 = runner.map(probe_task, [(spec, s0, T0, abs(float(np.trace(op0["strain_rate"]))))])[0]
        mat_fe.G[:], mat_fe.K[:], mat_fe.s[:] = operating_coefficients(c0, op0)
        ev = model.evaluate(t, X, None, VISCOUS, 0)
        e_pilot = ev["D"][0] + ev["D"][1] + ev["D"][2]
        labels = cluster_1d(e_pilot, dV, int(n_clusters)).reshape(nq)
        k_eff = int(labels.max()) + 1
        states = [s0] * k_eff
        ops = [op0] * k_eff
        idle = np.zeros(k_eff, bool)  # RVE not advanced in the last step (its points used the table)
        records, diag = [], []
    else:
        fe, states, records, diag = state
        X, t, step, labels, ops, idle = fe["X"], fe["t"], fe["step"], fe["labels"], fe["ops"], fe["idle"]
        k_eff = len(states)
    model.records = list(records)

    Tq_lo = Tq_hi = None
    if table is not None:
        lo, hi = table.density_range
        if trusted_density is not None:
            lo, hi = max(lo, trusted_density[0]), min(hi, trusted_density[1])
        Tq_lo, Tq_hi = float(np.min(table.T)), float(np.max(table.T))
    catch_ups = int(diag[-1]["catch_ups"]) if diag else 0
    from tqdm import tqdm
    bar = tqdm(total=t_end, desc=f"FE2 k={k_eff}", disable=not progress, leave=False)
    while True:
        dV = _geometry(model, X)
        rho = model.mass_q / dV
        T = float(schedule.temperature(t))
        p = float(schedule.pressure(t))
        k_stage = int(schedule.stage_index(t))
        if table is not None:
            inside = (rho >= lo) & (rho <= hi) & (T >= Tq_lo) & (T <= Tq_hi)
        else:
            inside = np.zeros(nq, bool)
        rho_c = np.array([np.sum(model.mass_q[labels == j]) / np.sum(dV[labels == j]) for j in range(k_eff)])
        active = np.array([np.any(~inside[labels == j]) for j in range(k_eff)])
        # idle RVEs that are needed again: bring them to their cluster's density
        need = [j for j in range(k_eff) if active[j] and idle[j]]
        if need:
            new = runner.map(catch_up_task, [(spec, states[j], T, p, float(rho_c[j])) for j in need])
            for j, (st, op) in zip(need, new):
                states[j], ops[j] = st, op
                idle[j] = False
            catch_ups += len(need)
        act = [j for j in range(k_eff) if active[j]]
        coef = np.full((k_eff, 3), np.nan)
        if act:
            got = runner.map(probe_task, [(spec, states[j], T, abs(float(np.trace(ops[j]["strain_rate"]))))
                                          for j in act])
            for j, c in zip(act, got):
                coef[j] = operating_coefficients(c, ops[j])
        probes = {j: c for j, c in zip(act, got)} if act else {}
        tab = None
        if table is not None and np.any(inside):
            tc = table.viscous_coefficients(np.clip(rho[inside], lo, hi), T)
            tab = (tc.shear_viscosity, tc.bulk_viscosity, tc.sintering_stress)
        d = {"time": t, "rho_cluster": rho_c, "rve_density": np.full(k_eff, np.nan),
             "rve_stress": np.full((k_eff, 3, 3), np.nan), "active": active.copy(), "n_inside": int(inside.sum()),
             "catch_ups": catch_ups, "residual": np.full(k_eff, np.nan), "iterations": 0,
             "residual_first": np.full(k_eff, np.nan)}
        done = t >= t_end * (1 - 1e-12) or step >= max_steps
        scale = max(abs(p), 1e6)
        # the step, iterated (implicit coupling): solve with the coefficients; advance every active
        # RVE from the step's start state under its cluster's rate; if an RVE's step-mean stress
        # differs from the FE stress at its cluster by more than `tolerance` x p, put the law
        # through the RVE's new operating point (same probed tangent) and redo the step
        out = []
        for it in range(1 if done else iterations):
            G, K, s = coef[labels, 0], coef[labels, 1], coef[labels, 2]
            if tab is not None:
                G[inside], K[inside], s[inside] = tab
            mat_fe.G[:], mat_fe.K[:], mat_fe.s[:] = G, K, s
            ev = model.evaluate(t, X, None, VISCOUS, k_stage)
            eq = ev["D"][0] + ev["D"][1] + ev["D"][2]
            h = 0.0 if done else min(dt_max, t_end - t, strain_step / max(float(np.max(np.abs(eq))), 1e-300))
            if done:
                break
            h = min(max(h, 1e-6 * t_end), t_end - t)  # a floor: the RVE clock must move
            if t_end - (t + h) < 1e-9 * t_end:
                h = t_end - t
            X_new = X + h * ev["V"]
            dV_new = _geometry(model, X_new)
            Dc, Sfe = [], []
            Dq, Sq = ev["D"], ev["sigma"]
            for j in range(k_eff):
                m = labels == j
                w = dV[m] / dV[m].sum()
                e_v = np.log(dV_new[m].sum() / dV[m].sum()) / h
                Dm = to_tensor([np.sum(Dq[i][m] * w) for i in range(4)])
                Dm = Dm - np.trace(Dm) / 3 * np.eye(3) + e_v / 3 * np.eye(3)
                Dc.append(Dm)
                Sfe.append(to_tensor([np.sum(Sq[i][m] * w) for i in range(4)]))
            d["iterations"] = it + 1
            if not act:
                break
            out = runner.map(advance_task, [(spec, states[j], T, Dc[j], h, fault_path) for j in act])
            for j, (st, info) in zip(act, out):
                d["residual"][j] = coupling_residual(info["stress"], Sfe[j], Dc[j]) / scale
                d["rve_density"][j] = info["relative_density"]
                d["rve_stress"][j] = info["stress"]
            if it == 0:
                d["residual_first"][:] = d["residual"]
            if np.nanmax(d["residual"]) <= tolerance or it + 1 == iterations:
                break
            for j, (st, info) in zip(act, out):
                coef[j] = operating_coefficients(probes[j], {"stress": info["stress"], "strain_rate": Dc[j]})
        d["coef"] = coef.copy()
        model._record(ev, k_stage, h)
        d["spread"] = max(float(np.sqrt(np.average((rho[labels == j] - rho_c[j]) ** 2, weights=dV[labels == j])))
                          for j in range(k_eff))
        if done:
            diag.append(d)
            break
        for j, (st, info) in zip(act, out):
            states[j] = st
            ops[j] = {"stress": info["stress"], "strain_rate": Dc[j]}
        for j in range(k_eff):
            if not active[j]:
                idle[j] = True
        diag.append(d)
        X, t, step = X_new, t + h, step + 1
        bar.update(h)
        if checkpoint_dir:
            fe = {"X": X, "t": t, "step": step, "labels": labels, "ops": list(ops), "idle": idle.copy(),
                  "rho_fill": rho_fill}
            _write_checkpoint(checkpoint_dir, step, fe, states, model.records, diag)
    bar.close()
    model.wall_time = _time.perf_counter() - wall0
    ds = to_dataset(model)
    cl = np.arange(k_eff)
    ds["cluster_shear_viscosity"] = (("time", "cluster"), np.stack([x["coef"][:, 0] for x in diag]),
                                     {"units": "Pa s", "long_name": "shear viscosity probed on the cluster's RVE"})
    ds["cluster_bulk_viscosity"] = (("time", "cluster"), np.stack([x["coef"][:, 1] for x in diag]),
                                    {"units": "Pa s", "long_name": "bulk viscosity probed on the cluster's RVE"})
    ds["cluster_sintering_stress"] = (("time", "cluster"), np.stack([x["coef"][:, 2] for x in diag]),
                                      {"units": "Pa", "long_name": "sintering stress probed on the cluster's RVE"})
    ds["cluster_relative_density"] = (("time", "cluster"), np.stack([x["rho_cluster"] for x in diag]),
                                      {"units": "1", "long_name": "mass-weighted relative density of the cluster's points"})
    ds["cluster_rve_density"] = (("time", "cluster"), np.stack([x["rve_density"] for x in diag]),
                                 {"units": "1", "long_name": "relative density of the cluster's RVE after the step from this time (NaN: not advanced)"})
    ds["cluster_rve_stress"] = (("time", "cluster", "i", "j"), np.stack([x["rve_stress"] for x in diag]),
                                {"units": "Pa", "long_name": "RVE stress, mean over the step from this time (FE order r, z, theta)"})
    ds["cluster_active"] = (("time", "cluster"), np.stack([x["active"] for x in diag]).astype(np.int8),
                            {"units": "1", "long_name": "1: the cluster's RVE was called in the step"})
    ds["points_on_table"] = (("time",), np.array([x["n_inside"] for x in diag]),
                             {"units": "1", "long_name": "quadrature points inside the table's trusted region"})
    ds["cluster_density_spread"] = (("time",), np.array([x["spread"] for x in diag]),
                                    {"units": "1", "long_name": "largest volume-weighted RMS density deviation inside a cluster"})
    ds["cluster_coupling_residual"] = (("time", "cluster"), np.stack([x["residual"] for x in diag]),
                                       {"units": "1", "long_name": "accepted step: |RVE step-mean stress - FE stress at the cluster| / punch pressure (NaN: RVE not called)"})
    ds["cluster_coupling_residual_first"] = (("time", "cluster"), np.stack([x["residual_first"] for x in diag]),
                                             {"units": "1", "long_name": "the same after the first solve of the step (the explicit coupling's error)"})
    ds["coupling_iterations"] = (("time",), np.array([x["iterations"] for x in diag], dtype=np.int64),
                                 {"units": "1", "long_name": "solves and RVE advances in the step from this time"})
    ds["quadrature_cluster"] = (("cell", "quadrature_point"), labels.astype(np.int64),
                                {"long_name": "cluster of each quadrature point"})
    ds = ds.assign_coords(cluster=("cluster", cl))
    ds.attrs |= {"fe2_tasks": int(runner.n_tasks), "fe2_rve_catch_ups": int(catch_ups),
                 "fe2_n_clusters_used": int(k_eff), "fe2_steps": int(step),
                 "fe2_initial_relative_density": float(rho_fill)}
    return ds


# -- the workflow (``multisinter fe2 WORKFLOW.toml -o DIR``) ----------------------------------------
FE2_RESULT = "fe2.nc"  # DIR/fe2.nc
CHECKPOINT = "checkpoint"  # DIR/checkpoint/ (manifest.json, the last step's FE state and RVE states)
CHECKPOINT_TAG = "workflow.json"  # in DIR/checkpoint/: the inputs the checkpoint belongs to


class FE2Incomplete(RuntimeError):
    """The run stopped before the end of the hold (``fe2.max_steps``); its checkpoint is kept."""


def fe2_fingerprint(wf) -> dict:
    """The inputs that decide an FE^2 run's numbers: the validated workflow without [cluster] (where
    the tasks run), ``fe2.max_steps`` (how far it goes) and the run's name and description."""
    from .store import canonical_json
    cfg = json.loads(canonical_json(wf.config))
    cfg.pop("cluster", None)
    cfg.get("fe2", {}).pop("max_steps", None)
    for k in ("name", "description"):
        cfg.get("workflow", {}).pop(k, None)
    return cfg


def check_fe2_checkpoint(wf, out, resume: bool):
    """Before any work: ``resume`` needs the checkpoint of a run of the same inputs in
    ``out/checkpoint``; without ``resume`` there must be none (a run that was interrupted). Returns
    the checkpoint folder; a problem is a :class:`workflows.scenefile.SceneError`."""
    from pathlib import Path

    from .scenefile import SceneError
    ck = Path(out) / CHECKPOINT
    man = ck / "manifest.json"
    if resume:
        if not man.is_file():
            raise SceneError(f"--resume: there is no checkpoint {ck} to continue from (start the run without "
                             "--resume)")
        tag = ck / CHECKPOINT_TAG
        if tag.is_file():
            try:
                written = json.loads(tag.read_text())
            except (OSError, ValueError):
                written = None
            now = fe2_fingerprint(wf)
            if written is not None and written != now:
                diff = sorted(f"{s}.{k}" for s in set(written) | set(now)
                              for k in set(written.get(s, {})) | set(now.get(s, {}))
                              if written.get(s, {}).get(k) != now.get(s, {}).get(k))
                raise SceneError(f"--resume: the checkpoint {ck} was written for other inputs (differs in "
                                 f"{', '.join(diff[:5]) or 'its sections'}); resume with the same workflow and "
                                 "--set (fe2.max_steps and [cluster] may change), or remove it to start afresh",
                                 path=wf.path)
    elif man.exists():
        raise SceneError(f"-o {out}: holds the checkpoint of an FE^2 run that did not finish ({ck}): give --resume "
                         "to continue from it, or remove it to start afresh", path=wf.path)
    return ck


def run_fe2_workflow(wf, out, client=None, scheduler=None, n_workers=None, retries=None, resume: bool = False,
                     progress: bool = True) -> xr.Dataset:
    """Run a ``kind = "fe2"`` workflow into the folder ``out``: :func:`run_fe2` of its [fe2],
    [protocol] (the hold: :meth:`workflows.workflow.Workflow.fe2_schedule`), [material] and [fem],
    checkpoints in ``out/checkpoint/`` after every step, the result in ``out/fe2.nc`` (atomic; the
    checkpoint is removed then), the log in ``out/run.log``. ``resume``: continue from the
    checkpoint (the same numbers as a run that was not interrupted). Where the tasks run:
    ``client`` (``False``: in this process); else ``scheduler`` / ``n_workers`` / [cluster]; else a
    local cluster of ``min(cores, n_clusters)`` workers, and in this process when that is one.
    A run that reaches ``fe2.max_steps`` before the end of the hold raises :class:`FE2Incomplete`
    (its checkpoint kept)."""
    import shutil
    from pathlib import Path

    from .logs import get_logger, run_log
    from .pipeline import _prepare
    from .scenefile import SceneError
    from .sweep import available_cores, dask_client

    if wf.kind != "fe2":
        raise SceneError(f"workflow.kind is {wf.kind!r}; an FE^2 run is a kind = 'fe2' workflow", path=wf.path,
                         key="workflow.kind", value=wf.kind)
    out = Path(out)
    ck = check_fe2_checkpoint(wf, out, resume)
    spec_kw, run_kw = wf.fe2_options()
    sched = wf.fe2_schedule()
    cfg = DieConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in wf.fem_config().items()})
    cl = wf.section("cluster")
    address = scheduler or cl.get("scheduler")
    workers = n_workers or cl.get("n_workers") or min(available_cores(), int(run_kw.get("n_clusters", 1)))
    retries = wf.retries if retries is None else retries
    log = get_logger("fe2")
    _prepare(out, wf)
    with run_log(out):
        log.info("FE^2 workflow %r into %s (%s)", wf.name, out, "resumed from its checkpoint" if resume else "started")
        ck.mkdir(parents=True, exist_ok=True)
        write_atomic(ck / CHECKPOINT_TAG, lambda tmp: _write_json(fe2_fingerprint(wf), tmp))
        spec = RVESpec.from_packing(**spec_kw)

        def go(c):
            return run_fe2(spec, sched, cfg, client=c, retries=retries, checkpoint_dir=str(ck), resume=resume,
                           progress=progress, **run_kw)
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
                log.warning("the run stopped; its checkpoint %s is kept (--resume continues from it)", ck)
            raise
        t_end = float(sched.duration)
        t = float(ds["time"].values[-1])
        if t < t_end * (1 - 1e-9):
            msg = (f"fe2.max_steps = {run_kw.get('max_steps', 10_000)} steps reached at t = {t:.6g} s of the "
                   f"{t_end:g} s hold; the checkpoint {ck} is kept: run again with --resume (and a larger "
                   "fe2.max_steps) to continue")
            log.error(msg)
            raise FE2Incomplete(msg)
        ds.attrs.update({"workflow": wf.name, "workflow_file": str(wf.path) if wf.path else ""})
        write_atomic(out / FE2_RESULT, ds.to_netcdf)
        shutil.rmtree(ck)
        log.info("FE^2: %s (mean relative density %.4f at the end of the hold, %d steps)", out / FE2_RESULT,
                 float(ds["mean_relative_density"].values[-1]), int(ds.attrs["fe2_steps"]))
    return ds
