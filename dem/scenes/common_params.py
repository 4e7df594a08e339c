"""Parameters that several scenes share: one declaration (type, unit, range, doc) per scene-file
key.

A scene whose parameter has the meaning of one of these uses it (with its own default, and a doc
of its own where it says more), so that the key has one type and range in every scene file; the
scene-file schema refuses two declarations of one key with different ranges.
"""

from __future__ import annotations

from ..schedule import DEFAULT_PRESSURE, DEFAULT_RAMP_TIME
from ..sintering import CAPS, DEFAULT_CAP, DEFAULT_LAW, LAWS
from ._params import MAX_PARTICLES, MAX_RECORDS, param

DISTRIBUTION_NAMES = ("normal", "monodisperse", "uniform", "histogram")  # dem.packing.sample_radii


def radius(default=10e-6):
    """``scene.radius``: the radius of the spheres of a two-sphere scene [m]."""
    return param(default, "sphere radius", units="m", section="scene", lo=0.0)


def n_particles(default):
    """``scene.n_particles``: the number of particles [1], at most :data:`MAX_PARTICLES`."""
    return param(
        default,
        f"number of particles (at most {MAX_PARTICLES:,}: ~3 kB each)",
        units="1",
        section="scene",
        lo=2,
        lo_open=False,
        hi=MAX_PARTICLES,
        hi_open=False,
    )


def seed(default=0):
    """``packing.seed``: the random seed of a packing."""
    return param(default, "random seed", units="1", section="packing", lo=0, lo_open=False)


def distribution(default):
    """``packing.distribution``: the particle size distribution."""
    return param(default, "size distribution", section="packing", choices=DISTRIBUTION_NAMES)


def insertion_solid_fraction(default):
    """``packing.insertion_solid_fraction``: the solid fraction of the random insertion [1]."""
    return param(
        default,
        "solid fraction of the random insertion",
        units="1",
        section="packing",
        lo=0.01,
        hi=0.45,
    )


def pressure(default=DEFAULT_PRESSURE, doc="final punch pressure"):
    """``protocol.pressure``: a punch pressure [Pa] in (0, 1 GPa]."""
    return param(default, doc, units="Pa", section="protocol", lo=0.0, hi=1e9, hi_open=False)


def loading_time(default=DEFAULT_RAMP_TIME):
    """``protocol.loading_time``: the physical duration of the linear pressure ramp [s]."""
    return param(
        default,
        "duration of the linear pressure ramp (physical)",
        units="s",
        section="protocol",
        lo=0.0,
    )


def safety(default):
    """``numerics.safety``: the time step over the critical step of the stiffest contact [1]."""
    return param(
        default,
        "step / critical step of the stiffest contact",
        units="1",
        section="numerics",
        lo=0.0,
        hi=1.0,
        key_doc="step / critical step of the stiffest contact (the adaptive step also "
        "stays below 0.8 of the damped limit of the whole assembly)",
    )


def generation_safety(default=0.2):
    """The step safety of a packing generation (not a scene-file key)."""
    return param(default, "step / critical step during generation", units="1", lo=0.0, hi=1.0)


def mass_scaling(default=1.0):
    """``numerics.mass_scaling``: the mass scaling factor s_m [1] (SPEC 4)."""
    return param(default, "mass scaling factor s_m", units="1", section="numerics", lo=0.0)


def inertia_target(default=1e-3):
    """``numerics.inertia_target``: the inertia number the time scaling aims at [1] (SPEC 4)."""
    return param(
        default,
        "target inertia number (sets the time scaling)",
        units="1",
        section="numerics",
        lo=0.0,
    )


def n_output(default, doc="number of output records"):
    """``numerics.n_output``: the number of output records [1], at most :data:`MAX_RECORDS`."""
    return param(
        default,
        doc,
        units="1",
        section="numerics",
        lo=1,
        lo_open=False,
        hi=MAX_RECORDS,
        hi_open=False,
    )


def servo_band(default=0.02):
    """``numerics.servo_band``: the punch servo band over the pressure [1]."""
    return param(default, "punch servo band / pressure", units="1", section="numerics", lo=0.0)


def chunk_steps(default=200):
    """``numerics.chunk_steps``: the steps between updates of the adaptive time scaling [1]."""
    return param(
        default,
        "steps between updates of the adaptive time scaling",
        units="1",
        section="numerics",
        lo=1,
        lo_open=False,
    )


SINTERING_LAW_DOC = (
    "sintering law (SPEC 3.3): paper (default; Eqs. 17-20 as printed: r_eff, a^2 = 2 r_eff delta), "
    "paper_half (Eq. 18 read as a_0 = sqrt(r_eff delta_0 / 2)), kratos (the authors' code: "
    "a = 1.43 sqrt(R*^2 - (b/2)^2)), coble_min (R* = min(r_i, r_j), a^2 = 2 R* delta)"
)
NECK_CAP_DOC = (
    "at the neck cap a_max: creep (default: neck frozen, the dashpot goes on), stop (elastic bond "
    "with "
    "offset, no more approach), none (the neck keeps its law)"
)


def sintering_law(default=DEFAULT_LAW):
    """``contact.sintering_law``: the named sintering law of :mod:`dem.sintering` (SPEC 3.3)."""
    return param(
        default,
        "sintering law (SPEC 3.3, dem.sintering)",
        section="contact",
        choices=tuple(LAWS),
        key_doc=SINTERING_LAW_DOC,
    )


def neck_cap(default=DEFAULT_CAP):
    """``contact.neck_cap``: the behaviour at the neck cap a_max (:mod:`dem.sintering`)."""
    return param(
        default,
        "behaviour at the neck cap a_max (dem.sintering)",
        section="contact",
        choices=tuple(CAPS),
        key_doc=NECK_CAP_DOC,
    )
