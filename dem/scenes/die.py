"""Die compaction at room temperature: a linear pressure ramp on the top punch (SPEC 5)."""

from __future__ import annotations

import math
import time as _time
from dataclasses import dataclass

import numpy as np
import xarray as xr

from .. import kernels as K
from ..layout import SV_V_MAX
from ..material import Material, get_material
from ..particle_output import ParticleOutput
from ..recording import Recorder
from ..simulation import ContactModel, Simulation
from ..time_scaling import inertia_number
from . import common_params as P
from ._common import progress_bar, provenance
from ._params import check, keyword_function, param
from .die_packing import (
    DiePacking,
    _die_state,
    _die_walls,
    generate_die_packing,
    packing_from_file,
)


@dataclass(frozen=True)
class DieParams:
    """Die compaction at room temperature: the top punch follows a linear pressure ramp."""

    pressure: float = P.pressure()
    loading_time: float = P.loading_time()
    inertia_target: float = P.inertia_target()
    expected_strain: float = param(
        0.15, "expected axial strain (sets the time scaling)", units="1", section="numerics", lo=0.0
    )
    mass_scaling: float = P.mass_scaling()
    safety: float = P.safety(0.2)
    n_output: int = P.n_output(100)
    servo_band: float = P.servo_band()

    def __post_init__(self):
        check(self)


def run(
    params: DieParams,
    material: Material | None = None,
    contact: ContactModel | None = None,
    *,
    packing: DiePacking | None = None,
    progress: bool = False,
    packing_kw: dict | None = None,
    particle_output: ParticleOutput | None = None,
) -> xr.Dataset:
    """Die compaction at room temperature: the top punch follows a linear pressure ramp
    ``0 -> pressure`` (from the packing's settle pressure), the bottom punch is fixed.

    Quasi-static acceleration (SPEC 4): the physical ramp ``loading_time`` is run in
    ``loading_time / time_scaling`` of simulated time, the time scaling chosen so that the inertia
    number ``I = eps_dot d sqrt(rho s_m / p)`` at the final pressure equals ``inertia_target`` for
    a total axial strain ``expected_strain``; the punch speed is additionally capped at
    ``3 I_target / d sqrt(p_target / (rho s_m))`` times the height. The Kelvin-Voigt law is rate
    independent but for its damping, so the time scaling changes only the inertial error, which is
    reported (``inertia_number``, ``kinetic_energy`` / ``elastic_energy``).

    Parameters
    ----------
    params : DieParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    contact : dem.simulation.ContactModel, optional
        Default: Hertz with the material's friction and damping.
    packing : DiePacking, optional
        The loose packing; default: generated with ``packing_kw``.
    progress : bool
        Show a progress bar.
    packing_kw : dict, optional
        Keyword arguments of :func:`dem.scenes.generate_die_packing`.
    particle_output : dem.particle_output.ParticleOutput, optional
        Frames at process time (``physical_time``).

    Returns
    -------
    xarray.Dataset
        Over simulated ``time`` [s] (coordinate ``physical_time`` [s]): target ``pressure``, punch
        and wall stresses [Pa], Love-Weber ``stress`` [Pa], ``relative_density`` [1], energies [J],
        ``coordination_number``, ``inertia_number``, ``height`` [m], ``max_overlap``, ``dt`` [s].
    """
    p = params
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    if packing is None:
        packing = generate_die_packing(material=material, progress=progress, **(packing_kw or {}))
    R = packing.die_radius
    h0 = packing.height
    sim = Simulation(
        packing.positions,
        packing.radii,
        material,
        contact,
        H=np.diag([2 * R, 2 * R, h0 * 1.001 + 2 * packing.radii.max()]),
        periodic=[False] * 3,
        walls=_die_walls(R, h0),
        mass_scaling=p.mass_scaling,
        safety=p.safety,
        overlap_limit=0.05,
    )
    d_mean = float(2 * np.mean(packing.radii))
    rho_s = material.density * p.mass_scaling
    rate_final = p.inertia_target / d_mean * math.sqrt(p.pressure / rho_s)
    t_sim = p.expected_strain / rate_final
    time_scaling = p.loading_time / t_sim
    p_start = _settle_and_start_ramp(p, sim, R, h0, t_sim, rate_final)
    n_steps_est = int(t_sim / sim.dt)
    rec = _recorder()
    wall0 = _time.perf_counter()
    _ramp(p, sim, rec, material, packing, contact, t_sim, time_scaling, progress, particle_output)
    wall_time = _time.perf_counter() - wall0
    attrs = provenance(
        "die",
        material,
        contact,
        pressure=p.pressure,
        loading_time=p.loading_time,
        time_scaling=time_scaling,
        mass_scaling=p.mass_scaling,
        inertia_target=p.inertia_target,
        expected_strain=p.expected_strain,
        safety=p.safety,
        n_particles=len(packing.radii),
        die_diameter=2 * R,
        seed=packing.seed,
        initial_height=h0,
        steps=sim.step,
        estimated_steps=n_steps_est,
        wall_time=wall_time,
        neighbor_rebuilds=sim.rebuilds,
        settle_pressure=p_start,
    )
    ratio = np.asarray(rec["ke"]) / np.maximum(np.asarray(rec["eel"]), 1e-300)
    # quasi-static check: the ramp start (switch from the settle state) is excluded
    sel = np.asarray(rec["target"]) >= 0.2 * p.pressure
    attrs["max_kinetic_to_elastic_ratio"] = (
        float(ratio[sel].max()) if sel.any() else float(ratio.max())
    )
    attrs["max_kinetic_to_elastic_ratio_note"] = (
        "maximum of kinetic/elastic energy over samples with target >= 20 % of the final pressure"
    )
    t = np.asarray(rec["time"])
    return rec.dataset(
        coords={
            "physical_time": (
                "time",
                t * time_scaling,
                {"units": "s", "long_name": "process time"},
            ),
            "i": ["x", "y", "z"],
            "j": ["x", "y", "z"],
        },
        attrs=attrs,
    )


