"""Two equal spheres sintering at a constant temperature, free or under load (SPEC 5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..material import T_ROOM, T_SINTER, Material, get_material
from ..particle_output import ParticleOutput
from ..recording import Recorder
from ..simulation import ContactModel, Simulation, SimulationError
from ..time_scaling import TimeScalingController, factor_for_rate
from . import common_params as P
from ._common import provenance
from ._params import check, defaults, keyword_function, param


@dataclass(frozen=True)
class TwoParticleSinteringParams:
    """Two equal spheres sintering at a constant temperature, free or pressed by a constant
    force."""

    radius: float = P.radius()
    temperature: float = param(
        T_SINTER,
        "constant sintering temperature, in [0.5 T_m, T_m)",
        units="K",
        section="protocol",
        lo=0.0,
        key_doc="constant sintering temperature [K] (temperature_C: degC), in [0.5 T_m, T_m)",
    )
    load: float = param(
        0.0,
        "constant force pressing the spheres together",
        units="N",
        section="protocol",
        lo=0.0,
        lo_open=False,
    )
    duration: float = param(
        1800.0, "physical sintering time", units="s", section="protocol", lo=0.0
    )
    initial_overlap: float = param(
        1e-3,
        "initial overlap delta_0 / R (the neck starts from it)",
        units="1",
        section="protocol",
        lo=0.0,
        hi=0.1,
    )
    inertia_target: float = P.inertia_target()
    mass_scaling: float = P.mass_scaling()
    chunk_steps: int = P.chunk_steps()
    n_output: int = P.n_output(100, "number of output records (log-spaced in time)")
    sintering_law: str = P.sintering_law()
    neck_cap: str = P.neck_cap()
    max_steps: int = param(
        5_000_000,
        "give up after this many time steps",
        units="1",
        section="numerics",
        lo=1,
        lo_open=False,
    )

    def __post_init__(self):
        check(self)


_D = defaults(TwoParticleSinteringParams)


def run(
    params: TwoParticleSinteringParams,
    material: Material | None = None,
    contact: ContactModel | None = None,
    *,
    progress: bool = False,
    particle_output: ParticleOutput | None = None,
) -> xr.Dataset:
    """Two equal spheres sintering at ``params.temperature`` (>= 0.5 T_m of the material).

    The spheres start touching with overlap ``initial_overlap * R`` (the neck starts from it) and
    sinter from the first step. Time scaling is adaptive: after every ``chunk_steps`` steps the
    factor is set so that the inertia number ``I = eps_dot d sqrt(rho s_m / p)`` (``eps_dot``
    the approach rate over 2R, ``p = N / (2R)^2``) equals ``inertia_target``, changing by at most a
    factor 2 per chunk; the Maxwell contact is invariant under this rescaling in the inertia-free
    limit (SPEC 4).

    Parameters
    ----------
    params : TwoParticleSinteringParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    contact : dem.simulation.ContactModel, optional
        The elastic law before sintering; default Hertz with the material's friction and damping.
    progress : bool
        Unused (accepted like the other scenes).
    particle_output : dem.particle_output.ParticleOutput, optional
        Frames at physical time.

    Returns
    -------
    xarray.Dataset
        Over physical ``time`` [s]: ``penetration`` [m], ``neck_radius`` [m], ``maxwell_force`` [N],
        ``viscous_overlap`` [m], ``contact_state`` [1], ``time_scaling`` [1], ``kinetic_energy``
        [J].

    Raises
    ------
    ValueError
        ``temperature`` outside [T_switch, T_m) of the material.
    dem.simulation.SimulationError
        ``max_steps`` reached before ``duration``.
    """
    p = params
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    R = float(p.radius)
    if not (material.T_switch <= p.temperature < material.melting_point):
        raise ValueError(
            f"protocol.temperature must lie in [T_switch = {material.T_switch} K, T_m = "
            f"{material.melting_point} K), got {p.temperature!r}"
        )
    sim, scale = _touching_pair(p, material, contact, R)
    Fs0 = (
        math.pi
        * material.surface_energy
        * 4
        * R
        * scale
        * (1 - math.cos(0.5 * material.dihedral_angle))
    )
    rec = _recorder()
    steps, t_phys = _sinter(p, sim, rec, material.density * p.mass_scaling, Fs0, particle_output)
    if t_phys < p.duration * (1 - 1e-9):
        cause = f"two-particle sintering reached max_steps = {p.max_steps} at t = {t_phys:.3e} s"
        raise SimulationError(cause, sim.step, sim.t, sim._save_failure(sim.snapshot(), cause))
    attrs = provenance(
        "two_particle_sintering",
        material,
        contact,
        radius=R,
        temperature=p.temperature,
        load=p.load,
        duration=p.duration,
        initial_overlap=p.initial_overlap,
        inertia_target=p.inertia_target,
        mass_scaling=p.mass_scaling,
        sintering_law=p.sintering_law,
        neck_cap=p.neck_cap,
        steps=steps,
    )
    return rec.dataset(attrs=attrs)


def _touching_pair(p, material, contact, R):
    """The two spheres at ``p.temperature`` (thermally expanded by ``scale``), touching with the
    overlap ``initial_overlap R``, sintering from the first step, pressed by ``p.load``. Returns
    the simulation and ``scale``."""
    scale = 1.0 + material.thermal_expansion * (p.temperature - T_ROOM)
    c = 4 * R * scale
    d0 = 2 * R * scale - p.initial_overlap * R * scale
    pos = np.array([[c, c, c - d0 / 2], [c, c, c + d0 / 2]])
    sim = Simulation(
        pos,
        [R, R],
        material,
        contact,
        H=np.eye(3) * 8 * R * scale,
        periodic=[False] * 3,
        mass_scaling=p.mass_scaling,
        overlap_limit=None,
    )
    sim.enable_sintering(time_scaling=1.0, law=p.sintering_law, cap=p.neck_cap)
    sim.set_temperature(p.temperature)
    sim.ext_force[0, 2] = p.load
    sim.ext_force[1, 2] = -p.load
    return sim, scale


def _recorder() -> Recorder:
    """The columns of the dataset over physical time."""
    rec = Recorder()
    rec.coordinate("t", "time", "s", "physical time")
    rec.variable("delta", "penetration", "m", "overlap delta = 2R(T) - d")
    rec.variable("a", "neck_radius", "m", "grain-boundary (neck) radius a")
    rec.variable("NM", "maxwell_force", "N", "Maxwell branch force N_M")
    rec.variable("dv", "viscous_overlap", "m", "viscous overlap delta_v")
    rec.variable(
        "state",
        "contact_state",
        "1",
        "0 Kelvin-Voigt, 1 sintering, 2 bonded, 3 at the neck cap (cap 'stop')",
    )
    rec.variable("st", "time_scaling", "1", "time scaling factor in use")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    return rec


def _sinter(p, sim, rec, rho_s, Fs0, particle_output):
    """Sinter the pair up to ``p.duration`` (physical time) or ``p.max_steps``, chunk by chunk at
    the adaptive time scaling, recording at ``n_output`` log-spaced times into ``rec``.

    ``rho_s`` is the scaled density [kg/m^3], ``Fs0`` the sintering force [N] that, with the load,
    sets the stress ``p = N / (2R)^2`` of the inertia number. Returns the steps done and the
    physical time reached."""
    R = float(p.radius)
    duration, load, inertia_target = p.duration, p.load, p.inertia_target
    t_phys = 0.0
    # the factor at which the physical approach rate has the target inertia number, 0.5x..2x per
    # chunk
    scaling = TimeScalingController(1.0, inertia_target, p.chunk_steps)
    t_rec = np.geomspace(duration * 1e-4, duration, int(p.n_output))
    k_rec = 0

    def delta_now():
        return 2 * sim.radius[0] - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))

    sim.time_scaling = scaling.factor
    steps = 0
    if particle_output is not None:
        particle_output.begin(sim, 0.0)
    while t_phys < duration and steps < p.max_steps:
        # land exactly on the next record: this chunk uses a slightly smaller factor s_c
        t_next = t_rec[k_rec] if k_rec < len(t_rec) else duration
        n, s_c = scaling.plan(t_next - t_phys, sim.dt)
        sim.time_scaling = s_c
        d_before = delta_now()
        t_sim_a = sim.t
        sim.run(n)
        steps += n
        dt_used = (sim.t - t_sim_a) / n
        t_phys += s_c * (sim.t - t_sim_a)
        d_after = delta_now()
        if k_rec < len(t_rec) and t_phys >= t_rec[k_rec] * (1 - 1e-9):
            if abs(t_phys - t_rec[k_rec]) < 1e-9 * t_rec[k_rec]:
                t_phys = t_rec[k_rec]
            st, NM, dv, a = sim.contact_state()
            rec.append(
                t=t_phys,
                delta=d_after,
                a=float(a[0]) if len(a) else 0.0,
                NM=float(NM[0]) if len(NM) else 0.0,
                dv=float(dv[0]) if len(dv) else 0.0,
                state=float(st[0]) if len(st) else 0.0,
                st=scaling.factor,
                ke=sim.kinetic_energy,
            )
            k_rec += 1
            if particle_output is not None:
                particle_output.record(sim, t_phys, k_rec, last=k_rec == len(t_rec))
        # adaptive time scaling from the inertia number of the last chunk (its physical approach
        # rate; a shortened landing chunk does not pull the factor down)
        rate_sim = abs(d_after - d_before) / (dt_used * n) / (2 * R)
        p_contact = max(load + Fs0, 1e-30) / (2 * R) ** 2
        t_in = 2 * R * math.sqrt(rho_s / p_contact)
        scaling.update(
            factor_for_rate(rate_sim / s_c, t_in, inertia_target) if rate_sim > 0 else None
        )
    return steps, t_phys


two_particle_sintering = keyword_function(
    run,
    TwoParticleSinteringParams,
    "two_particle_sintering",
    """Two equal spheres sintering at a constant ``temperature`` [K] (>= 0.5 T_m), free
    (``load = 0``) or pressed together by a constant force ``load`` [N] (SPEC 5; :func:`run` of
    :class:`TwoParticleSinteringParams`).
    """,
)


def from_file(v) -> dict:
    """The keyword arguments of :func:`two_particle_sintering` from a scene file's values ``v``
    (``workflows.scenefile.FileValues``): radius, temperature and the sintering law always."""
    T = v.section("protocol").get("temperature", _D["temperature"])
    v.check_sintering_temperature("protocol.temperature", T)
    given = v.given(TwoParticleSinteringParams)
    kw = {
        "radius": given.pop("radius", _D["radius"]),
        "temperature": given.pop("temperature", T),
        "sintering_law": given.pop("sintering_law", _D["sintering_law"]),
        "neck_cap": given.pop("neck_cap", _D["neck_cap"]),
    }
    kw.update(given)
    return kw


def table(ds):
    """Columns (name, values): time, approach, neck radius, Maxwell force, viscous overlap, time
    scaling."""
    return [
        ("time [s]", ds["time"].values),
        ("approach delta [m]", ds["penetration"].values),
        ("neck radius [m]", ds["neck_radius"].values),
        ("Maxwell force [N]", ds["maxwell_force"].values),
        ("viscous overlap [m]", ds["viscous_overlap"].values),
        ("time scaling", ds["time_scaling"].values),
    ]
