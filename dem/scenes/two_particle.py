"""Two equal spheres pressed together (the paper's Section 3 test, SPEC 5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..material import Material, get_material
from ..particle_output import ParticleOutput
from ..recording import variable
from ..simulation import ContactModel, Simulation
from . import common_params as P
from ._common import provenance
from ._params import MAX_RECORDS, check, defaults, keyword_function, param


def fig4_reference(strain, material: Material):
    """Normalised force ``F/(4R^2)`` of two equal spheres against ``u/(2R)`` (paper's Fig. 4).

    Returns a dict: ``LM_eq3_4`` (Eqs. 2-4, what the code uses: ``beta E u/(2R)``), ``LM_eq21``
    (the paper's Eq. 21, ``2 beta E u/(2R)``: a factor 2 above Eqs. 3-4) and ``HM_eq22`` (Eq. 22,
    ``E/(3(1-nu^2)) (u/(2R))^{3/2}``, identical to Eq. 5).
    """
    e = np.asarray(strain, dtype=float)
    E, nu, beta = material.youngs_modulus, material.poisson_ratio, material.stiffness_scaling
    return {
        "LM_eq3_4": beta * E * e,
        "LM_eq21": 2.0 * beta * E * e,
        "HM_eq22": E / (3.0 * (1.0 - nu**2)) * e**1.5,
    }


@dataclass(frozen=True)
class TwoParticleParams:
    """Two equal spheres pressed together: displacement, force or collision control."""

    radius: float = P.radius()
    mode: str = param(
        "displacement",
        "two-particle control",
        section="protocol",
        choices=("displacement", "force", "collision"),
    )
    max_strain: float = param(2e-3, "largest u/2R", units="1", section="protocol", lo=0.0, hi=0.2)
    n_samples: int = param(
        41,
        "points on the curve",
        units="1",
        section="protocol",
        lo=2,
        lo_open=False,
        hi=MAX_RECORDS,
        hi_open=False,
    )
    impact_velocity: float = param(
        0.1, "collision: speed of each sphere", units="m/s", section="protocol", lo=0.0
    )
    safety: float = P.safety(0.01)
    settle_steps: int | None = param(
        None,
        "force mode: steps per load level (default 4000)",
        units="1",
        section="numerics",
        type="int",
        lo=1,
        lo_open=False,
    )

    def __post_init__(self):
        check(self)


_D = defaults(TwoParticleParams)


def run(
    params: TwoParticleParams,
    material: Material | None = None,
    contact: ContactModel | None = None,
    *,
    progress: bool = False,
    particle_output: ParticleOutput | None = None,
) -> xr.Dataset:
    """Run the two-sphere test of ``params``.

    Parameters
    ----------
    params : TwoParticleParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    contact : dem.simulation.ContactModel, optional
        Default: Hertz with the material's friction and damping.
    progress : bool
        Unused (the test is short); accepted like the other scenes.
    particle_output : dem.particle_output.ParticleOutput, optional
        Frames: displacement, the state of every sample (its time the sample number); force, the
        state before the first load and after each load level; collision, every step in contact.

    Returns
    -------
    xarray.Dataset
        displacement / force: ``penetration`` [m], ``normal_force`` [N], ``normalized_penetration``
        [1], ``normalized_force`` [Pa] and the three references of :func:`fig4_reference` over
        ``sample``; collision: ``contact_time`` [s], kinetic energies [J], ``max_penetration`` [m]
        and the force history over ``time`` [s].
    """
    material = material or get_material()
    contact = (contact or ContactModel()).resolved(material)
    R = float(params.radius)
    fig4_reference(np.zeros(1), material)  # validates the material
    attrs = provenance("two_particle", material, contact, mode=params.mode, radius=R)
    if params.mode == "collision":
        return _collision(params, material, contact, R, attrs, particle_output)
    strain = np.linspace(0.0, params.max_strain, int(params.n_samples))
    u = strain * 2 * R
    ref = fig4_reference(strain, material)
    if params.mode == "displacement":
        u_out, F = _displacement_curve(u, R, material, contact, particle_output)
    else:
        u_out, F = _force_curve(u, R, material, contact, params.settle_steps, particle_output)
    return _curve_dataset(u_out, F, R, ref, attrs)


def _collision(params, material, contact, R, attrs, particle_output) -> xr.Dataset:
    """The head-on impact of the two spheres, each at ``impact_velocity``: fly to just before
    contact in one chunk, then step by step through the contact; the contact time, the kinetic
    energies before and after and the force history."""
    box = np.eye(3) * 8 * R
    c = 4 * R
    v0 = float(params.impact_velocity)
    gap = 0.02 * R
    pos = np.array([[c, c, c - R - gap], [c, c, c + R + gap]])
    sim = Simulation(
        pos,
        [R, R],
        material,
        contact,
        H=box,
        periodic=[False] * 3,
        velocities=[[0, 0, v0], [0, 0, -v0]],
        safety=params.safety,
    )
    m = sim.mass
    ke0 = 0.5 * float(np.sum(m * v0**2))
    t_in = t_out = None
    max_pen = 0.0
    times, pens, forces = [], [], []
    # fly until just before contact in one chunk, then step by step
    n_fly = int(gap / (v0 * sim.dt)) - 2
    if particle_output is not None:
        particle_output.begin(sim, sim.t)
    if n_fly > 0:
        sim.run(n_fly)
    limit = 10**6
    for _ in range(limit):
        sim.run(1)
        pen = 2 * R - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))
        if sim.n_contacts and t_in is None:
            t_in = sim.t - sim.dt  # forces of the last step used x_n at t - dt
        if t_in is not None:
            times.append(sim.t - sim.dt)
            pens.append(pen)
            forces.append(float(np.linalg.norm(sim.force[1])))
            max_pen = max(max_pen, pen)
            if particle_output is not None:
                particle_output.record(sim, sim.t, len(times), last=sim.n_contacts == 0)
            if sim.n_contacts == 0:
                t_out = sim.t - sim.dt
                break
    if t_out is None:
        raise RuntimeError("the collision did not end within the step budget")
    sim.run(5)
    v = sim.vel
    ke1 = 0.5 * float(np.sum(m[:, None] * v**2))
    if sim.omega is not None:
        ke1 += 0.5 * float(np.sum(sim.inertia[:, None] * sim.omega**2))
    attrs.update(dt=sim.dt, impact_velocity=v0)
    return xr.Dataset(
        {
            "contact_time": variable((), t_out - t_in, "s", "measured contact duration"),
            "kinetic_energy_before": variable((), ke0, "J", "kinetic energy before impact"),
            "kinetic_energy_after": variable((), ke1, "J", "kinetic energy after separation"),
            "max_penetration": variable((), max_pen, "m", "largest penetration u"),
            "penetration": variable(("time",), pens, "m", "penetration u = 2R - d"),
            "normal_force": variable(("time",), forces, "N", "contact force"),
        },
        coords={
            "time": (
                "time",
                np.asarray(times) - t_in,
                {"units": "s", "long_name": "time since contact"},
            )
        },
        attrs=attrs,
    )


def _displacement_curve(u, R, material, contact, particle_output):
    """Displacement control: for each penetration ``u`` [m] a fresh pair at rest at that overlap
    and one force evaluation. Returns the penetrations and the normal forces [N]."""
    box = np.eye(3) * 8 * R
    c = 4 * R
    F = np.zeros_like(u)
    for k, uk in enumerate(u):
        pos = np.array([[c, c, c - R + uk / 2], [c, c, c + R - uk / 2]])
        sim = Simulation(
            pos, [R, R], material, contact, H=box, periodic=[False] * 3, overlap_limit=None
        )
        sim.run(1)  # one force evaluation at rest
        if particle_output is not None:
            if k == 0:
                particle_output.begin(sim, 0.0)
            particle_output.record(sim, float(k + 1), k + 1, last=k == len(u) - 1)
        F[k] = sim.force[1, 2] if sim.n_contacts else 0.0
        F[k] = abs(F[k])
    return u, F


def _force_curve(u, R, material, contact, settle_steps, particle_output):
    """Force control: the force of the displacement curve at each ``u`` (Hertz: ``4/3 E* sqrt(R/2)
    u^1.5``; linear: ``4 beta E R/2 u``) applied as external load, the pair relaxed under damping
    for ``settle_steps`` (default 4000) steps. Returns the penetrations [m] and the forces [N]."""
    box = np.eye(3) * 8 * R
    c = 4 * R
    u_out = np.zeros_like(u)
    Fe = np.zeros_like(u)
    if contact.elastic == "hertz":
        F_target = 4.0 / 3.0 * material.E_star * math.sqrt(R / 2) * u**1.5
    else:
        F_target = 4 * material.stiffness_scaling * material.youngs_modulus * (R / 2) * u
    pos = np.array([[c, c, c - R], [c, c, c + R]])
    sim = Simulation(pos, [R, R], material, contact, H=box, periodic=[False] * 3, safety=0.1)
    if particle_output is not None:
        particle_output.begin(sim, 0.0)
    for k in range(len(u)):
        sim.ext_force[0, 2] = F_target[k]
        sim.ext_force[1, 2] = -F_target[k]
        n_settle = settle_steps or 4000
        sim.run(n_settle)
        u_out[k] = 2 * R - float(np.linalg.norm(sim.pos[1] - sim.pos[0]))
        Fe[k] = F_target[k]
        if particle_output is not None:
            particle_output.record(sim, float(k + 1), k + 1, last=k == len(u) - 1)
    return u_out, Fe


def _curve_dataset(u_out, F, R, ref, attrs) -> xr.Dataset:
    """The force-penetration curve over ``sample`` with the references of
    :func:`fig4_reference`."""
    ds = xr.Dataset(
        {
            "penetration": variable(("sample",), u_out, "m", "penetration u = 2R - d"),
            "normal_force": variable(("sample",), F, "N", "contact normal force"),
            "normalized_penetration": variable(("sample",), u_out / (2 * R), "1", "u / 2R"),
            "normalized_force": variable(("sample",), F / (4 * R**2), "Pa", "F / 4R^2"),
            "reference_LM_eq3_4": variable(
                ("sample",), ref["LM_eq3_4"], "Pa", "F/4R^2 from Eqs. 2-4 (used)"
            ),
            "reference_LM_eq21": variable(
                ("sample",),
                ref["LM_eq21"],
                "Pa",
                "F/4R^2 from the paper's Eq. 21 (factor 2 above Eqs. 3-4)",
            ),
            "reference_HM_eq22": variable(
                ("sample",), ref["HM_eq22"], "Pa", "F/4R^2 from Eq. 22 (= Eq. 5)"
            ),
        },
        coords={"sample": np.arange(len(u_out))},
        attrs=attrs,
    )
    ds.attrs["eq21_note"] = (
        "Eq. 21 of the paper gives F/4R^2 = 2 beta E u/2R, a factor 2 above Eqs. 3-4 "
        "(F/4R^2 = beta E u/2R for equal spheres); the code uses Eqs. 3-4."
    )
    return ds


two_particle = keyword_function(
    run,
    TwoParticleParams,
    "two_particle",
    """Two equal spheres of radius ``radius`` pressed together (the paper's Section 3 test).

    mode ``displacement``: quasi-static steps of the penetration ``u`` up to ``max_strain`` (u/2R),
    the contact force evaluated with both spheres at rest; mode ``force``: the force ``F(u)`` of
    the displacement curve applied as external load, the pair relaxed to equilibrium under
    damping, and the resulting penetration recorded; mode ``collision``: head-on impact at
    relative velocity ``2 impact_velocity``; records the contact duration and the kinetic energy
    before and after (:func:`run` of :class:`TwoParticleParams`).
    """,
)


def from_file(v) -> dict:
    """The keyword arguments of :func:`two_particle` from a scene file's values ``v``
    (``workflows.scenefile.FileValues``), with the cross-key rules of the modes."""
    kw = v.given(TwoParticleParams)
    pr, nu = v.section("protocol"), v.section("numerics")
    mode = pr.get("mode", _D["mode"])
    if mode != "collision" and "impact_velocity" in pr:
        raise v.fail(
            "protocol.impact_velocity",
            pr["impact_velocity"],
            f"is only used with protocol.mode = 'collision' (mode is {mode!r})",
        )
    if mode == "collision":
        for k in ("max_strain", "n_samples"):
            if k in pr:
                raise v.fail(f"protocol.{k}", pr[k], "is not used with protocol.mode = 'collision'")
    if mode != "force" and "settle_steps" in nu:
        raise v.fail(
            "numerics.settle_steps", nu["settle_steps"], "is only used with protocol.mode = 'force'"
        )
    op = v.section("output")
    if "table" in op and op["table"] and mode == "collision":
        raise v.fail(
            "output.table", True, "a collision has no force-penetration table; set it false"
        )
    return kw


def table(ds):
    """Columns (name, values) of the Fig. 4 curves, forces in Pa; ``None`` for a collision."""
    if "normalized_force" not in ds:
        return None
    return [
        ("u/2R", ds["normalized_penetration"].values),
        ("F/4R^2 simulated [Pa]", ds["normalized_force"].values),
        ("F/4R^2 LM Eqs 3-4 [Pa]", ds["reference_LM_eq3_4"].values),
        ("F/4R^2 LM Eq 21 [Pa]", ds["reference_LM_eq21"].values),
        ("F/4R^2 HM Eq 22 [Pa]", ds["reference_HM_eq22"].values),
    ]
