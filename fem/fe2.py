"""Concurrent FE^2 for the die model: one micro model per cluster of quadrature points.

The die model (:class:`fem.die.DieModel`) sees the material only through the material-point
protocol. This module is the coupling method that drives it step by step with coefficients
measured on micro models (live RVEs in ``multisinter``; any object with the three methods of
:class:`MicroModel`), independent of where the micro models run (``workflows.fe2`` runs them as
dask tasks and checkpoints the run).

- **Clusters** (:func:`cluster_1d`): the quadrature points are grouped by a volume-weighted 1-D
  k-means of the volumetric strain rate of a pilot solve (:meth:`FE2Coupling.start`); membership
  is fixed for the run, so each cluster's micro model carries the history of the same material.
- **Coefficients** (:func:`operating_coefficients`): a probed tangent ``[G, K, sigma_s]`` put
  through the micro model's last operating point (its stress and strain rate over the last step).
- **Step** (:meth:`FE2Coupling.step`, explicit Euler in the node positions, strain-adapted:
  ``dt = strain_step / max|tr D|`` clipped to ``dt_max``, to ``dT_max`` of temperature change and
  to the end of the stage and of the run, ``[t_start, t_stop]``, which may be a part of the
  schedule):

  1. idle micro models whose points left the table are caught up to their cluster's density;
  2. every active cluster's micro model is probed for ``G, K, sigma_s`` at its last strain rate;
  3. one quasi-static solve (:meth:`fem.die.DieModel.evaluate`) with those coefficients at the
     points (carried to each point's density by ``shape``'s density dependence when given; the
     table's inside its trusted region);
  4. each active micro model is advanced by ``dt`` under its cluster's rate: volumetric part
     ``ln(V_c(t+dt)/V_c(t))/dt`` (exact, so its density is the cluster's mass-weighted density),
     deviatoric part the volume-weighted mean of the points' ``dev D``;
  5. implicit coupling (``iterations`` > 1): while an advanced model's step-mean stress differs
     from the FE stress at its cluster by more than ``tolerance`` x p (:func:`coupling_residual`),
     its law is put through the new operating point (same probed tangent) and 3-4 are redone
     from the step's start state (a secant iteration on the cluster's rate).

Tensors are 3x3 in the FE order (r, z, theta); stresses in Pa, tension positive; strain rates
in 1/s.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np
import xarray as xr

from multisinter.homogenization.material_point import (
    VISCOUS,
    LinearViscous,
    MaterialPointBase,
    check_relative_density,
)

from .die import DieConfig, DieModel
from .forms import to_tensor
from .output import to_dataset

__all__ = [
    "FE2Error",
    "MicroModel",
    "cluster_1d",
    "operating_coefficients",
    "coupling_residual",
    "StepCoefficients",
    "check_coupling_options",
    "coupled_model",
    "FE2State",
    "FE2Coupling",
    "coupling_dataset",
    "outside_diagnostics",
    "DT_MAX",
]


class FE2Error(ValueError):
    """Bad input to FE^2 (names the offending key and value)."""


# K: the largest temperature change of one coupled step (the temperature is the step start's)
DT_MAX = 10.0


class MicroModel(Protocol):
    """What the coupling asks of the clusters' micro models. Each method takes a list of
    requests (one per cluster asked) and returns one result per request, in order. A state is
    opaque to the coupling (an ``RVE.state()`` Dataset for live RVEs)."""

    def probe(self, requests: list) -> list:
        """Requests ``(state, temperature [K], rate [1/s])``; results the tangent ``[G, K,
        sigma_s]``
        ([Pa s], [Pa s], [Pa]) of the model in ``state`` at that strain-rate magnitude."""

    def advance(self, requests: list) -> list:
        """Requests ``(state, temperature [K], strain rate 3x3 [1/s], dt [s])``; results
        ``(new state, {"stress": 3x3 [Pa] mean over the step, "relative_density": [1]})``."""

    def catch_up(self, requests: list) -> list:
        """Requests ``(state, temperature [K], pressure [Pa], relative density [1])``: bring an
        idle model to that density; results ``(new state, operating point)``, the operating
        point ``{"stress": 3x3 [Pa], "strain_rate": 3x3 [1/s]}``."""


# -- the pieces of the method -----------------------------------------------------------------
def cluster_1d(values, weights, k: int, iterations: int = 50) -> np.ndarray:
    """Weighted 1-D k-means, deterministic.

    Parameters
    ----------
    values : array_like
        One value per point (any shape; flattened), e.g. the volumetric strain rate [1/s].
    weights : array_like
        One weight per point, same size (e.g. the point volumes [m^3]).
    k : int
        Number of clusters, 1 .. number of points.
    iterations : int
        Most Lloyd iterations.

    Returns
    -------
    numpy.ndarray
        Labels 0 .. k'-1 (int, flattened), ordered by the cluster mean; empty clusters are
        dropped, so k' <= k.
    """
    v = np.asarray(values, float).ravel()
    w = np.asarray(weights, float).ravel()
    if k < 1 or k > v.size:
        raise FE2Error(
            f"n_clusters must lie in [1, {v.size}] (the number of quadrature points), got {k!r}"
        )
    lo, hi = float(v.min()), float(v.max())
    c0 = lo + (np.arange(k) + 0.5) * (hi - lo) / k  # evenly spaced centres over the range to start
    labels = np.argmin(np.abs(v[:, None] - c0[None, :]), axis=1)
    for _ in range(iterations):
        c = np.array(
            [
                np.average(v[labels == j], weights=w[labels == j])
                if np.any(labels == j)
                else np.inf
                for j in range(k)
            ]
        )
        new = np.argmin(np.abs(v[:, None] - c[None, :]), axis=1)
        if np.array_equal(new, labels):
            break
        labels = new
    # relabel in order of the cluster means, drop empty clusters
    used = np.unique(labels)
    means = np.array([np.average(v[labels == j], weights=w[labels == j]) for j in used])
    remap = {int(j): i for i, j in enumerate(used[np.argsort(means, kind="stable")])}
    return np.array([remap[int(j)] for j in labels])


def operating_coefficients(probe, op) -> np.ndarray:
    """The linear viscous law for the next step, through the micro model's operating point.

    ``K`` is the probed tangent; ``sigma_s = sigma_m - K e_dot`` puts the law through the
    operating point's mean stress; ``G`` is the secant ``sigma' : D' / (2 D' : D')`` there (the
    probed ``G`` where the deviator of the rate is below 1 % of its trace, or the secant is not
    positive). The micro model's rate response is not linear, so the intercept of two probes is
    not the stress at the operating rate; through the operating point, one explicit step is one
    secant iteration on the rate.

    Parameters
    ----------
    probe : array_like
        The probed tangent ``[G, K, sigma_s]`` ([Pa s], [Pa s], [Pa]).
    op : dict
        ``{"stress": 3x3 [Pa], "strain_rate": 3x3 [1/s]}``, the operating point.

    Returns
    -------
    numpy.ndarray
        ``[G, K, sigma_s]`` ([Pa s], [Pa s], [Pa]).
    """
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
    """How far a micro model's step-mean stress is from the FE stress at its cluster.

    Only the two components the linear viscous law can match at the cluster's rate count: the
    mean stress and the deviator along ``dev D`` (the latter only where ``|dev D|`` exceeds 1 %
    of ``|tr D|``).

    Parameters
    ----------
    S_rve, S_fe : array_like
        3x3 stresses [Pa]: the micro model's step mean and the FE stress at the cluster.
    D : array_like
        3x3 strain rate of the cluster [1/s].

    Returns
    -------
    float
        ``sqrt(d_m^2 + d_dev^2)`` [Pa].
    """
    S_rve, S_fe, D = (np.asarray(a, float) for a in (S_rve, S_fe, D))
    dm = (np.trace(S_rve) - np.trace(S_fe)) / 3.0
    Dd = D - np.trace(D) / 3 * np.eye(3)
    nd = float(np.sqrt(np.sum(Dd * Dd)))
    dd = 0.0
    if nd > 1e-2 * abs(float(np.trace(D))) and nd > 0:
        dS = S_rve - S_fe
        dd = float(np.sum((dS - np.trace(dS) / 3 * np.eye(3)) * Dd)) / nd
    return float(np.hypot(dm, dd))


class StepCoefficients(MaterialPointBase):
    """The material the die model sees during one solve: ``G``, ``K``, ``sigma_s`` fixed per
    quadrature point (set by the coupling before each solve).

    Parameters
    ----------
    shape : tuple
        ``(n_cells, n_quadrature_points)``, the die model's ``mass_q.shape``.
    attrs : dict
        What :meth:`attrs` reports (the provenance attrs of the result).
    """

    name = "fe2"

    def __init__(self, shape, attrs):
        self.G = np.ones(shape)  # Pa s
        self.K = np.ones(shape)  # Pa s
        self.s = np.zeros(shape)  # Pa
        self._attrs = attrs

    def viscous_coefficients(self, relative_density, temperature) -> LinearViscous:
        """Copies of the coefficients set for this solve; ``relative_density`` must have their
        shape."""
        rho = check_relative_density(relative_density, self.name)
        if rho.shape != self.G.shape:
            raise FE2Error(f"fe2: coefficients for {self.G.shape} points, asked for {rho.shape}")
        return LinearViscous(self.G.copy(), self.K.copy(), self.s.copy())

    def compaction_tangent(self, relative_density, temperature):
        raise FE2Error(
            "fe2: the FE^2 driver runs viscous stages only (no room-temperature loading stage)"
        )

    def attrs(self):
        return dict(self._attrs)


def _whole(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, (int, np.integer))


def check_coupling_options(
    schedule,
    config: DieConfig,
    *,
    n_clusters=1,
    strain_step=0.005,
    dt_max=None,
    iterations=4,
    tolerance=0.05,
    table=None,
    trusted_density=None,
    dT_max=DT_MAX,
    window=None,
) -> None:
    """Raise :class:`FE2Error` naming the first bad option of :class:`FE2Coupling` (arguments as
    there); no stage of ``schedule`` that overlaps ``window`` (``(t_start, t_stop)`` [s], default
    the whole schedule) may be in ``config.compaction_stages``."""
    if not _whole(n_clusters) or n_clusters < 1:
        raise FE2Error(f"n_clusters must be a whole number >= 1, got {n_clusters!r}")
    if not (np.isfinite(strain_step) and 0 < strain_step <= 0.05):
        raise FE2Error(f"strain_step must lie in (0, 0.05], got {strain_step!r}")
    if not _whole(iterations) or iterations < 1:
        raise FE2Error(f"iterations must be a whole number >= 1, got {iterations!r}")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise FE2Error(
            f"tolerance must be > 0 (a fraction of the punch pressure), got {tolerance!r}"
        )
    if dt_max is not None and not (np.isfinite(dt_max) and dt_max > 0):
        raise FE2Error(f"dt_max must be > 0 s, got {dt_max!r}")
    if not (np.isfinite(dT_max) and dT_max > 0):
        raise FE2Error(f"dT_max must be > 0 K, got {dT_max!r}")
    b = np.asarray(schedule.boundaries, float)
    lo, hi = (b[0], b[-1]) if window is None else window
    bad = [
        n
        for n, t0, t1 in zip(schedule.names, b[:-1], b[1:])
        if n in config.compaction_stages and t1 > lo and t0 < hi
    ]
    if bad:
        raise FE2Error(
            f"schedule stages {bad} are compaction stages of the die model; FE^2 runs viscous "
            "stages only "
            "(give a schedule that starts at the sintering temperature, or set "
            "DieConfig.compaction_stages=())"
        )
    if trusted_density is not None:
        lo, hi = (float(v) for v in trusted_density)
        if not (0 < lo < hi < 1):
            raise FE2Error(
                f"trusted_density must be (lo, hi) with 0 < lo < hi < 1, got {trusted_density!r}"
            )
        if table is None:
            raise FE2Error("trusted_density needs a table")
    if table is not None and not hasattr(table, "density_range"):
        raise FE2Error(
            f"table must be a homogenization.table.TableMaterial, got {type(table).__name__}"
        )


def coupled_model(schedule, config: DieConfig, fill_density: float, attrs: dict) -> DieModel:
    """The die model FE^2 drives: ``config`` with ``fill_density`` [1] and fixed-step Euler (the
    coupling chooses the steps), its material a :class:`StepCoefficients` reporting ``attrs``."""
    cfg = replace(
        config,
        fill_density=float(fill_density),
        adaptive=False,
        method="euler",
        dt_fixed=config.dt_fixed or 1.0,
    )
    mat = StepCoefficients((1, 1), attrs)
    model = DieModel(mat, schedule, cfg)
    mat.G, mat.K, mat.s = (
        np.ones(model.mass_q.shape),
        np.ones(model.mass_q.shape),
        np.zeros(model.mass_q.shape),
    )
    return model


# -- the coupled run --------------------------------------------------------------------------
@dataclass
class FE2State:
    """What the coupling carries from one step to the next (and what a checkpoint stores)."""

    X: np.ndarray  # node positions [m], (2, n_nodes)
    t: float  # time [s]
    step: int  # steps taken
    labels: np.ndarray  # cluster of every quadrature point, (n_cells, n_quadrature_points)
    states: list  # every cluster's micro state (opaque)
    ops: list  # every cluster's operating point {"stress", "strain_rate"} (3x3, Pa and 1/s)
    idle: np.ndarray  # per cluster: its micro model was not advanced in the last step
    catch_ups: int = 0  # idle micro models caught up so far


class FE2Coupling:
    """The FE^2 method on one die model (module docstring).

    Parameters
    ----------
    model : DieModel
        The die model of :func:`coupled_model` (its material a :class:`StepCoefficients`).
    micro : MicroModel
        The clusters' micro models.
    schedule
        The process schedule the model runs (every stage viscous).
    strain_step : float
        Largest volumetric strain of a point per step [1].
    dt_max : float
        Largest step [s].
    iterations : int
        Most solves and advances per step (1: explicit coupling).
    tolerance : float
        Accept a step once every coupling residual is below ``tolerance`` x the punch pressure [1].
    max_steps : int
        Stop after this many steps (the run's last record is then before the end of the schedule).
    table : homogenization.table.TableMaterial, optional
        Points inside its trusted region (density range, optionally narrowed by
        ``trusted_density``, and temperatures) take its coefficients; only clusters with a point
        outside call their micro model.
    trusted_density : tuple of float, optional
        ``(lo, hi)`` relative densities that narrow the table's density range.
    dT_max : float
        Largest temperature change of a step [K] (the step's temperature is that of its start,
        and no step crosses a stage boundary).
    t_start, t_stop : float, optional
        The part of the schedule the coupling runs [s] (default: all of it).
    shape : material point, optional
        Its density dependence carries a cluster's coefficients to each of its points: ``G`` and
        ``K`` times ``shape``'s ratio between the point's density and the cluster's, ``sigma_s``
        plus the difference (default: every point of a cluster takes the cluster's coefficients).
        Over a long run the points of a cluster drift apart in density; without it a dense point
        keeps the cluster's viscosities and can be driven past full density.
    """

    def __init__(
        self,
        model: DieModel,
        micro: MicroModel,
        schedule,
        *,
        strain_step: float,
        dt_max: float,
        iterations: int,
        tolerance: float,
        max_steps: int,
        table=None,
        trusted_density=None,
        dT_max: float = DT_MAX,
        t_start: float | None = None,
        t_stop: float | None = None,
        shape=None,
    ):
        self.model, self.micro, self.schedule, self.table = model, micro, schedule, table
        self.shape = shape
        self.strain_step, self.dt_max, self.iterations = strain_step, dt_max, iterations
        self.tolerance, self.max_steps, self.dT_max = tolerance, max_steps, float(dT_max)
        b = np.asarray(schedule.boundaries, float)
        self.t_begin = float(b[0] if t_start is None else t_start)
        self.t_end = float(b[-1] if t_stop is None else t_stop)
        if table is not None:
            lo, hi = table.density_range
            if trusted_density is not None:
                lo, hi = max(lo, trusted_density[0]), min(hi, trusted_density[1])
            self.table_region = (lo, hi, float(np.min(table.T)), float(np.max(table.T)))

    @property
    def material(self) -> StepCoefficients:
        """The die model's material (the coefficients of the next solve)."""
        return self.model.material

    def start(self, state, op, n_clusters: int) -> FE2State:
        """The coupling state at the start of the schedule.

        The clusters come from a pilot solve with the coefficients of ``state`` at every point:
        :func:`cluster_1d` of its volumetric strain rate, volume weighted. Every cluster's micro
        model
        starts in ``state``.

        Parameters
        ----------
        state
            The micro state every cluster starts from.
        op : dict
            Its operating point ``{"stress": 3x3 [Pa], "strain_rate": 3x3 [1/s]}``.
        n_clusters : int
            Number of clusters asked for (empty ones are dropped).

        Returns
        -------
        FE2State
        """
        X = self.model.mesh0.doflocs.copy()
        t = self.t_begin
        T0 = float(self.schedule.temperature(t))
        c0 = self.micro.probe([(state, T0, abs(float(np.trace(op["strain_rate"]))))])[0]
        labels = self.pilot_labels(t, X, operating_coefficients(c0, op), n_clusters)
        k = int(labels.max()) + 1
        return FE2State(X, t, 0, labels, [state] * k, [op] * k, np.zeros(k, bool))

    def pilot_labels(self, t: float, X, coefficients, n_clusters: int, solve: bool = False):
        """The clusters of a pilot solve at ``t`` on node positions ``X`` with ``coefficients``
        (``[G, K, sigma_s]`` for every point, or three arrays of the points' shape):
        :func:`cluster_1d` of its volumetric strain rate, volume weighted.

        Returns
        -------
        numpy.ndarray
            The cluster of every quadrature point, (n_cells, n_quadrature_points); with
            ``solve``, also the pilot solve (:meth:`fem.die.DieModel.evaluate`).
        """
        model = self.model
        self.material.G[:], self.material.K[:], self.material.s[:] = coefficients
        ev = model.evaluate(t, X, None, VISCOUS, int(self.schedule.stage_index(t)))
        e_pilot = ev["D"][0] + ev["D"][1] + ev["D"][2]
        labels = cluster_1d(e_pilot, model.point_volumes(X), int(n_clusters)).reshape(
            model.mass_q.shape
        )
        return (labels, ev) if solve else labels

    def step(self, st: FE2State):
        """One coupled step from ``st`` (module docstring), recorded in the model's records.

        Returns
        -------
        (FE2State or None, dict)
            The state after the step (``None``: ``st`` was at the end of the schedule or at
            ``max_steps``; then only its closing solve was recorded) and the step's diagnostics
            (per cluster: density, coefficients, micro stress and density, coupling residuals).
        """
        model, labels = self.model, st.labels
        k = len(st.states)
        states, ops, idle = list(st.states), list(st.ops), st.idle.copy()
        dV = model.point_volumes(st.X)
        rho = model.mass_q / dV
        T = float(self.schedule.temperature(st.t))
        p = float(self.schedule.pressure(st.t))
        k_stage = int(self.schedule.stage_index(st.t))
        inside = self._on_table(rho, T)
        rho_c = np.array(
            [np.sum(model.mass_q[labels == j]) / np.sum(dV[labels == j]) for j in range(k)]
        )
        active = np.array([np.any(~inside[labels == j]) for j in range(k)])
        catch_ups = st.catch_ups + self._catch_up(states, ops, idle, active, rho_c, T, p)
        act = [j for j in range(k) if active[j]]
        coef, probes = self._probe(states, ops, act, k, T)
        d = {
            "time": st.t,
            "rho_cluster": rho_c,
            "rve_density": np.full(k, np.nan),
            "rve_stress": np.full((k, 3, 3), np.nan),
            "active": active.copy(),
            "n_inside": int(inside.sum()),
            "catch_ups": catch_ups,
            "residual": np.full(k, np.nan),
            "iterations": 0,
            "residual_first": np.full(k, np.nan),
        }
        done = st.t >= self.t_end * (1 - 1e-12) or st.step >= self.max_steps
        ev, h, Dc, out = self._iterate(
            st,
            states,
            act,
            coef,
            probes,
            self._table_coefficients(rho, inside, T),
            inside,
            dV,
            T,
            max(abs(p), 1e6),
            k_stage,
            done,
            d,
            self._shape_factors(rho, rho_c, labels, T),
        )
        d["coef"] = coef.copy()
        model.record(ev, k_stage, h)
        d["spread"] = max(
            float(np.sqrt(np.average((rho[labels == j] - rho_c[j]) ** 2, weights=dV[labels == j])))
            for j in range(k)
        )
        if done:
            return None, d
        for j, (new, info) in zip(act, out):
            states[j] = new
            ops[j] = {"stress": info["stress"], "strain_rate": Dc[j]}
        idle[~active] = True
        return FE2State(
            st.X + h * ev["V"], st.t + h, st.step + 1, labels, states, ops, idle, catch_ups
        ), d

    # -- the parts of a step ----------------------------------------------------------------
    def _on_table(self, rho, T):
        """Points inside the table's trusted region (none without a table)."""
        if self.table is None:
            return np.zeros(rho.shape, bool)
        lo, hi, T_lo, T_hi = self.table_region
        return (rho >= lo) & (rho <= hi) & (T >= T_lo) & (T <= T_hi)

    def _table_coefficients(self, rho, inside, T):
        """``(G, K, sigma_s)`` of the table at the points inside (``None``: no point inside)."""
        if self.table is None or not np.any(inside):
            return None
        lo, hi = self.table_region[:2]
        tc = self.table.viscous_coefficients(np.clip(rho[inside], lo, hi), T)
        return tc.shear_viscosity, tc.bulk_viscosity, tc.sintering_stress

    def _catch_up(self, states, ops, idle, active, rho_c, T, p) -> int:
        """Bring idle micro models that are needed again to their cluster's density (in place);
        returns how many."""
        need = [j for j in range(len(states)) if active[j] and idle[j]]
        if need:
            new = self.micro.catch_up([(states[j], T, p, float(rho_c[j])) for j in need])
            for j, (state, op) in zip(need, new):
                states[j], ops[j] = state, op
                idle[j] = False
        return len(need)

    def _probe(self, states, ops, act, k, T):
        """Coefficients ``(k, 3)`` through each active cluster's operating point (NaN rows for
        the others) and the probed tangents ``{cluster: [G, K, sigma_s]}``."""
        coef = np.full((k, 3), np.nan)
        if not act:
            return coef, {}
        got = self.micro.probe(
            [(states[j], T, abs(float(np.trace(ops[j]["strain_rate"])))) for j in act]
        )
        for j, c in zip(act, got):
            coef[j] = operating_coefficients(c, ops[j])
        return coef, dict(zip(act, got))

    def _shape_factors(self, rho, rho_c, labels, T):
        """``(G ratio, K ratio, sigma_s difference)`` at every point from ``shape``'s density
        dependence between the point's density and its cluster's (``None`` without ``shape``)."""
        if self.shape is None:
            return None
        pt = self.shape.viscous_coefficients(np.minimum(rho, 1.0 - 1e-9), T)
        cl = self.shape.viscous_coefficients(np.minimum(rho_c[labels], 1.0 - 1e-9), T)
        return (
            pt.shear_viscosity / cl.shear_viscosity,
            pt.bulk_viscosity / cl.bulk_viscosity,
            pt.sintering_stress - cl.sintering_stress,
        )

    def _solve(self, coef, tab, inside, labels, t, X, k_stage, shape_f=None):
        """One solve with the clusters' coefficients (carried to the points' densities by the
        factors ``shape_f`` of :meth:`_shape_factors`; the table's at the points inside)."""
        mat = self.material
        G, K, s = coef[labels, 0], coef[labels, 1], coef[labels, 2]
        if shape_f is not None:
            fG, fK, ds = shape_f
            G, K, s = G * fG, K * fK, s + ds
        if tab is not None:
            G[inside], K[inside], s[inside] = tab
        mat.G[:], mat.K[:], mat.s[:] = G, K, s
        return self.model.evaluate(t, X, None, VISCOUS, k_stage)

    def _step_size(self, ev, t):
        """The strain-adapted step [s] from the solve ``ev`` at ``t``: at most ``strain_step`` of
        volumetric strain at any point, ``dt_max``, ``dT_max`` of temperature change, and no
        further than the end of the stage or of the run."""
        eq = ev["D"][0] + ev["D"][1] + ev["D"][2]
        sc = self.schedule
        span = self.t_end - self.t_begin
        k = int(
            sc.stage_index(t + 1e-9 * span)
        )  # a step that ended a stage (to round-off) starts the next
        st, t1 = sc.stages[k], min(float(sc.boundaries[k + 1]), self.t_end)
        T_rate = abs(st.T_end - st.T_start) / st.duration
        h = min(
            self.dt_max,
            self.strain_step / max(float(np.max(np.abs(eq))), 1e-300),
            self.dT_max / T_rate if T_rate > 0 else np.inf,
        )
        h = min(max(h, 1e-6 * span), t1 - t)  # a floor: the micro clock must move
        if t1 - (t + h) < 1e-9 * span:
            h = t1 - t
        return h

    def _cluster_means(self, ev, labels, dV, dV_new, h):
        """Per cluster: the strain rate that drives its micro model (exact volumetric part,
        volume-weighted mean deviator) and the volume-weighted mean FE stress (3x3 each)."""
        Dc, Sfe = [], []
        Dq, Sq = ev["D"], ev["sigma"]
        for j in range(int(labels.max()) + 1):
            m = labels == j
            w = dV[m] / dV[m].sum()
            e_v = np.log(dV_new[m].sum() / dV[m].sum()) / h
            Dm = to_tensor([np.sum(Dq[i][m] * w) for i in range(4)])
            Dm = Dm - np.trace(Dm) / 3 * np.eye(3) + e_v / 3 * np.eye(3)
            Dc.append(Dm)
            Sfe.append(to_tensor([np.sum(Sq[i][m] * w) for i in range(4)]))
        return Dc, Sfe

    def _iterate(
        self,
        st,
        states,
        act,
        coef,
        probes,
        tab,
        inside,
        dV,
        T,
        scale,
        k_stage,
        done,
        d,
        shape_f=None,
    ):
        """Solve, advance the active micro models, and repeat with the law through their new
        operating points until the residuals are within the tolerance (``coef`` and ``d`` are
        updated in place). Returns the last solve, the step, the clusters' rates and the
        advances; at the end of the run only the closing solve (step 0)."""
        out, Dc = [], []
        for it in range(1 if done else self.iterations):
            ev = self._solve(coef, tab, inside, st.labels, st.t, st.X, k_stage, shape_f)
            if done:
                return ev, 0.0, Dc, out
            h = self._step_size(ev, st.t)
            Dc, Sfe = self._cluster_means(
                ev, st.labels, dV, self.model.point_volumes(st.X + h * ev["V"]), h
            )
            d["iterations"] = it + 1
            if not act:
                break
            out = self.micro.advance([(states[j], T, Dc[j], h) for j in act])
            for j, (_, info) in zip(act, out):
                d["residual"][j] = coupling_residual(info["stress"], Sfe[j], Dc[j]) / scale
                d["rve_density"][j] = info["relative_density"]
                d["rve_stress"][j] = info["stress"]
            if it == 0:
                d["residual_first"][:] = d["residual"]
            if np.nanmax(d["residual"]) <= self.tolerance or it + 1 == self.iterations:
                break
            for j, (_, info) in zip(act, out):
                coef[j] = operating_coefficients(
                    probes[j], {"stress": info["stress"], "strain_rate": Dc[j]}
                )
        return ev, h, Dc, out


def outside_diagnostics(records: list, n_clusters: int, n_points: int, catch_ups: int = 0) -> list:
    """The diagnostics rows of die records outside the coupled window (:func:`coupling_dataset`):
    no RVE called, every point on the outside material, the cluster variables NaN.

    Parameters
    ----------
    records : list of dict
        The die model's records (their ``time``).
    n_clusters : int
    n_points : int
        Quadrature points of the mesh.
    catch_ups : int
        Catch-ups so far.
    """
    k = int(n_clusters)
    return [
        {
            "time": r["time"],
            "rho_cluster": np.full(k, np.nan),
            "rve_density": np.full(k, np.nan),
            "rve_stress": np.full((k, 3, 3), np.nan),
            "active": np.zeros(k, bool),
            "n_inside": int(n_points),
            "catch_ups": int(catch_ups),
            "residual": np.full(k, np.nan),
            "iterations": 0,
            "residual_first": np.full(k, np.nan),
            "coef": np.full((k, 3), np.nan),
            "spread": np.nan,
            "coupled": False,
        }
        for r in records
    ]


def coupling_dataset(model: DieModel, diag: list, labels) -> xr.Dataset:
    """The die Dataset of :func:`fem.output.to_dataset` plus the FE^2 diagnostics.

    Parameters
    ----------
    model : DieModel
        The coupled model after the run (its records).
    diag : list of dict
        The diagnostics of every recorded step (:meth:`FE2Coupling.step`).
    labels : numpy.ndarray
        The cluster of every quadrature point.

    Returns
    -------
    xarray.Dataset
        With ``cluster_*`` variables (time, cluster), ``points_on_table``,
        ``cluster_density_spread``, ``coupling_iterations`` (time), ``quadrature_cluster``
        (cell, quadrature_point) and the coordinate ``cluster``.
    """
    ds = to_dataset(model)

    def per(key, i=None):
        return np.stack([x[key] if i is None else x[key][:, i] for x in diag])

    def a(units, long_name):
        return {"units": units, "long_name": long_name}

    tc = ("time", "cluster")
    ds["cluster_shear_viscosity"] = (
        tc,
        per("coef", 0),
        a("Pa s", "shear viscosity probed on the cluster's RVE"),
    )
    ds["cluster_bulk_viscosity"] = (
        tc,
        per("coef", 1),
        a("Pa s", "bulk viscosity probed on the cluster's RVE"),
    )
    ds["cluster_sintering_stress"] = (
        tc,
        per("coef", 2),
        a("Pa", "sintering stress probed on the cluster's RVE"),
    )
    ds["cluster_relative_density"] = (
        tc,
        per("rho_cluster"),
        a("1", "mass-weighted relative density of the cluster's points"),
    )
    ds["cluster_rve_density"] = (
        tc,
        per("rve_density"),
        a(
            "1",
            "relative density of the cluster's RVE after the "
            "step from this time (NaN: not advanced)",
        ),
    )
    ds["cluster_rve_stress"] = (
        ("time", "cluster", "i", "j"),
        per("rve_stress"),
        a("Pa", "RVE stress, mean over the step from this time (FE order r, z, theta)"),
    )
    ds["cluster_active"] = (
        tc,
        per("active").astype(np.int8),
        a("1", "1: the cluster's RVE was called in the step"),
    )
    ds["points_on_table"] = (
        ("time",),
        np.array([x["n_inside"] for x in diag]),
        a("1", "quadrature points inside the table's trusted region"),
    )
    ds["cluster_density_spread"] = (
        ("time",),
        np.array([x["spread"] for x in diag]),
        a("1", "largest volume-weighted RMS density deviation inside a cluster"),
    )
    ds["cluster_coupling_residual"] = (
        tc,
        per("residual"),
        a(
            "1",
            "accepted step: |RVE step-mean stress - FE stress at the cluster| / "
            "punch pressure (NaN: RVE not called)",
        ),
    )
    ds["cluster_coupling_residual_first"] = (
        tc,
        per("residual_first"),
        a("1", "the same after the first solve of the step (the explicit coupling's error)"),
    )
    ds["coupling_iterations"] = (
        ("time",),
        np.array([x["iterations"] for x in diag], dtype=np.int64),
        a("1", "solves and RVE advances in the step from this time"),
    )
    ds["rve_coupled"] = (
        ("time",),
        np.array([x.get("coupled", True) for x in diag], dtype=np.int8),
        a(
            "1",
            "1: the state's solve took the clusters' RVE coefficients (0: outside the "
            "sintering window, the outside material)",
        ),
    )
    ds["quadrature_cluster"] = (
        ("cell", "quadrature_point"),
        labels.astype(np.int64),
        {"long_name": "cluster of each quadrature point"},
    )
    return ds.assign_coords(cluster=("cluster", np.arange(int(labels.max()) + 1)))
