"""The axisymmetric die model of the specimen (SPEC 9), driven by a process schedule.

Each right-hand side evaluation is one quasi-static solve (``fem.solver``) on the current
Lagrangian mesh with the material point's coefficients at the quadrature points:

- stages in ``compaction_stages`` (default: ``loading``) use the rate-independent compaction
  tangent; the unknown is the velocity of the *rate* problem driven by the punch-force rate
  ``-dp/dt pi R^2``, and the stress at the quadrature points is integrated as state;
- every other stage uses the linear viscous sintering law ``sigma = 2 G D' + K e I + sigma_s I``
  driven by the punch force ``-p pi R^2``.

Time integration: an embedded explicit Runge-Kutta pair (``dp54`` default, ``bs32``, or fixed
step ``euler``) on the node positions (and the loading-stage stress), with error control on
the positions relative to the specimen height, steps clipped to the stage boundaries.

Density (SPEC 9, ``rho <- rho exp(-e_dot dt)``): every quadrature point is a Lagrangian
material point with volume ``dV = 2 pi r |J| w``; over a step ``e_dot dt`` is taken as the
logarithmic change of that volume on the moved mesh, ``ln(dV_new/dV_old)``, which is the exact
integral of ``tr D`` along the discrete mesh motion. So ``rho_new = rho_old exp(-e_dot dt)`` is
``rho dV`` = const per point: mass is conserved to round-off, by construction.
"""

from __future__ import annotations

import os
import tempfile
import time as _time
import warnings
from dataclasses import dataclass, replace

import numpy as np
from skfem import (
    Basis,
    ElementQuad1,
    ElementQuad2,
    ElementTriP1,
    ElementTriP2,
    ElementVector,
    FacetBasis,
    asm,
)
from skfem.mapping import MappingIsoparametric

from multisinter.homogenization.material_point import COMPACTION, VISCOUS

from .assembly import Assembly
from .errors import FEMError, LockingWarning, MaterialError, MeshError, StepError
from .forms import (
    TWO_PI,
    dev,
    initial_stress_rate,
    prestress_power,
    punch_traction,
    strain_rate,
    to_tensor,
    tr,
    viscous_power,
)
from .integrate import TABLEAUS
from .mesh import check_mesh, die_mesh
from .output import to_dataset, write_netcdf
from .solver import DofSets, solve_quasistatic

__all__ = [
    "DieConfig",
    "DieModel",
    "run_die",
    "LockingWarning",
    "FULL_DENSITY_GAP",
    "FULL_DENSITY_OVERSHOOT",
]

FULL_DENSITY_GAP = (
    1e-9  # a point this close to full density is evaluated as 1 - gap (DieModel.evaluate)
)
# ... and may creep past full density by at most this before it is an error: evaluated at 1 - gap, a
# porosity law (Olevsky: K ~ G / gap) still compresses the point at ~gap / tau per unit time (tau
# the
# shear relaxation time), so it crosses 1 + gap after 2 tau, 1 + 1e-6 only after ~1000 tau
FULL_DENSITY_OVERSHOOT = 1e-6


