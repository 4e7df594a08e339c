"""A periodic cell: packing generation and deformation at a constant velocity gradient (SPEC 5)."""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..material import Material, get_material
from ..packing import cube_for_fraction, random_loose_box, sample_radii
from ..particle_output import ParticleOutput
from ..recording import Recorder
from ..simulation import ContactModel, Simulation
from . import common_params as P
from ._common import progress_bar, provenance
from ._params import SizeDistribution, check, defaults, keyword_function, param

COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")


@dataclass(frozen=True)
class PeriodicPackingParams(SizeDistribution):
    """A periodic packing: random insertion in a cube, frictionless isotropic compression,
    relaxation."""

    n_particles: int = P.n_particles(500)
    seed: int = P.seed()
    distribution: str = P.distribution("monodisperse")
    solid_fraction: float = param(
        0.6, "solid fraction of the periodic packing", units="1", section="packing", lo=0.0, hi=0.74
    )
    insertion_solid_fraction: float = P.insertion_solid_fraction(0.3)
    strain_per_step: float = param(
        2e-5, "isotropic compression strain per step", units="1", section="packing", lo=0.0
    )
    relax_steps: int = param(
        2000, "relaxation steps at fixed cell", units="1", section="packing", lo=0, lo_open=False
    )
    safety: float = P.generation_safety()

    def __post_init__(self):
        check(self)


@dataclass(frozen=True)
class PeriodicParams:
    """A periodic cell deformed at a constant macroscopic velocity gradient up to a strain."""

    strain_rate: tuple | None = param(
        None,
        "velocity gradient L, dH/dt = L H (default: zero)",
        units="1/s",
        section="protocol",
        type="matrix3",
    )
    strain: float = param(
        0.05,
        "largest strain component to reach",
        units="1",
        section="protocol",
        lo=0.0,
        lo_open=False,
    )
    mass_scaling: float = P.mass_scaling()
    safety: float = P.safety(0.2)
    n_output: int = P.n_output(50)

    def __post_init__(self):
        check(self)


_PK = defaults(PeriodicPackingParams)
_D = defaults(PeriodicParams)


def run_packing(
    params: PeriodicPackingParams, material: Material | None = None, *, progress: bool = False
):
    """A periodic packing at ``solid_fraction``: random insertion in a cube at
    ``insertion_solid_fraction``, then frictionless isotropic compression by affine cell
    deformation at ``strain_per_step`` and ``relax_steps`` of relaxation at fixed cell.

    Parameters
    ----------
    params : PeriodicPackingParams
    material : dem.material.Material, optional
        Default: the NiAl preset (its friction is switched off for the generation).
    progress : bool
        Show a progress bar.

    Returns
    -------
    positions : numpy.ndarray
        Shape ``(n, 3)`` [m].
    radii : numpy.ndarray
        Shape ``(n,)`` [m].
    H : numpy.ndarray
        The cell matrix (columns: cell vectors) [m].
    """
    p = params
    n_particles, seed, distribution, solid_fraction = (
        p.n_particles,
        p.seed,
        p.distribution,
        p.solid_fraction,
    )
    insertion_solid_fraction, strain_per_step, safety, relax_steps = (
        p.insertion_solid_fraction,
        p.strain_per_step,
        p.safety,
        p.relax_steps,
    )
    dist_kw = p.size_kw()
    material = material or get_material()
    if not (insertion_solid_fraction < solid_fraction < 0.74):
        raise ValueError(
            f"packing.solid_fraction must lie in ({insertion_solid_fraction}, 0.74), got "
            f"{solid_fraction!r}"
        )
    rng = np.random.default_rng(seed)
    radii = sample_radii(n_particles, rng, distribution, **dist_kw)
    Lb = cube_for_fraction(radii, insertion_solid_fraction)
    pos, radii = random_loose_box(radii, [Lb] * 3, rng)
    sim = Simulation(
        pos,
        radii,
        material.with_overrides(friction=0.0),
        ContactModel("hertz"),
        H=np.eye(3) * Lb,
        periodic=[True] * 3,
        safety=safety,
    )
    target_V = sim.solid_volume() / solid_fraction
    bar = progress_bar(None, "periodic packing", progress)
    while sim.cell_volume() > target_V * (1 + 1e-9):
        # shrink at a constant strain per step, exactly onto the target volume
        rate = strain_per_step / sim.dt
        n = 200
        need = math.log(sim.cell_volume() / target_V) / 3.0
        if rate * sim.dt * n > need:
            n = max(1, int(math.ceil(need / (rate * sim.dt))))
            rate = need / (n * sim.dt)
        sim.set_velocity_gradient(-rate * np.eye(3))
        sim.run(n)
        if bar is not None:
            bar.update(1)
    sim.set_velocity_gradient(np.zeros((3, 3)))
    sim.vel[:] = 0.0
    sim.run(relax_steps)
    if bar is not None:
        bar.close()
    return sim.pos.copy(), sim.radius.copy(), sim.H.copy()


