"""Scene files: TOML in, a validated :class:`Scene` out (:func:`workflows.dispatch.run_scene`).

A scene file has the sections of DESIGN "Scene files"::

    [scene]     kind = one of the registered scenes (:data:`dem.scenes.SCENES`: "two_particle",
                "die", "periodic", "two_particle_sintering", "hot_pressing"), plus the geometry
    [material]  preset = "NiAl" and overrides of any :class:`dem.material.Material` field, or
                file = "material.toml" (a material file: its [material] table, e.g. the one
                ``multisinter calibrate`` writes; keys beside ``file`` override it)
    [contact]   elastic = "hertz" | "linear", friction, damping_ratio, rotation (SPEC 3.1); for the
                sintering kinds sintering_law = "paper" | "paper_half" | "kratos" | "coble_min"
                and neck_cap = "creep" | "stop" | "none" (SPEC 3.3, :mod:`dem.sintering`); for
                hot_pressing mass_conservation = true | false (:mod:`dem.mass_conservation`)
    [packing]   size distribution (:func:`dem.packing.sample_radii`), seed, generation, or a file
    [protocol]  what is done to the sample (for hot_pressing: the five-stage
                :class:`dem.schedule.ProcessSchedule`)
    [numerics]  step safety, quasi-static scaling, outputs, threads
    [output]    plot / table beside the netCDF

The keys of [scene], [packing], [protocol], [numerics] and the sintering keys of [contact] are the
parameters of the registered scenes: :data:`workflows.schema.SCHEMA` is built from their
parameter dataclasses (type, bounds, doc; :func:`workflows.schema.build_schema`), a key is used by
the kinds whose parameters declare it, and its default is the dataclass field's. A scene's own
rules between keys and its keyword arguments come from its ``from_file`` (:class:`FileValues`);
:func:`workflows.dispatch.run_scene` runs it through the registry.

Everything is checked by :func:`load_scene` before any work starts. Every problem is a
:class:`~workflows.errors.SceneError` (a ``ValueError``) whose message names the file, the
``section.key`` and the offending value, and suggests the closest valid name for a misspelt one.
A key that exists but is not used by the scene's kind (``protocol.pressure`` in a two-particle
scene) is an error too: a silently ignored key is a wrong result nobody notices.

Units are SI (SPEC 1). Keys of temperatures may be given in Celsius with a ``_C`` suffix
(``material.melting_point_C = 1638``, ``protocol.temperature_C = 1400``, ``protocol.T_sinter_C``);
giving both forms is an error. Heating and cooling rates are in K/min (``heating_rate_K_per_min``).

Relative paths in a file (``packing.file``, ``output.packing``) are relative to the scene file's
folder; for a scene given as a dict, to the current directory.

Rules every value obeys (shared with workflow files, :mod:`workflows.workflow`):

- a file must be a readable UTF-8 text file of at most :data:`workflows.tomlio.MAX_FILE_BYTES`
  (a folder, a missing or unreadable file, a binary file are refused by name); a key given twice
  is refused naming its ``section.key`` and line (tomllib alone does not name it);
- numbers are finite (``nan``, ``inf`` and integers beyond float range are refused), also inside
  lists (``packing.bin_edges``, ``protocol.strain_rate``: the message names the entry); integers
  fit a 64-bit integer (the kernels' type);
- particle counts are bounded: ``scene.n_particles`` (and every other key that sets a particle
  count: ``[homogenization] n_particles`` and sweep parameters of workflow files) is at most
  :data:`dem.scenes.MAX_PARTICLES` = 1,000,000. A simulation holds about 2-3 kB per particle:
  positions, velocities, forces, torques, radii, masses (~40 float64 per particle) and, per
  listed pair (~200 B each, 6-8 pairs per particle in a dense packing), the pair list with its
  history, force and stiffness columns. Measured (peak RSS, 8,000 vs 64,000 particles, periodic
  sintering cell with friction, 3 pairs per particle): 1.9 kB per particle. So the bound is ~3 GB
  per run -- and per dask worker, each of which holds its own run. Larger counts are refused
  before any array is allocated;
- record counts (``numerics.n_output``, ``protocol.n_samples``) are at most
  :data:`dem.scenes.MAX_RECORDS`;
- a die fill must be at least one particle diameter high: a die so wide for its particles that the
  loose fill would be thinner than one particle is refused (its insertion grid would grow with the
  square of the die diameter, gigabytes for a die of centimetres);
- an output file's folder must exist and be writable (``output.packing``; checked with a probe
  file that is removed at once, :mod:`workflows.outputs`), so a run never ends in an unwritable
  location.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numba
import numpy as np

from multisinter.dem.material import Material, get_material
from multisinter.dem.packing import sample_radii
from multisinter.dem.scenes import DISTRIBUTIONS, SCENES
from multisinter.dem.scenes._params import specs as param_specs
from multisinter.dem.simulation import ContactModel

from .errors import SceneError, scene_error
from .outputs import unwritable
from .schema import CONTACT_KEYS, TABLE_DEFAULT, validate_scene
from .schema import check_sintering_temperature as _check_sintering_temperature
from .tomlio import deep_merge, read_toml, resolve_material_file, resolve_path

__all__ = ["Scene", "FileValues", "load_scene"]


@dataclass
class Scene:
    """A validated scene: what :func:`workflows.dispatch.run_scene` needs and nothing else."""

    kind: str
    config: dict  # the validated, merged configuration (SI, Celsius converted)
    material: Material
    contact: Any  # dem.simulation.ContactModel
    kwargs: dict  # keyword arguments of the dem.scenes function (material/contact/packing aside)
    packing_kw: dict | None = None  # die / periodic generation parameters
    packing_file: Path | None = None
    save_packing: Path | None = None
    threads: int | None = None
    output: dict = field(default_factory=dict)
    path: Path | None = None

    @property
    def plot(self) -> bool:
        return bool(self.output.get("plot", True))

    @property
    def table(self) -> bool:
        return bool(self.output.get("table", self.kind in TABLE_DEFAULT))


def load_scene(source, overrides: dict | None = None) -> Scene:
    """Read (a path) or take (a dict) a scene, merge ``overrides`` over it, validate everything.

    ``overrides`` is a nested dict ``{section: {key: value}}`` merged over the file; a value
    ``None``
    removes a key. An override of ``packing.file`` replaces the file's whole ``[packing]`` section
    and its ``scene.n_particles`` / ``scene.die_diameter`` (they come from the packing then).
    Raises :class:`SceneError` on the first problem found."""
    if isinstance(source, (str, os.PathLike)):
        path = Path(source)
        raw = read_toml(path)
        base = path.resolve().parent
    elif isinstance(source, dict):
        path, raw, base = None, source, Path.cwd()
    else:
        raise TypeError(f"a scene is a path or a dict, got {type(source).__name__}")
    if overrides is not None and not isinstance(overrides, dict):
        raise TypeError("overrides must be a nested dict {section: {key: value}}")
    if (
        isinstance((overrides or {}).get("packing"), dict)
        and "file" in overrides["packing"]
        and isinstance(raw.get("packing"), dict)
    ):
        # a packing file given as an override replaces the file's generation parameters and geometry
        raw = deep_merge(raw, {"packing": None})
        if isinstance(raw.get("scene"), dict):
            raw = deep_merge(raw, {"scene": {"n_particles": None, "die_diameter": None}})
    cfg = resolve_material_file(deep_merge(raw, overrides), path, base)
    return _build(*validate_scene(cfg, path), path, base)


class FileValues:
    """The validated values of a scene file, as a scene's ``from_file`` (:class:`dem.scenes.Scene`)
    reads them to check the rules between its keys and to build its keyword arguments.

    ``packing_kw``, ``packing_file``, ``save_packing``: set by ``from_file`` where the scene
    generates (or reads, or saves) a packing.
    """

    def __init__(self, kind, cfg, material, path, base, celsius_given):
        self.kind, self.cfg, self.material, self.path, self.base = kind, cfg, material, path, base
        self.celsius_given = celsius_given  # "section.key" of the temperatures given in degC
        self.packing_kw = self.packing_file = self.save_packing = None

    def section(self, sec) -> dict:
        """The keys given in ``[sec]`` (validated values; temperatures in K)."""
        return self.cfg.get(sec, {})

    def given(self, cls, *sections) -> dict:
        """``{field: value}`` of the parameters of the class ``cls`` given in the file (in
        ``sections`` only, if named), in the order of the class."""
        out = {}
        for name, m in param_specs(cls).items():
            if (
                m["section"]
                and (not sections or m["section"] in sections)
                and name in self.section(m["section"])
            ):
                out[name] = self.section(m["section"])[name]
        return out

    def fail(self, key, value, msg) -> SceneError:
        """The SceneError for ``key`` (``section.key``) and ``value`` of this file."""
        return scene_error(self.path, key, value, msg)

    def resolve(self, p) -> Path:
        """A path of the file, relative to its folder."""
        return resolve_path(self.base, p)

    def unwritable(self, target):
        """Why ``target`` could not be written, or ``None`` (:func:`unwritable`)."""
        return unwritable(target)

    def trial_radii(self, n, dist, dist_kw, seed):
        """The radii of the packing drawn once, so that a bad distribution fails before any work."""
        return _trial_radii(self.path, n, dist, dist_kw, seed)

    def size_distribution(self, default) -> tuple[str, dict]:
        """``(distribution, its parameters given)`` of ``[packing]``; a parameter of another
        distribution, or a histogram or uniform distribution without both of its parameters, is
        refused."""
        pk = self.section("packing")
        dist = pk.get("distribution", default)
        for d, keys in DISTRIBUTIONS.items():
            for k in keys:
                if k in pk and d != dist:
                    raise self.fail(
                        f"packing.{k}",
                        pk[k],
                        f"is a parameter of distribution = {d!r}, but "
                        f"packing.distribution is {dist!r}",
                    )
        if dist == "histogram" and not ("bin_edges" in pk and "counts" in pk):
            raise self.fail(
                "packing.bin_edges",
                pk.get("bin_edges"),
                "distribution = 'histogram' needs both packing.bin_edges and packing.counts",
            )
        if dist == "uniform" and not ("r_min" in pk and "r_max" in pk):
            raise self.fail(
                "packing.r_min",
                pk.get("r_min"),
                "distribution = 'uniform' needs packing.r_min and packing.r_max",
            )
        return dist, {k: pk[k] for k in DISTRIBUTIONS[dist] if k in pk}

    def check_sintering_temperature(self, key, T):
        """``T`` [K] of ``key`` must lie in [T_switch, T_m) of the material
        (:func:`workflows.schema.check_sintering_temperature`)."""
        _check_sintering_temperature(self.fail, self.material, key, T, self.celsius_given)


def _build(kind, cfg, celsius_given, path, base) -> Scene:
    """The material and contact model, then the scene's own rules and keyword arguments (its
    ``from_file``, :data:`dem.scenes.SCENES`)."""

    def fail(key, value, msg):
        return scene_error(path, key, value, msg)

    mat, con, nu, op = (cfg.get(s, {}) for s in ("material", "contact", "numerics", "output"))
    # material and contact: the dem constructors check the ranges and name the key
    m_over = {k: v for k, v in mat.items() if k != "preset"}
    try:
        material = get_material(mat.get("preset", "NiAl"), **m_over)
    except (ValueError, KeyError) as e:
        msg = e.args[0] if e.args else str(e)
        key = next((f"material.{k}" for k in m_over if f"material.{k}" in str(msg)), None)
        raise SceneError(str(msg), path=path, key=key) from None
    own = {
        k: con.pop(k) for k in [k for k in con if k not in CONTACT_KEYS]
    }  # the scene's [contact] parameters
    try:
        contact = ContactModel(**con)
    except ValueError as e:
        raise SceneError(
            str(e),
            path=path,
            key=next((f"contact.{k}" for k in con if f"contact.{k}" in str(e)), None),
        ) from None
    contact.resolved(material)
    threads = nu.get("threads")
    if threads is not None:
        if threads > numba.config.NUMBA_NUM_THREADS:
            raise fail(
                "numerics.threads",
                threads,
                f"must be <= {numba.config.NUMBA_NUM_THREADS} (the cores "
                f"numba can use), got {threads}",
            )
    if "every" in op and "particles" not in op:
        raise fail(
            "output.every",
            op["every"],
            'is only used with output.particles (e.g. particles = "vtu")',
        )
    scene = Scene(kind, cfg, material, contact, {}, threads=threads, output=dict(op), path=path)
    values = FileValues(
        kind, {**cfg, "contact": {**con, **own}}, material, path, base, celsius_given
    )
    entry = SCENES[kind]
    scene.kwargs = (
        entry.from_file(values) if entry.from_file is not None else values.given(entry.params)
    )
    scene.packing_kw, scene.packing_file, scene.save_packing = (
        values.packing_kw,
        values.packing_file,
        values.save_packing,
    )
    return scene


def _trial_radii(path, n, dist, dist_kw, seed):
    """Draw the radii once now so that a bad distribution fails before any work."""
    try:
        return sample_radii(n, np.random.default_rng(seed), dist, **dist_kw)
    except ValueError as e:
        key = next((w.strip(".,:()'") for w in str(e).split() if w.startswith("packing.")), None)
        raise SceneError(str(e), path=path, key=key) from None
