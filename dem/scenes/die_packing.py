"""The loose packing in the die shared by the die and hot-pressing scenes (SPEC 5)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ..material import Material, get_material
from ..packing import height_for_fraction, random_loose_cylinder, sample_radii
from ..recording import variable
from ..simulation import SETTLE_FORCE_RATIO, ContactModel, Simulation, SimulationError, Walls
from . import common_params as P
from ._common import progress_bar
from ._params import SizeDistribution, check, defaults, keyword_function, param


@dataclass
class DiePacking:
    """A loose packing in the die (bottom punch at z = 0).

    Parameters
    ----------
    positions : numpy.ndarray
        Particle centres, shape ``(n, 3)`` [m]; the die axis at ``(R, R)``.
    radii : numpy.ndarray
        Particle radii, shape ``(n,)`` [m].
    die_radius : float
        Inner radius of the die [m].
    height : float
        Distance between the punches [m].
    seed : int
        The random seed it was generated with.
    """

    positions: np.ndarray
    radii: np.ndarray
    die_radius: float
    height: float
    seed: int

    def to_dataset(self) -> xr.Dataset:
        """The packing as a dataset (``position``, ``radius``; attrs ``die_radius``, ``height``,
        ``seed``)."""
        return xr.Dataset(
            {
                "position": variable(("particle", "xyz"), self.positions, "m", "particle centre"),
                "radius": variable(("particle",), self.radii, "m", "particle radius"),
            },
            attrs={
                "die_radius": self.die_radius,
                "height": self.height,
                "seed": self.seed,
                "kind": "die_packing",
            },
        )

    @classmethod
    def from_dataset(cls, ds) -> "DiePacking":
        """The packing of a dataset written by :meth:`to_dataset`."""
        return cls(
            ds["position"].values,
            ds["radius"].values,
            float(ds.attrs["die_radius"]),
            float(ds.attrs["height"]),
            int(ds.attrs["seed"]),
        )


def _die_walls(R, height):
    return Walls.build(
        [
            {"name": "bottom", "kind": "plane", "point": [R, R, 0.0], "normal": [0, 0, 1]},
            {"name": "top", "kind": "plane", "point": [R, R, height], "normal": [0, 0, -1]},
            {
                "name": "die",
                "kind": "cylinder",
                "point": [R, R, 0.0],
                "normal": [0, 0, 1],
                "radius": R,
            },
        ]
    )


def _die_state(sim, R):
    W = sim.walls
    h = W.point[1, 2] - W.point[0, 2]
    A = math.pi * R**2
    V = A * h
    top = -(sim.wforce[1, :3] @ W.normal[1]) / A
    bot = -(sim.wforce[0, :3] @ W.normal[0]) / A
    wall = sim.wforce[2, 3] / (2 * math.pi * R * h)
    return h, V, top, bot, wall


@dataclass(frozen=True)
class DiePackingParams(SizeDistribution):
    """The loose packing in the die: random insertion, then densification by the top punch."""

    n_particles: int = P.n_particles(1751)
    die_diameter: float = param(200e-6, "die diameter", units="m", section="scene", lo=0.0)
    seed: int = P.seed()
    distribution: str = P.distribution("normal")
    insertion_solid_fraction: float = P.insertion_solid_fraction(0.35)
    settle_pressure: float = param(
        0.1e6, "punch pressure of the loose packing", units="Pa", section="packing", lo=0.0
    )
    switch_fraction: float = param(
        0.5,
        "solid fraction where generation switches to pressure control",
        units="1",
        section="packing",
        lo=0.0,
        hi=0.74,
    )
    friction: float | None = param(
        None,
        "friction during generation (default: the material's)",
        units="1",
        section="packing",
        type="float",
        lo=0.0,
        lo_open=False,
    )
    safety: float = P.generation_safety()

    def __post_init__(self):
        check(self)


_D = defaults(DiePackingParams)


def run(
    params: DiePackingParams,
    material: Material | None = None,
    *,
    progress: bool = False,
    debug: bool = False,
) -> DiePacking:
    """Random loose insertion in the die (solid fraction ``insertion_solid_fraction``), then dynamic
    densification by the top punch (contracting boundary): constant speed up to ``switch_fraction``,
    then pressure control at a small ``settle_pressure`` until the assembly is at rest: the loose
    packing before loading (SPEC 5). Generation uses the Hertz law and the material's friction (or
    ``friction``), so LM and HM runs start from the same packing. No gravity.

    Parameters
    ----------
    params : DiePackingParams
    material : dem.material.Material, optional
        Default: the NiAl preset.
    progress : bool
        Show a progress bar.
    debug : bool
        Print the settle diagnostics (solid fraction, punch pressures, energies) every 500 steps of
        the pressure-controlled phase.

    Returns
    -------
    DiePacking

    Raises
    ------
    ValueError
        A particle larger than a quarter of the die radius.
    dem.simulation.SimulationError
        The packing did not settle at ``settle_pressure``.
    """
    p = params
    n_particles, die_diameter, seed, distribution = (
        p.n_particles,
        p.die_diameter,
        p.seed,
        p.distribution,
    )
    insertion_solid_fraction, settle_pressure, switch_fraction = (
        p.insertion_solid_fraction,
        p.settle_pressure,
        p.switch_fraction,
    )
    friction, safety, dist_kw = p.friction, p.safety, p.size_kw()
    material = material or get_material()
    R = 0.5 * float(die_diameter)
    rng = np.random.default_rng(seed)
    radii = sample_radii(n_particles, rng, distribution, **dist_kw)
    if radii.max() > 0.25 * R:
        raise ValueError(
            f"largest particle radius {radii.max():.3e} m is too large for the die radius {R:.3e} m"
        )
    area = math.pi * R**2
    h0 = height_for_fraction(radii, area, insertion_solid_fraction)
    pos, radii = random_loose_cylinder(radii, R, h0, rng)
    contact = ContactModel("hertz", friction=friction)
    sim = Simulation(
        pos,
        radii,
        material,
        contact,
        H=np.diag([2 * R, 2 * R, h0]),
        periodic=[False] * 3,
        walls=_die_walls(R, h0),
        safety=safety,
    )
    # Phase 1: the top punch contracts at constant speed v_gen (40 % of the fill height in about
    # 30000 steps) until the solid fraction reaches ``switch_fraction``; collisions are damped by
    # the contact dashpots only (no artificial damping).
    v_gen = 0.4 * h0 / (30000 * sim.dt)
    sim.walls.velocity[1] = [0.0, 0.0, -v_gen]
    bar = progress_bar(None, "die packing", progress)
    settled = 0
    phase = 1
    for it in range(600):
        tops, bots = [], []
        for _ in range(10):  # punch pressures averaged over the chunk (contacts are intermittent)
            sim.run(50)
            h, V, top, bot, wall = _die_state(sim, R)
            tops.append(top)
            bots.append(bot)
        top, bot = float(np.mean(tops)), float(np.mean(bots))
        phi = sim.solid_volume() / V
        if bar is not None:
            bar.update(1)
            bar.set_postfix(solid_fraction=f"{phi:.3f}", p_top=f"{top:.2e}", p_bottom=f"{bot:.2e}")
        if phase == 1:
            if phi >= switch_fraction:
                # Phase 2: pressure control at the settle pressure until the packing is at rest
                phase = 2
                sim.set_servo(
                    "top",
                    area,
                    settle_pressure,
                    settle_pressure,
                    0.0,
                    0.0,
                    0.3 * v_gen,
                    0.5 * settle_pressure,
                )
            continue
        # at rest: the unbalanced-force ratio, which rattlers (no contacts, free to move) do not
        # enter
        ufr = sim.unbalanced_force_ratio()
        quiet = ufr < SETTLE_FORCE_RATIO
        if debug:
            print(
                f"packing step {sim.step}: solid fraction {phi:.4f}, p_top {top:.3e} Pa, p_bottom "
                f"{bot:.3e} Pa, "
                f"KE {sim.kinetic_energy:.3e} J, E_el {sim.elastic_energy:.3e} J, force ratio "
                f"{ufr:.3e}"
            )
        if (
            abs(top - settle_pressure) < 0.3 * settle_pressure
            and abs(bot - settle_pressure) < 0.3 * settle_pressure
            and quiet
        ):
            settled += 1
            if settled >= 2:
                break
        else:
            settled = 0
    if bar is not None:
        bar.close()
    if settled < 2:
        cause = "die packing did not settle at packing.settle_pressure within 300000 steps"
        raise SimulationError(cause, sim.step, sim.t, sim._save_failure(sim.snapshot(), cause))
    h = sim.walls.point[1, 2] - sim.walls.point[0, 2]
    return DiePacking(sim.pos.copy(), sim.radius.copy(), R, float(h), int(seed))


generate_die_packing = keyword_function(
    run,
    DiePackingParams,
    "generate_die_packing",
    """The loose packing in the die: random insertion, then densification by the top punch
    (:func:`run` of :class:`DiePackingParams`).
    """,
    leading=("n_particles", "die_diameter"),
)


def packing_from_file(v) -> dict:
    """The die packing of a scene file's values ``v`` (``workflows.scenefile.FileValues``): read
    from
    ``packing.file`` (returned as ``{"packing": DiePacking}``) or the generation parameters checked
    and set as ``v.packing_kw`` (``{}`` returned); ``output.packing`` sets ``v.save_packing``."""
    sc, pk, op = v.section("scene"), v.section("packing"), v.section("output")
    dist, dist_kw = v.size_distribution(_D["distribution"])
    n = sc.get("n_particles", _D["n_particles"])
    R = 0.5 * sc.get("die_diameter", _D["die_diameter"])
    if "file" in pk:
        extra = [k for k in pk if k != "file"]
        if extra:
            raise v.fail(
                f"packing.{extra[0]}",
                pk[extra[0]],
                "is a generation parameter; it cannot be "
                "combined with packing.file (the packing is read, not generated)",
            )
        if "packing" in op:
            raise v.fail(
                "output.packing", op["packing"], "nothing is generated when packing.file is set"
            )
        f = v.resolve(pk["file"])
        if f.is_dir():
            raise v.fail(
                "packing.file", pk["file"], f"{f} is a folder, not a saved packing (netCDF)"
            )
        if not f.is_file():
            raise v.fail("packing.file", pk["file"], f"no such file: {f}")
        try:
            with xr.open_dataset(f) as ds:
                packing = DiePacking.from_dataset(ds.load())
        except Exception as e:  # noqa: BLE001 - any unreadable file is a scene error
            raise v.fail(
                "packing.file", pk["file"], f"cannot read a die packing from {f}: {e}"
            ) from None
        if "n_particles" in sc and sc["n_particles"] != len(packing.radii):
            raise v.fail(
                "scene.n_particles",
                sc["n_particles"],
                f"the packing file {f} holds {len(packing.radii)} particles",
            )
        if "die_diameter" in sc and not math.isclose(
            sc["die_diameter"], 2 * packing.die_radius, rel_tol=1e-9
        ):
            raise v.fail(
                "scene.die_diameter",
                sc["die_diameter"],
                f"the packing file {f} has a die diameter of {2 * packing.die_radius!r} m",
            )
        v.packing_file = f
        return {"packing": packing}
    isf = pk.get("insertion_solid_fraction", _D["insertion_solid_fraction"])
    sw = pk.get("switch_fraction", _D["switch_fraction"])
    if sw <= isf:
        raise v.fail(
            "packing.switch_fraction", sw, f"must exceed packing.insertion_solid_fraction ({isf})"
        )
    radii = v.trial_radii(n, dist, dist_kw, pk.get("seed", _D["seed"]))
    if radii.max() > 0.25 * R:
        raise v.fail(
            "scene.die_diameter",
            2 * R,
            f"is too small for the largest particle (radius "
            f"{radii.max():.3e} m must not exceed a quarter of the die radius)",
        )
    fill = float(height_for_fraction(radii, np.pi * R**2, isf))
    if fill < 2 * radii.max():
        raise v.fail(
            "scene.die_diameter",
            2 * R,
            f"is too large for {n} particles: their loose fill (solid "
            f"fraction {isf:g}) would be {fill:.3e} m high, less than one particle diameter "
            f"({2 * radii.max():.3e} m); use a smaller die or more particles",
        )
    v.packing_kw = {
        "n_particles": n,
        "die_diameter": 2 * R,
        "distribution": dist,
        **dist_kw,
        **{
            k: pk[k]
            for k in (
                "seed",
                "insertion_solid_fraction",
                "settle_pressure",
                "switch_fraction",
                "friction",
            )
            if k in pk
        },
    }
    if "packing" in op:
        v.save_packing = v.resolve(op["packing"])
        why = v.unwritable(v.save_packing)
        if why is not None:
            raise v.fail("output.packing", op["packing"], f"{v.save_packing}: {why}")
    return {}


__all__ = ["DiePacking", "DiePackingParams", "generate_die_packing", "packing_from_file"]