periodic_packing = keyword_function(
    run_packing,
    PeriodicPackingParams,
    "periodic_packing",
    """A periodic packing at ``solid_fraction``: random insertion in a cube, frictionless isotropic
    compression, relaxation (:func:`run_packing` of :class:`PeriodicPackingParams`).
    """,
    leading=("n_particles",),
)


def run(
    params: PeriodicParams,
    material: Material | None = None,
    contact: ContactModel | None = None,
    *,
    packing: PeriodicPackingParams | None = None,
    positions=None,
    radii=None,
    H=None,
    progress: bool = False,
    particle_output: ParticleOutput | None = None,
) -> xr.Dataset:
    """A periodic cell deformed at a constant macroscopic velocity gradient ``strain_rate`` (3x3
    [1/s], e.g. ``-1e3`` on zz for compression, symmetric off-diagonals for shear) until the largest
    strain component reaches ``strain``.

    Parameters
    ----------
    params : PeriodicParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    contact : dem.simulation.ContactModel, optional
        Default: Hertz with the material's friction and damping.
    packing : PeriodicPackingParams, optional
        The packing generated without ``positions`` (default: ``PeriodicPackingParams()``); its
        ``seed`` is recorded.
    positions, radii, H : numpy.ndarray, optional
        A packing to start from: centres [m], radii [m], cell matrix [m].
    progress : bool
        Show progress bars.
    particle_output : dem.particle_output.ParticleOutput, optional
        Frames at simulated time.

    Returns
    -------
    xarray.Dataset
        Over simulated ``time`` [s]: Love-Weber ``stress`` [Pa] (dims ``time, i, j``), ``pressure``
        [Pa], ``relative_density`` [1], ``strain_rate`` [1/s], ``cell`` [m], energies [J],
        ``coordination_number``.
    """
    packing = packing if packing is not None else PeriodicPackingParams()
    strain_rate, strain, mass_scaling, safety, n_output = (
        params.strain_rate,
        params.strain,
        params.mass_scaling,
        params.safety,
        params.n_output,
    )
    seed = packing.seed
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if positions is None:
        positions, radii, H = run_packing(packing, material, progress=progress)
    Lr = (
        np.zeros((3, 3))
        if strain_rate is None
        else np.asarray(strain_rate, dtype=float).reshape(3, 3)
    )
    if not np.all(np.isfinite(Lr)):
        raise ValueError("protocol.strain_rate contains non-finite values")
    sim = Simulation(
        positions,
        radii,
        material,
        contact,
        H=H,
        periodic=[True] * 3,
        mass_scaling=mass_scaling,
        safety=safety,
    )
    sim.set_velocity_gradient(Lr)
    rmax = float(np.abs(Lr).max())
    duration = strain / rmax if rmax > 0 else 1000 * sim.dt
    t_out = np.linspace(0, duration, int(n_output) + 1)
    m_solid = float(np.sum(material.density * 4 / 3 * np.pi * sim.radius**3))
    D = 0.5 * (Lr + Lr.T)
    rec = Recorder()
    rec.coordinate("time", "time", "s", "simulated time")
    rec.variable(
        "stress",
        "stress",
        "Pa",
        "Love-Weber stress (tension positive)",
        dims=("time", "i", "j"),
        shape=(3, 3),
    )
    rec.derived(
        "pressure",
        "Pa",
        "mean pressure -tr(sigma)/3",
        lambda r: [-np.trace(s) / 3 for s in r["stress"]],
    )
    rec.variable("density", "relative_density", "1", "solid fraction sum(m)/(rho_theo V)")
    rec.derived(
        "strain_rate", "1/s", "macroscopic strain rate sym(L)", lambda r: D, dims=("i", "j")
    )
    rec.variable(
        "H",
        "cell",
        "m",
        "cell matrix (columns: cell vectors)",
        dims=("time", "i", "j"),
        shape=(3, 3),
    )
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy of the fluctuating motion")
    rec.variable("eel", "elastic_energy", "J", "elastic energy in contacts")
    rec.variable("z", "coordination_number", "1", "mean contacts per particle")
    bar = progress_bar(len(t_out), "periodic", progress)
    wall0 = _time.perf_counter()
    if particle_output is not None:
        particle_output.begin(sim, sim.t)
    for k, t_next in enumerate(t_out):
        while sim.t < t_next - 0.5 * sim.dt or (k == 0 and sim.step == 0):
            n = max(1, int(math.ceil((t_next - sim.t) / sim.dt - 0.5)))
            sim.run(min(n, 2000))
        V = sim.cell_volume()
        rec.append(
            time=sim.t,
            stress=sim.love_weber(V).copy(),
            density=m_solid / (material.theoretical_density() * V),
            ke=sim.kinetic_energy,
            eel=sim.elastic_energy,
            z=sim.coordination_number(),
            H=sim.H.copy(),
        )
        if particle_output is not None:
            particle_output.record(sim, sim.t, k + 1, last=k == len(t_out) - 1)
        if bar is not None:
            bar.update(1)
    if bar is not None:
        bar.close()
    attrs = provenance(
        "periodic",
        material,
        contact,
        n_particles=len(sim.radius),
        seed=seed,
        mass_scaling=mass_scaling,
        safety=safety,
        steps=sim.step,
        wall_time=_time.perf_counter() - wall0,
        neighbor_rebuilds=sim.rebuilds,
    )
    return rec.dataset(coords={"i": ["x", "y", "z"], "j": ["x", "y", "z"]}, attrs=attrs)