def _settle_and_start_ramp(p, sim, R, h0, t_sim, rate_final) -> float:
    """One step to settle at the packing's pressure under this contact model, then the top punch's
    servo on the ramp from there (at most 1 % of ``pressure``) to ``pressure`` over the simulated
    time ``t_sim`` [s], its speed capped at ``3 rate_final h0``; the clock restarts at 0. Returns
    the ramp's start pressure [Pa]."""
    A = math.pi * R**2
    sim.run(1)
    _, _, p0, _, _ = _die_state(sim, R)
    p_start = max(0.0, min(p0, 0.01 * p.pressure))
    sim.set_servo(
        "top", A, p_start, p.pressure, 0.0, t_sim, 3 * rate_final * h0, p.servo_band * p.pressure
    )
    sim.t = 0.0
    return p_start


def _recorder() -> Recorder:
    """The columns of the dataset over simulated time."""
    rec = Recorder()
    rec.coordinate("time", "time", "s", "simulated (scaled) time")
    rec.variable("target", "pressure", "Pa", "target punch pressure")
    rec.variable(
        "top", "punch_stress_top", "Pa", "axial stress on the top punch (compression positive)"
    )
    rec.variable(
        "bottom",
        "punch_stress_bottom",
        "Pa",
        "axial stress on the bottom punch (compression positive)",
    )
    rec.variable(
        "wall", "wall_stress", "Pa", "radial stress on the die wall (compression positive)"
    )
    rec.variable(
        "stress",
        "stress",
        "Pa",
        "Love-Weber stress (tension positive)",
        dims=("time", "i", "j"),
        shape=(3, 3),
    )
    rec.variable("density", "relative_density", "1", "relative density sum(m)/(rho_theo V)")
    rec.variable("ke", "kinetic_energy", "J", "kinetic energy (scaled masses)")
    rec.variable("eel", "elastic_energy", "J", "elastic energy in contacts")
    rec.variable("z", "coordination_number", "1", "mean particle-particle contacts per particle")
    rec.variable("inertia", "inertia_number", "1", "inertia number |eps_dot| d sqrt(rho s_m / p)")
    rec.variable("height", "height", "m", "distance between the punches")
    rec.variable("dmax", "max_overlap", "1", "largest overlap / r_eff")
    rec.variable("nw", "wall_contacts", "1", "number of particle-wall contacts")
    rec.variable("dt", "dt", "s", "time step")
    rec.derived("stage", "", "process stage", lambda r: np.array(["loading"] * len(r)))
    return rec