@dataclass(frozen=True)
class DieConfig:
    """Every option of the die model (SI units), one per field with its unit in the comment;
    validated on construction (``ValueError`` naming the field and value).

    Groups: geometry and mesh (``radius``, ``height`` [m], ``fill_density`` [1], ``nr``, ``nz``,
    ``element``, ``order``, gradings, ``refine``, ``intorder``; :meth:`mesh`), boundary conditions
    (``punch``, friction coefficients [1], ``friction_regularization`` [1]), the stages solved
    with the compaction tangent (``compaction_stages``, ``geometric_stiffness``), time stepping
    (``method``, ``rtol``, ``adaptive``, ``dt_*`` [s or fractions of a stage], Picard options)
    and ``last_good_path`` (where a failed run writes its last good state).
    """

    # geometry and mesh
    radius: float = 0.06  # m, the 120 mm specimen
    height: float = 0.03  # m, initial fill height **[decision]** (SPEC 9)
    fill_density: float = 0.60  # relative density of the loose fill
    nr: int = 8
    nz: int = 4
    element: str = "tri"  # tri | quad
    # 1 | 2 (isoparametric quadratic); P1 triangles lock near rho -> 1
    # (benchmarks/fem_speed_error.py)
    order: int = 2
    grading_r: float = 1.0
    grading_z: float = 1.0
    refine: int = 0
    intorder: int | None = None  # default 2*order + 1
    # boundary conditions
    punch: str = "rigid"  # rigid | flexible
    wall_friction: float = 0.0  # mu_w; 0 = frictionless wall
    punch_friction: float = 0.0  # top punch face
    bottom_friction: float = 0.0  # bottom punch face
    friction_regularization: float = 1e-3  # v_eps / max|v|
    # stages
    compaction_stages: tuple = ("loading",)
    geometric_stiffness: bool = True  # initial-stress term of the loading rate problem (fem.forms)
    # time stepping
    method: str = "dp54"  # dp54 | bs32 | euler (fixed step)
    rtol: float = (
        1e-4  # local error in positions / specimen height per step (1e-7 for ODE-level checks)
    )
    adaptive: bool = True
    dt_fixed: float | None = None  # fixed step [s] when adaptive is False
    dt_initial_fraction: float = 1e-3  # first step as a fraction of the stage duration
    dt_max_fraction: float = 0.1  # largest step as a fraction of the stage duration
    dt_min: float = 1e-9  # s
    picard_tol: float = 1e-10  # friction iterations: relative change of the velocity
    picard_maxiter: int = 50
    # failure
    last_good_path: str | None = None  # where to write the last good state on failure

    def __post_init__(self):
        for k in (
            "radius",
            "height",
            "rtol",
            "dt_initial_fraction",
            "dt_max_fraction",
            "dt_min",
            "friction_regularization",
            "picard_tol",
        ):
            v = getattr(self, k)
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"DieConfig.{k} must be > 0, got {v!r}")
        if not (0.0 < self.fill_density < 1.0):
            raise ValueError(
                f"DieConfig.fill_density must lie in (0, 1), got {self.fill_density!r}"
            )
        if self.method not in TABLEAUS:
            raise ValueError(
                f"DieConfig.method must be one of {sorted(TABLEAUS)}, got {self.method!r}"
            )
        if self.method == "euler" and self.adaptive:
            raise ValueError(
                "DieConfig.method 'euler' has no error estimate: set adaptive=False and dt_fixed"
            )
        if not self.adaptive and (self.dt_fixed is None or not self.dt_fixed > 0):
            raise ValueError(
                f"DieConfig.dt_fixed must be > 0 s when adaptive is False, got {self.dt_fixed!r}"
            )
        if self.punch not in ("rigid", "flexible"):
            raise ValueError(f"DieConfig.punch must be 'rigid' or 'flexible', got {self.punch!r}")
        for k in ("wall_friction", "punch_friction", "bottom_friction"):
            v = getattr(self, k)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"DieConfig.{k} must be >= 0, got {v!r}")

    def mesh(self):
        """The specimen mesh of these options (:func:`fem.mesh.die_mesh`)."""
        return die_mesh(
            self.radius,
            self.height,
            self.nr,
            self.nz,
            self.element,
            self.order,
            self.grading_r,
            self.grading_z,
            self.refine,
        )


class _Reject(Exception):
    """A trial state the step controller may retry with a smaller step."""

    def __init__(self, kind, message, error=None):
        super().__init__(message)
        self.kind = kind
        self.error = error


def _vector_element(mesh):
    name = type(mesh).__name__
    table = {
        "MeshTri1": ElementTriP1,
        "MeshTri2": ElementTriP2,
        "MeshQuad1": ElementQuad1,
        "MeshQuad2": ElementQuad2,
    }
    if name not in table:
        raise MeshError(f"unsupported mesh type {name}; use MeshTri/MeshTri2/MeshQuad/MeshQuad2")
    return ElementVector(table[name]()), (2 if name.endswith("2") else 1)


class _VolumeMap:
    """What :meth:`DieModel.point_volumes` keeps between calls: the isoparametric map's element
    dofs, shape functions and derivatives at the reference quadrature points, and the weights
    (``None`` for an affine mapping: then a basis is built per call)."""

    def __init__(self, element_dofs, phi, dphi, weights):
        self.element_dofs, self.phi, self.dphi, self.weights = element_dofs, phi, dphi, weights

    @classmethod
    def build(cls, mesh, element, intorder):
        basis = Basis(mesh, element, intorder=intorder)
        mapping = basis.mapping
        if not isinstance(mapping, MappingIsoparametric):
            return cls(None, None, None, None)
        t = mapping.mesh.dofs.element_dofs
        shape = [mapping.elem.lbasis(basis.X, k) for k in range(t.shape[0])]
        weights = np.broadcast_to(basis.W, (basis.nelems, basis.W.shape[-1]))
        return cls(t, [f for f, _ in shape], [d for _, d in shape], weights)

    def volumes(self, X, mesh, element, intorder):
        if self.element_dofs is None:
            basis = Basis(replace(mesh, doflocs=X), element, intorder=intorder)
            return TWO_PI * basis.mapping.F(basis.X)[0] * basis.dx
        # the operations of skfem's MappingIsoparametric (Fmap, J, detDF) and CellBasis.dx, in
        # the same order, so that the result is the same to the last bit
        t = self.element_dofs
        shape = (t.shape[1], self.weights.shape[1])

        def field(i, values):
            out = np.zeros(shape)
            for k in range(t.shape[0]):
                out += X[i, t[k, :]][:, None] * values(k)
            return out

        r = field(0, lambda k: self.phi[k])
        J = [[field(i, lambda k, j=j: self.dphi[k][j]) for j in range(2)] for i in range(2)]
        det = J[0][0] * J[1][1] - J[0][1] * J[1][0]
        return TWO_PI * r * (np.abs(det) * self.weights)