periodic = keyword_function(
    run,
    PeriodicParams,
    "periodic",
    """A periodic cell deformed at a constant velocity gradient (:func:`run` of
    :class:`PeriodicParams`); without ``positions``, on the packing of ``n_particles``, ``seed``,
    ``distribution``, ``solid_fraction`` and ``packing_kw`` (the further fields of
    :class:`PeriodicPackingParams` and the size-distribution parameters).
    """,
    packing=PeriodicPackingParams,
    packing_fields=("n_particles", "seed", "distribution", "solid_fraction"),
    packing_kw_unless="positions",
)


def from_file(v) -> dict:
    """The keyword arguments of :func:`periodic` from a scene file's values ``v``
    (``workflows.scenefile.FileValues``): the strain rate of ``protocol.strain_rate`` or of its
    components (symmetric), the packing parameters (``v.packing_kw``)."""
    sc, pk, pr = v.section("scene"), v.section("packing"), v.section("protocol")
    dist, dist_kw = v.size_distribution(_PK["distribution"])
    n = sc.get("n_particles", _PK["n_particles"])
    phi = pk.get("solid_fraction", _PK["solid_fraction"])
    isf = pk.get("insertion_solid_fraction", _PK["insertion_solid_fraction"])
    if isf >= phi:
        raise v.fail(
            "packing.insertion_solid_fraction", isf, f"must be below packing.solid_fraction ({phi})"
        )
    v.trial_radii(n, dist, dist_kw, pk.get("seed", _PK["seed"]))
    comps = [k for k in pr if k.startswith("strain_rate_")]
    if "strain_rate" in pr and comps:
        raise v.fail(
            f"protocol.{comps[0]}",
            pr[comps[0]],
            "give protocol.strain_rate (3x3) or per-component keys, not both",
        )
    if "strain_rate" in pr:
        L = np.asarray(pr["strain_rate"], dtype=float)
    else:
        L = np.zeros((3, 3))
        ax = {"x": 0, "y": 1, "z": 2}
        for k in comps:
            i, j = (ax[c] for c in k[-2:])
            L[i, j] = L[j, i] = pr[k]  # a strain rate component: symmetric, no spin
    strain = pr.get("strain", _D["strain"])
    if strain > 0 and not np.any(L):
        raise v.fail(
            "protocol.strain_rate",
            L.tolist(),
            f"is zero, so protocol.strain = {strain!r} is never "
            "reached; give a nonzero strain rate (or strain = 0 for a relaxation)",
        )
    v.packing_kw = {
        k: pk[k] for k in ("insertion_solid_fraction", "strain_per_step", "relax_steps") if k in pk
    }
    v.packing_kw.update(dist_kw)
    nu = v.given(PeriodicParams, "numerics")
    return {
        "n_particles": n,
        "distribution": dist,
        "solid_fraction": phi,
        "strain_rate": L,
        "strain": strain,
        **{k: nu[k] for k in ("safety", "mass_scaling", "n_output") if k in nu},
        **({"seed": pk["seed"]} if "seed" in pk else {}),
    }


def strain(ds):
    """Strain of the dominant component, ``max|D| t`` (the scene stops when it reaches ``strain``),
    signed like that component; and the log strains ``ln(H_ii / H_ii(0))`` per axis.

    Parameters
    ----------
    ds : xarray.Dataset
        A periodic dataset.

    Returns
    -------
    eps : numpy.ndarray
        Shape ``(time,)`` [1].
    log : numpy.ndarray
        Shape ``(time, 3)`` [1].
    """
    D = ds["strain_rate"].values
    k = np.unravel_index(np.argmax(np.abs(D)), D.shape)
    t = ds["time"].values - ds["time"].values[0]
    H = ds["cell"].values
    log = np.log(np.einsum("tii->ti", H) / np.diag(H[0]))
    return D[k] * t + 0.0, log


def table(ds):
    """Columns (name, values): time, strain, the six stress components, pressure, solid fraction,
    coordination."""
    eps, _ = strain(ds)
    cols = [("time [s]", ds["time"].values), ("strain", eps)]
    for a, b in (("x", "x"), ("y", "y"), ("z", "z"), ("x", "y"), ("x", "z"), ("y", "z")):
        cols.append((f"sigma_{a}{b} [Pa]", ds["stress"].sel(i=a, j=b).values))
    cols += [
        ("pressure [Pa]", ds["pressure"].values),
        ("solid fraction", ds["relative_density"].values),
        ("coordination number", ds["coordination_number"].values),
    ]
    return cols