def _ramp(p, sim, rec, material, packing, contact, t_sim, time_scaling, progress, particle_output):
    """The pressure ramp over the simulated time ``t_sim`` [s], recorded ``n_output`` times into
    ``rec``; the punch speed capped from the inertia number at the current target pressure."""
    R = packing.die_radius
    h0 = packing.height
    d_mean = float(2 * np.mean(packing.radii))
    rho_s = material.density * p.mass_scaling
    t_out = np.linspace(0.0, t_sim, int(p.n_output) + 1)[1:]
    bar = progress_bar(len(t_out), f"die {contact.elastic} {p.pressure / 1e6:g} MPa", progress)
    h_prev, t_prev = h0, 0.0
    m_solid = float(np.sum(material.density * 4 / 3 * np.pi * packing.radii**3))
    if particle_output is not None:
        particle_output.begin(sim, 0.0)
    for t_next in t_out:
        # records within half a step of their time; the last one at or past the end of the ramp
        while sim.t < t_next - 0.5 * sim.dt or (t_next == t_out[-1] and sim.t < t_next):
            n = max(1, int(math.ceil((t_next - sim.t) / sim.dt - 0.5)))
            sim.run(min(n, 2000))
            # cap the punch speed from the inertia number at the current target pressure
            p_t = max(sim.diag[K.D_SERVO_T], 0.05 * p.pressure)
            sim.servo[SV_V_MAX] = (
                3.0
                * p.inertia_target
                / d_mean
                * math.sqrt(p_t / rho_s)
                * (sim.walls.point[1, 2] - sim.walls.point[0, 2])
            )
        h, V, top, bot, wall = _die_state(sim, R)
        rate = (h - h_prev) / max(sim.t - t_prev, 1e-300) / h
        h_prev, t_prev = h, sim.t
        rec.append(
            time=sim.t,
            target=sim.diag[K.D_SERVO_T],
            top=top,
            bottom=bot,
            wall=wall,
            stress=sim.love_weber(V).copy(),
            density=m_solid / (material.theoretical_density() * V),
            ke=sim.kinetic_energy,
            eel=sim.elastic_energy,
            z=sim.coordination_number(),
            inertia=inertia_number(rate, d_mean, rho_s, max(top, 1.0)),
            height=h,
            dmax=sim.diag[K.D_DMAX],
            nw=sim.n_wall_contacts,
            dt=sim.dt,
        )
        if particle_output is not None:
            particle_output.record(sim, sim.t * time_scaling, len(rec), last=t_next == t_out[-1])
        if bar is not None:
            bar.update(1)
            bar.set_postfix(density=f"{rec['density'][-1]:.4f}", p=f"{top / 1e6:.2f}MPa")
    if bar is not None:
        bar.close()


die = keyword_function(
    run,
    DieParams,
    "die",
    """Die compaction at room temperature: the top punch follows a linear pressure ramp
    (:func:`run` of :class:`DieParams`).
    """,
    leading=("packing", "material", "contact"),
)


def from_file(v) -> dict:
    """The keyword arguments of :func:`die` from a scene file's values ``v``
    (``workflows.scenefile.FileValues``): the packing
    (:func:`dem.scenes.die_packing.packing_from_file`)
    and the parameters given."""
    kw = packing_from_file(v)
    kw.update(v.given(DieParams, "protocol"))
    nu = v.given(DieParams, "numerics")
    kw.update({k: nu.pop(k) for k in ("safety", "mass_scaling", "n_output") if k in nu})
    kw.update(nu)
    return kw


def table(ds):
    """Columns (name, values): time, target pressure, punch and wall stresses, density,
    coordination."""
    return [
        ("time [s]", ds["time"].values),
        ("physical time [s]", ds["physical_time"].values),
        ("target pressure [Pa]", ds["pressure"].values),
        ("top punch stress [Pa]", ds["punch_stress_top"].values),
        ("bottom punch stress [Pa]", ds["punch_stress_bottom"].values),
        ("wall stress [Pa]", ds["wall_stress"].values),
        ("Love-Weber -sigma_zz [Pa]", -ds["stress"].sel(i="z", j="z").values),
        ("relative density", ds["relative_density"].values),
        ("coordination number", ds["coordination_number"].values),
    ]