class DieModel:
    """Axisymmetric die model (module docstring).

    Parameters
    ----------
    material : homogenization.material_point.MaterialPoint
        Any backing (closed form, table, FE^2 coefficients).
    schedule
        Any object with ``temperature(t)`` [K], ``pressure(t)`` [Pa], ``stage_name(t)`` and
        ``boundaries`` [s] (e.g. ``homogenization.material_point.ProcessSchedule``).
    config : DieConfig
        The options.
    mesh : skfem mesh, optional
        An isoparametric mesh with the boundaries ``axis``, ``wall``, ``bottom``, ``top``
        (default: ``config.mesh()``).

    Attributes
    ----------
    mesh0, element, intorder
        The initial mesh [m], the velocity element and the quadrature order.
    mass_q : numpy.ndarray
        Lagrangian mass of every quadrature point, (n_cells, n_points) [m^3 of solid].
    records : list of dict
        The accepted states (:meth:`record`), the rows of ``fem.output.to_dataset``.
    """

    def __init__(self, material, schedule, config: DieConfig = DieConfig(), mesh=None):
        self.material, self.schedule, self.config = material, schedule, config
        mesh = config.mesh() if mesh is None else mesh
        check_mesh(mesh, "input mesh")
        for name in ("axis", "wall", "bottom", "top"):
            if mesh.boundaries is None or name not in mesh.boundaries:
                raise MeshError(
                    f"input mesh lacks the named boundary {name!r} (axis, wall, bottom, top)"
                )
        self.element, order = _vector_element(mesh)
        if order == 1:
            warnings.warn(
                "linear (P1/Q1) velocity elements lock volumetrically as the body approaches full "
                "density "
                "(the bulk-to-shear viscosity ratio K/G grows without bound; Olevsky: K/G = 4/3 "
                "rho/(1 - rho), "
                "20 at rho = 0.94): with wall friction the cell densities then oscillate from cell "
                "to cell and "
                "the oscillation grows under mesh refinement (P1 triangles, full protocol, 30 MPa, "
                "mu_w 0.3: "
                "largest jump between neighbouring cells 0.06 at 8x4, 0.12 at 16x8, against 0.006 "
                "for P2 8x4; "
                "benchmarks/results/fem_speed_error.md). Mean density and punch displacement stay "
                "usable; "
                "the density field does not. Use order=2 (the default)",
                LockingWarning,
                stacklevel=2,
            )
        self.intorder = config.intorder or 2 * order + 1
        self.mesh0 = mesh
        basis = Basis(mesh, self.element, intorder=self.intorder)
        if not (
            np.allclose(basis.doflocs[:, 0::2], mesh.doflocs)
            and np.allclose(basis.doflocs[:, 1::2], mesh.doflocs)
        ):
            raise MeshError(
                "velocity dofs do not coincide with the mesh nodes (use an isoparametric mesh)"
            )
        self.dofs = DofSets.build(
            basis,
            mesh,
            config.punch,
            config.wall_friction,
            config.punch_friction,
            config.bottom_friction,
        )
        self.R = float(mesh.doflocs[0].max())
        det = basis.mapping.detDF(basis.X)
        if np.any(det <= 0):  # check_mesh passed: all negative -> clockwise numbering
            raise MeshError(
                "input mesh is numbered clockwise; renumber its elements counter-clockwise"
            )
        self.dV0 = TWO_PI * basis.mapping.F(basis.X)[0] * basis.dx
        self.mass_q = config.fill_density * self.dV0  # Lagrangian mass of every quadrature point
        self.assembly = Assembly(
            mesh, self.element, self.intorder
        )  # fixed structure of every solve
        self.top_nodes = np.unique(mesh.facets[:, mesh.boundaries["top"]])
        self.n_vertices = int(mesh.t[: (3 if mesh.t.shape[0] in (3, 6) else 4)].max()) + 1
        self.n_solves = 0
        self.records: list[dict] = []
        self._volume_map = None  # point_volumes: built on first use

    # -- one right-hand side ------------------------------------------------------------------
    def _geometry(self, X):
        geom = self.assembly.geometry(X)
        det = geom.detJ
        if np.any(det <= 0):
            bad = np.where(np.any(det <= 0, axis=1))[0]
            raise _Reject(
                "inversion",
                f"{bad.size} element(s) inverted, first element {int(bad[0])} "
                f"(Jacobian determinant {det[bad[0]].min():.3e})",
                bad,
            )
        r = geom.x[0]
        return geom, r, TWO_PI * r * geom.dx

    def point_volumes(self, X) -> np.ndarray:
        """Volumes of the quadrature points on node positions ``X``.

        The same numbers, bit for bit, as ``2 pi r dx`` of a ``skfem.Basis`` of the element on
        the mesh moved to ``X``, without rebuilding that mesh and basis: what does not change
        with the node positions (element dofs, the geometry element's shape functions and their
        derivatives at the reference quadrature points, the weights) is computed on the first
        call. Meshes with an affine mapping (linear triangles) build the basis every call.

        Parameters
        ----------
        X : numpy.ndarray
            Node positions (2, n_nodes) [m].

        Returns
        -------
        numpy.ndarray
            ``dV = 2 pi r |det J| w`` (n_cells, n_quadrature_points) [m^3].
        """
        if self._volume_map is None:
            self._volume_map = _VolumeMap.build(self.mesh0, self.element, self.intorder)
        return self._volume_map.volumes(X, self.mesh0, self.element, self.intorder)

    def _pressure_rate(self, t, k):
        b = self.schedule.boundaries
        t0, t1 = float(b[k]), float(b[k + 1])
        eps = 1e-9 * (t1 - t0)
        return (self.schedule.pressure(t1 - eps) - self.schedule.pressure(t0)) / (t1 - t0 - eps)

    def _coefficients(self, t, rho, T, regime, k):
        """The material at the points of density ``rho`` and temperature ``T`` [K]: ``(G, K,
        sigma_s, load)``, the viscosities [Pa s], the sintering stress [Pa] and the punch pressure
        [Pa] in the viscous regime; the compaction tangent moduli [Pa], ``None`` and the punch
        pressure rate [Pa/s] in the loading regime. A non-positive or non-finite coefficient is a
        :class:`fem.errors.MaterialError` that names the point."""
        if regime == VISCOUS:
            coef = self.material.viscous_coefficients(rho, T)
            G, K = (
                np.broadcast_to(coef.shear_viscosity, rho.shape),
                np.broadcast_to(coef.bulk_viscosity, rho.shape),
            )
            s0 = np.broadcast_to(coef.sintering_stress, rho.shape)
            names = ("shear viscosity G", "bulk viscosity K")
            load = float(self.schedule.pressure(t))
        else:
            tan = self.material.compaction_tangent(rho, T)
            G, K = (
                np.broadcast_to(tan.shear_modulus, rho.shape),
                np.broadcast_to(tan.bulk_modulus, rho.shape),
            )
            s0 = None
            names = ("compaction shear modulus G_t", "compaction bulk modulus K_t")
            load = self._pressure_rate(t, k)
        for name, arr in zip(names, (G, K)):
            badm = ~np.isfinite(arr) | (arr <= 0)
            if np.any(badm):
                e, q = np.argwhere(badm)[0]
                raise MaterialError(
                    f"material {getattr(self.material, 'name', type(self.material).__name__)!r} "
                    "returned a "
                    f"non-positive or non-finite {name} = {arr[e, q]!r} at element {int(e)}, "
                    "quadrature point "
                    f"{int(q)} (relative density {rho[e, q]:.6g}, T = {T:.2f} K, t = {t:.6g} s)",
                    time=t,
                )
        if s0 is not None and not np.all(np.isfinite(s0)):
            e, q = np.argwhere(~np.isfinite(s0))[0]
            raise MaterialError(
                f"material {getattr(self.material, 'name', type(self.material).__name__)!r} "
                "returned a "
                f"non-finite sintering stress sigma_s = {s0[e, q]!r} at element {int(e)}, "
                "quadrature point "
                f"{int(q)} (relative density {rho[e, q]:.6g}, T = {T:.2f} K, t = {t:.6g} s)",
                time=t,
            )
        return G, K, s0, load

    def evaluate(self, t, X, S, regime, k, W=None):
        """One quasi-static solve.

        Parameters
        ----------
        t : float
            Time [s].
        X : numpy.ndarray
            Node positions (2, n_nodes) [m].
        S : numpy.ndarray or None
            Loading regime: the integrated stress (4, n_cells, n_points) [Pa] (rr, zz, tt, rz).
        regime : str
            ``VISCOUS`` or ``COMPACTION`` (``homogenization.material_point``).
        k : int
            Index of the schedule stage.
        W : numpy.ndarray, optional
            Loading regime: the integrated friction nodal forces on the body [N].

        Returns
        -------
        dict
            ``V`` node velocities (2, n_nodes) [m/s]; ``sigma`` and ``D`` stress [Pa] and strain
            rate [1/s] at the points (4, n_cells, n_points); ``dS``, ``dW`` their rates in the
            loading regime; ``rho`` [1] and ``dV`` [m^3] at the points; ``T`` [K], ``load`` (the
            punch pressure [Pa] or its rate [Pa/s]); and the inputs.
        """
        cfg = self.config
        geom, r, dV = self._geometry(X)
        asb = self.assembly
        rho = self.mass_q / dV
        T = float(self.schedule.temperature(t))
        # a point at full density (a material whose viscosity diverges there, e.g. a table with
        # extrapolation = "olevsky", drives the porosity to 0 exponentially, below round-off within
        # tens of relaxation times) is evaluated at 1 - FULL_DENSITY_GAP; only a density beyond
        # 1 + FULL_DENSITY_OVERSHOOT is an error
        bad = ~np.isfinite(rho) | (rho <= 0) | (rho > 1.0 + FULL_DENSITY_OVERSHOOT)
        rho = np.minimum(rho, 1.0 - FULL_DENSITY_GAP)
        if np.any(bad):
            e, q = np.argwhere(bad)[0]
            raise _Reject(
                "density",
                f"relative density {(self.mass_q / dV)[e, q]:.9g} outside (0, 1) at element "
                f"{int(e)}, "
                f"quadrature point {int(q)} (the material has no law there)",
            )
        G, K, s0, load = self._coefficients(t, rho, T, regime, k)
        C = asb.coefficients(viscous_power, geom, G=G, K=K)
        if regime != VISCOUS and cfg.geometric_stiffness:
            C = C + asb.coefficients(
                initial_stress_rate, geom, s_rr=S[0], s_zz=S[1], s_tt=S[2], s_rz=S[3]
            )
        A = asb.matrix(asb.local(C, geom))
        b = np.zeros(asb.N)
        if s0 is not None:
            b -= asb.linear(
                prestress_power, geom, s_rr=s0, s_zz=s0, s_tt=s0, s_rz=np.zeros_like(s0)
            )
        trac = None
        if cfg.punch == "flexible":
            mesh = replace(self.mesh0, doflocs=X)
            fb = FacetBasis(
                mesh, self.element, facets=mesh.boundaries["top"], intorder=self.intorder
            )
            trac = asm(punch_traction, fb, pressure=load)
            b += trac
        sol = solve_quasistatic(
            A,
            b,
            self.dofs,
            -load * np.pi * self.R**2,
            cfg.friction_regularization,
            cfg.picard_tol,
            cfg.picard_maxiter,
            time=t,
            normal_load=trac,
        )
        self.n_solves += 1
        uh = asb.interpolate(geom, sol.u)
        D = strain_rate(uh, r)
        Dd = dev(D)
        rate = (
            2.0 * G * Dd[0] + K * tr(D),
            2.0 * G * Dd[1] + K * tr(D),
            2.0 * G * Dd[2] + K * tr(D),
            2.0 * G * Dd[3],
        )
        if regime == VISCOUS:
            sigma = np.stack([rate[0] + s0, rate[1] + s0, rate[2] + s0, rate[3]])
            dS = None
        else:
            sigma = S
            dS = np.stack(rate)
        V = np.stack([sol.u[0::2], sol.u[1::2]])
        dW = sol.friction_force if regime != VISCOUS else None
        W = (np.zeros(self.dofs.n) if W is None else W) if regime != VISCOUS else sol.friction_force
        return dict(
            t=t,
            X=X,
            V=V,
            dS=dS,
            dW=dW,
            W=W,
            sigma=sigma,
            D=np.stack(D),
            rho=rho,
            dV=dV,
            T=T,
            load=load,
            regime=regime,
            sol=sol,
            geometry=geom,
        )

    # -- bookkeeping of one accepted state ----------------------------------------------------
    def record(self, ev, k, dt):
        """Append the accepted state ``ev`` to :attr:`records` (the rows of
        ``fem.output.to_dataset``).

        Parameters
        ----------
        ev : dict
            The result of :meth:`evaluate` for the state to record.
        k : int
            Index of the schedule stage the state belongs to (names the ``stage`` column).
        dt : float
            The step [s] that led to the state (0 for the initial state).

        Returns
        -------
        dict
            The record appended: time [s], stage, positions [m], cell densities [1], forces [N], ...
        """
        d = self.dofs
        sol = ev["sol"]
        dV, rho = ev["dV"], ev["rho"]
        Vc = dV.sum(axis=1)
        w = dV / Vc[:, None]
        p_now = float(self.schedule.pressure(ev["t"]))
        if ev["regime"] == VISCOUS:
            punch = p_now * np.pi * self.R**2
            bottom = float(np.sum(sol.reaction[d.bottom_z]))
            wall = float(np.sum(sol.friction_force[d.wall_z])) if d.friction else 0.0
            equilibrium = (
                0.0  # the viscous stress is the solve's own: equilibrium to solver precision
            )
        else:  # forces carried by the integrated state: stress S and friction nodal forces W
            S, W = ev["sigma"], ev["W"]
            fint = self.assembly.linear(
                prestress_power, ev["geometry"], s_rr=S[0], s_zz=S[1], s_tt=S[2], s_rz=S[3]
            )
            # the top-wall corner nodes move with the punch: their friction is not punch force
            punch = -float(np.sum(fint[d.top_z] - W[d.top_z]))
            bottom = float(np.sum(fint[d.bottom_z]))
            wall = float(np.sum(W[d.wall_z]))
            # equilibrium of the integrated stress with the loads on the current mesh: interior
            # nodes carry no force, wall nodes carry the friction W, the punch carries p pi R^2
            free = np.ones(d.n, bool)
            free[d.fixed] = False
            free[d.top_z] = False
            scale = max(abs(p_now) * np.pi * self.R**2, 1e-300)
            equilibrium = (
                max(
                    float(np.max(np.abs(fint[free] - W[free]), initial=0.0)),
                    abs(punch - p_now * np.pi * self.R**2),
                )
                / scale
            )
        X = ev["X"]
        top_nodes = self.top_nodes
        rec = dict(
            time=ev["t"],
            stage=self.schedule.stages[k].name if hasattr(self.schedule, "stages") else str(k),
            regime=ev["regime"],
            temperature=ev["T"],
            pressure=p_now,
            dt=dt,
            X=X.copy(),
            V=ev["V"].copy(),
            rho_cell=self.mass_q.sum(axis=1) / Vc,
            cell_volume=Vc,
            sigma_cell=to_tensor(np.einsum("cen,en->ce", ev["sigma"], w)),
            D_cell=to_tensor(np.einsum("cen,en->ce", ev["D"], w)),
            height=float(X[1, top_nodes].mean()),
            mean_density=float(np.sum(self.mass_q) / np.sum(dV)),
            mass=float(np.sum(rho * dV)),
            volume=float(np.sum(dV)),
            punch_force=punch,
            bottom_force=bottom,
            wall_friction_force=wall,
            applied_punch_force=p_now * np.pi * self.R**2,
            equilibrium_error=equilibrium,
            punch_velocity=float(ev["V"][1, top_nodes].mean()),
            picard_iterations=sol.iterations,
        )
        self.records.append(rec)
        return rec

    def _fail(self, exc_type, message, t):
        path = self.config.last_good_path or os.path.join(
            tempfile.gettempdir(), f"multisinter_fem_last_good_{os.getpid()}.nc"
        )
        written = None
        try:
            stage = f" ({self.schedule.stage_name(t)} stage)"
        except Exception:  # noqa: BLE001 - the schedule's own trouble must not hide this failure
            stage = ""
        if self.records:
            last = self.records[-1]["time"]
            write_netcdf(to_dataset(self, status=f"failed at t={t:.9g} s{stage}: {message}"), path)
            written = path
            message = f"{message}; last good state: t = {last:.9g} s"
        else:
            message = f"{message}; no state to write (failed on the initial state)"
        return exc_type(f"t = {t:.9g} s{stage}: {message}", time=t, last_good_path=written)

    # -- the run ------------------------------------------------------------------------------
    def run(self, t_start: float | None = None, t_stop: float | None = None, X0=None):
        """Integrate the schedule, or the part ``[t_start, t_stop]`` of it.

        Parameters
        ----------
        t_start, t_stop : float, optional
            Where to start and stop [s] (default: the schedule's start and end). Steps are sized
            as in the whole run (fractions of the whole stage), the last one of a part clipped to
            ``t_stop``, so a run in parts takes the whole run's steps up to the cut. A part may
            not start inside a stage of ``config.compaction_stages`` (the integrated stress is
            not an input).
        X0 : numpy.ndarray, optional
            Node positions (2, n_nodes) [m] at ``t_start`` (default: the mesh's).

        Returns
        -------
        xarray.Dataset
            The records as :func:`fem.output.to_dataset` lays them out (those of this part only,
            the first one at ``t_start``). A failure raises a :class:`fem.errors.FEMError` after
            writing the last good state.
        """
        cfg = self.config
        b = np.asarray(self.schedule.boundaries, dtype=float)
        names = [self.schedule.stage_name(0.5 * (b[k] + b[k + 1])) for k in range(len(b) - 1)]
        t = float(b[0]) if t_start is None else float(t_start)
        t_stop = float(b[-1]) if t_stop is None else float(t_stop)
        if not (b[0] <= t < t_stop <= b[-1]):
            raise ValueError(
                f"DieModel.run: need {b[0]:g} <= t_start < t_stop <= {b[-1]:g} s, got {t!r}, "
                f"{t_stop!r}"
            )
        k_first = int(self.schedule.stage_index(t))
        if t > b[k_first] and names[k_first] in cfg.compaction_stages:
            raise ValueError(
                f"DieModel.run: t_start = {t:g} s lies inside the compaction stage "
                f"{names[k_first]!r} "
                "(its integrated stress is not an input): start at a stage boundary or in a "
                "viscous stage"
            )
        X = self.mesh0.doflocs.copy() if X0 is None else np.array(X0, dtype=float)
        if X.shape != self.mesh0.doflocs.shape:
            raise ValueError(
                f"DieModel.run: X0 must have shape {self.mesh0.doflocs.shape}, got {X.shape}"
            )
        S = np.zeros((4,) + self.mass_q.shape)
        W = np.zeros(self.dofs.n)
        self.records = []
        self.wall_time = 0.0
        t_wall = _time.perf_counter()
        self.record(
            self._safe_eval(
                t, X, S, COMPACTION if names[k_first] in cfg.compaction_stages else VISCOUS, k_first
            ),
            k_first,
            0.0,
        )
        for k in range(k_first, len(b) - 1):
            if b[k] >= t_stop:
                break
            t, X, S, W = self._run_stage(
                k, names[k], float(b[k]), float(b[k + 1]), t_stop, t, X, S, W
            )
        self.wall_time = _time.perf_counter() - t_wall
        return to_dataset(self)

    def _run_stage(self, k, name, t0, t1, t_stop, t, X, S, W):
        """Integrate stage ``k`` (``name``, from ``t0`` to ``t1`` [s], clipped to ``t_stop``) from
        the state ``t, X, S, W`` with the Runge-Kutta pair of ``config.method``: fixed steps, or
        adaptive ones (a rejected step is retried at a quarter of its size on a density or
        inversion failure, or at the step-size controller's factor on a local error above
        ``config.rtol``). Records every accepted state; returns the state at the stage's end."""
        cfg = self.config
        tab = TABLEAUS[cfg.method]
        regime = COMPACTION if name in cfg.compaction_stages else VISCOUS
        dur = t1 - t0
        t1 = min(t1, t_stop)
        if regime == COMPACTION:  # stress state starts from the last recorded stress
            S = self._last_sigma if hasattr(self, "_last_sigma") else S
            W = self._last_W if hasattr(self, "_last_W") else W
        h = cfg.dt_fixed if not cfg.adaptive else cfg.dt_initial_fraction * dur
        hmax = cfg.dt_max_fraction * dur if cfg.adaptive else cfg.dt_fixed
        k1 = self._safe_eval(t, X, S, regime, k, W)
        while t < t1 - 1e-12 * dur:
            h = min(h, hmax, t1 - t)
            if t1 - (t + h) < 1e-9 * dur:
                h = t1 - t
            try:
                ks, X_new, S_new, W_new, k_new = self._rk_step(tab, t, h, X, S, W, k1, regime, k)
            except _Reject as rej:
                if not cfg.adaptive:
                    raise self._fail(
                        StepError if rej.kind == "inversion" else MaterialError,
                        f"the step dt = {h:.6g} s ({name} stage) gives {rej}",
                        t,
                    ) from None
                h *= 0.25
                if h < cfg.dt_min:
                    raise self._fail(
                        StepError if rej.kind == "inversion" else MaterialError,
                        f"step fell below dt_min = {cfg.dt_min:g} s in the {name} stage: {rej}",
                        t,
                    ) from None
                continue
            except FEMError as exc:
                raise self._fail(type(exc), str(exc), t) from None
            if cfg.adaptive:
                err = self._step_error(tab, t, h, X, S_new, ks, regime)
                fac = (
                    5.0
                    if err == 0
                    else min(5.0, max(0.2, 0.9 * err ** (-1.0 / (tab.error_order + 1))))
                )
                if err > 1.0:
                    h *= fac
                    if h < cfg.dt_min:
                        raise self._fail(
                            StepError,
                            f"step fell below dt_min = {cfg.dt_min:g} s in the "
                            f"{name} stage (error control)",
                            t,
                        )
                    continue
            t, X, S, W, k1 = t + h, X_new, S_new, W_new, k_new
            self.record(k_new, k, h)
            if cfg.adaptive:
                h *= fac
        self._last_sigma = k1["sigma"]
        self._last_W = k1["W"]
        return t, X, S, W

    def _rk_step(self, tab, t, h, X, S, W, k1, regime, k):
        """One Runge-Kutta step of size ``h`` from ``t`` (tableau ``tab``, ``k1`` the evaluation at
        the start): the node positions, and in the loading regime the integrated stress and
        friction forces, advanced with the stage rates. Returns ``(stage evaluations, X, S, W,
        evaluation at the end)``."""
        ks = [k1]
        for i in range(1, tab.stages):
            Xi = X + h * sum(a * kk["V"] for a, kk in zip(tab.a[i], ks))
            Si = (
                S + h * sum(a * kk["dS"] for a, kk in zip(tab.a[i], ks))
                if regime == COMPACTION
                else S
            )
            Wi = (
                W + h * sum(a * kk["dW"] for a, kk in zip(tab.a[i], ks))
                if regime == COMPACTION
                else W
            )
            ti = t + tab.c[i] * h
            ks.append(self.evaluate(ti, Xi, Si, regime, k, Wi))
        if tab.fsal:
            X_new, S_new, k_new = (
                ks[-1]["X"],
                ks[-1]["sigma"] if regime == COMPACTION else S,
                ks[-1],
            )
            W_new = ks[-1]["W"]
        else:
            X_new = X + h * sum(bb * kk["V"] for bb, kk in zip(tab.b, ks))
            S_new = (
                S + h * sum(bb * kk["dS"] for bb, kk in zip(tab.b, ks))
                if regime == COMPACTION
                else S
            )
            W_new = (
                W + h * sum(bb * kk["dW"] for bb, kk in zip(tab.b, ks))
                if regime == COMPACTION
                else W
            )
            k_new = self.evaluate(t + h, X_new, S_new, regime, k, W_new)
        return ks, X_new, S_new, W_new, k_new

    def _step_error(self, tab, t, h, X, S_new, ks, regime):
        """The step's local error relative to the tolerance (``> 1``: rejected): the embedded
        estimate of the node positions over ``rtol`` times the specimen height, and in the loading
        regime also that of the integrated stress over ``rtol`` times its scale (the largest of
        the stress, the punch pressure and 1 Pa)."""
        cfg = self.config
        eX = h * sum(e * kk["V"] for e, kk in zip(tab.b_err, ks))
        H = max(float(np.ptp(X[1])), 1e-300)
        err = np.max(np.abs(eX)) / (cfg.rtol * H)
        if regime == COMPACTION:
            eS = h * sum(e * kk["dS"] for e, kk in zip(tab.b_err, ks))
            scale = max(np.max(np.abs(S_new)), float(self.schedule.pressure(t + h)), 1.0)
            err = max(err, np.max(np.abs(eS)) / (cfg.rtol * scale))
        return err

    def _safe_eval(self, t, X, S, regime, k, W=None):
        try:
            return self.evaluate(t, X, S, regime, k, W)
        except _Reject as rej:
            raise self._fail(
                StepError if rej.kind == "inversion" else MaterialError, str(rej), t
            ) from None
        except FEMError as exc:
            raise self._fail(type(exc), str(exc), t) from None


def run_die(material, schedule, config: DieConfig = DieConfig(), mesh=None, output=None):
    """Run the die model.

    Parameters
    ----------
    material, schedule, config, mesh
        As :class:`DieModel`.
    output : str or pathlib.Path, optional
        Also write the Dataset there (netCDF).

    Returns
    -------
    xarray.Dataset
        :meth:`DieModel.run`'s.
    """
    model = DieModel(material, schedule, config, mesh)
    ds = model.run()
    if output is not None:
        write_netcdf(ds, output)
    return ds
