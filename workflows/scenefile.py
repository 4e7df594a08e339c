"""Scene files: TOML in, a validated scene out, then a run that returns an ``xarray.Dataset``.

A scene file has the sections of DESIGN "Scene files"::

    [scene]     kind = "two_particle" | "die" | "periodic" | "two_particle_sintering" | "hot_pressing",
                plus the geometry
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

Everything is checked by :func:`load_scene` before any work starts. Every problem is a
:class:`SceneError` (a ``ValueError``) whose message names the file, the ``section.key`` and the
offending value, and suggests the closest valid name for a misspelt one. A key that exists but is
not used by the scene's kind (``protocol.pressure`` in a two-particle scene) is an error too: a
silently ignored key is a wrong result nobody notices.

Units are SI (SPEC 1). Keys of temperatures may be given in Celsius with a ``_C`` suffix
(``material.melting_point_C = 1638``, ``protocol.temperature_C = 1400``, ``protocol.T_sinter_C``);
giving both forms is an error. Heating and cooling rates are in K/min (``heating_rate_K_per_min``).

Relative paths in a file (``packing.file``, ``output.packing``) are relative to the scene file's
folder; for a scene given as a dict, to the current directory.

Rules every value obeys (shared with workflow files, :mod:`workflows.workflow`):

- a file must be a readable UTF-8 text file of at most :data:`MAX_FILE_BYTES` (a folder, a missing
  or unreadable file, a binary file are refused by name); a key given twice is refused naming its
  ``section.key`` and line (tomllib alone does not name it);
- numbers are finite (``nan``, ``inf`` and integers beyond float range are refused), also inside
  lists (``packing.bin_edges``, ``protocol.strain_rate``: the message names the entry); integers
  fit a 64-bit integer (the kernels' type);
- particle counts are bounded: ``scene.n_particles`` (and every other key that sets a particle
  count: ``[homogenization] n_particles`` and sweep parameters of workflow files) is at most
  :data:`MAX_PARTICLES` = 1,000,000. A simulation holds about 2-3 kB per particle: positions,
  velocities, forces, torques, radii, masses (~40 float64 per particle) and, per listed pair
  (~200 B each, 6-8 pairs per particle in a dense packing), the pair list with its history, force
  and stiffness columns. Measured (peak RSS, 8,000 vs 64,000 particles, periodic sintering cell
  with friction, 3 pairs per particle): 1.9 kB per particle. So the bound is ~3 GB per run -- and
  per dask worker, each of which holds its own run. Larger counts are refused before any array is
  allocated;
- record counts (``numerics.n_output``, ``protocol.n_samples``) are at most :data:`MAX_RECORDS`;
- a die fill must be at least one particle diameter high: a die so wide for its particles that the
  loose fill would be thinner than one particle is refused (its insertion grid would grow with the
  square of the die diameter, gigabytes for a die of centimetres);
- an output file's folder must exist and be writable (``output.packing``; checked with a probe
  file that is removed at once), so a run never ends in an unwritable location.
"""
from __future__ import annotations

import copy
import dataclasses
import difflib
import json
import math
import os
import sys
import tempfile
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np
import xarray as xr

from dem.atomic import write_atomic  # noqa: F401 (one atomic write for the package; re-exported)
from dem.material import PRESETS, T_SINTER, Material, get_material
from dem.particle_output import FORMATS as PARTICLE_FORMATS
from dem.sintering import CAPS as SN_CAPS, DEFAULT_CAP as SN_DEFAULT_CAP, DEFAULT_LAW as SN_DEFAULT_LAW, LAWS as SN_LAWS

KINDS = ("two_particle", "die", "periodic", "two_particle_sintering", "hot_pressing")
TP, DIE, PER = frozenset({"two_particle"}), frozenset({"die"}), frozenset({"periodic"})
TPS, HP = frozenset({"two_particle_sintering"}), frozenset({"hot_pressing"})
DIES = DIE | HP  # the kinds with a die packing
SINTER = TPS | HP  # the kinds with the sintering contact state machine
ALL = frozenset(KINDS)
DISTRIBUTIONS = {  # distribution -> its parameters (dem.packing.sample_radii)
    "normal": ("mean_diameter", "std_diameter", "min_diameter", "max_diameter"),
    "monodisperse": ("radius",),
    "uniform": ("r_min", "r_max"),
    "histogram": ("bin_edges", "counts"),
}
COMPONENTS = ("xx", "yy", "zz", "xy", "xz", "yz")
CELSIUS_OFFSET = 273.15
MAX_PARTICLES = 1_000_000  # particles of one run (~2-3 kB each: ~3 GB; module docstring)
MAX_RECORDS = 100_000  # output records of one run (n_output, n_samples)
MAX_INT = 2**63 - 1  # integers go to numba kernels as int64
MAX_FILE_BYTES = 10 * 2**20  # a scene or workflow file is a small text file


class SceneError(ValueError):
    """An invalid scene file. ``path`` (file or ``None``), ``key`` (``section.key`` or ``None``) and
    ``value`` are attributes; the message names all three."""

    def __init__(self, message, *, path=None, key=None, value=None):
        self.path, self.key, self.value = path, key, value
        self.reason = message
        super().__init__(f"{path}: {message}" if path else message)


# ------------------------------------------------------------------------------------------------
# the schema
# ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Key:
    """One key of a section: its type, the scene kinds that use it, its allowed range or choices."""

    type: str  # float | int | bool | str | matrix3 | float_list | int_list | str_list
    kinds: frozenset = ALL
    lo: float | None = None  # lower bound
    hi: float | None = None  # upper bound
    lo_open: bool = True
    hi_open: bool = True
    choices: tuple | None = None
    doc: str = ""
    min_len: int = 1  # *_list: fewest entries (lo, hi and choices apply to every entry)

    def range_text(self):
        f = (lambda x: f"{int(x):,}") if self.type.startswith("int") else (lambda x: f"{x:g}")
        if self.lo is not None and self.hi is not None:
            return f"lie in {'(' if self.lo_open else '['}{f(self.lo)}, {f(self.hi)}{')' if self.hi_open else ']'}"
        if self.lo is not None:
            return f"be {'>' if self.lo_open else '>='} {f(self.lo)}"
        if self.hi is not None:
            return f"be {'<' if self.hi_open else '<='} {f(self.hi)}"
        return ""

    def in_range(self, v):
        if self.lo is not None and (v <= self.lo if self.lo_open else v < self.lo):
            return False
        if self.hi is not None and (v >= self.hi if self.hi_open else v > self.hi):
            return False
        return True


def _pos(kinds=ALL, doc="", **kw):
    return Key("float", kinds, lo=0.0, doc=doc, **kw)


_MATERIAL_KEYS = {"preset": Key("str", choices=tuple(sorted(PRESETS)), doc="material preset")}
for _f in fields(Material):
    # ranges are checked by Material itself (its ValueError names material.<key>)
    _MATERIAL_KEYS[_f.name] = Key("str" if _f.name == "name" else "float", doc=f"Material.{_f.name}")

SCHEMA: dict[str, dict[str, Key]] = {
    "scene": {
        "kind": Key("str", choices=KINDS, doc=" | ".join(KINDS)),
        "description": Key("str", doc="free text, copied to the dataset"),
        "radius": _pos(TP | TPS, "sphere radius [m]"),
        "die_diameter": _pos(DIES, "die diameter [m]"),
        "n_particles": Key("int", DIES | PER, lo=2, lo_open=False, hi=MAX_PARTICLES, hi_open=False,
                           doc=f"number of particles (at most {MAX_PARTICLES:,}: ~3 kB each)"),
        "die_expansion": Key("float", HP, lo=0.0, lo_open=False,
                             doc="thermal expansion coefficient of the die wall [1/K] (default: the powder's)"),
    },
    "material": _MATERIAL_KEYS,
    "contact": {
        "elastic": Key("str", choices=("hertz", "linear"), doc="Hertz (Eq. 5) or linear (Eqs. 2-3)"),
        "friction": Key("float", lo=0.0, lo_open=False, doc="Coulomb coefficient (default: material)"),
        "damping_ratio": Key("float", lo=0.0, lo_open=False, doc="xi of Eq. 9 (default: material)"),
        "rotation": Key("bool", doc="particle rotation (default: on when friction > 0)"),
        "sintering_law": Key("str", SINTER, choices=tuple(SN_LAWS),
                             doc="sintering law (SPEC 3.3): paper (default; Eqs. 17-20 as printed: r_eff, "
                                 "a^2 = 2 r_eff delta), paper_half (Eq. 18 read as a_0 = sqrt(r_eff delta_0 / 2)), "
                                 "kratos (the authors' code: a = 1.43 sqrt(R*^2 - (b/2)^2)), coble_min (R* = "
                                 "min(r_i, r_j), a^2 = 2 R* delta: the default before issue 13)"),
        "neck_cap": Key("str", SINTER, choices=tuple(SN_CAPS),
                        doc="at the neck cap a_max: creep (default: neck frozen, the dashpot goes on), stop "
                            "(elastic bond with offset, no more approach), none (the neck keeps its law)"),
        "mass_conservation": Key("bool", HP, doc="radius growth returns the overlap volume (dem.mass_conservation, "
                                                  "global mode; default false)"),
    },
    "packing": {
        "distribution": Key("str", DIES | PER, choices=tuple(DISTRIBUTIONS), doc="size distribution"),
        "mean_diameter": _pos(DIES | PER, "normal: mean diameter [m]"),
        "std_diameter": _pos(DIES | PER, "normal: standard deviation of the diameter [m]"),
        "min_diameter": _pos(DIES | PER, "normal: truncation below [m]"),
        "max_diameter": _pos(DIES | PER, "normal: truncation above [m]"),
        "radius": _pos(DIES | PER, "monodisperse: radius [m]"),
        "r_min": _pos(DIES | PER, "uniform: smallest radius [m]"),
        "r_max": _pos(DIES | PER, "uniform: largest radius [m]"),
        "bin_edges": Key("float_list", DIES | PER, lo=0.0, min_len=2, doc="histogram: diameter bin edges [m]"),
        "counts": Key("float_list", DIES | PER, lo=0.0, lo_open=False, doc="histogram: number per bin"),
        "seed": Key("int", DIES | PER, lo=0, lo_open=False, doc="random seed"),
        "insertion_solid_fraction": Key("float", DIES | PER, lo=0.01, hi=0.45,
                                        doc="solid fraction of the random insertion"),
        "settle_pressure": _pos(DIES, "punch pressure of the loose packing [Pa]"),
        "switch_fraction": Key("float", DIES, lo=0.0, hi=0.74,
                               doc="solid fraction where generation switches to pressure control"),
        "friction": Key("float", DIES, lo=0.0, lo_open=False, doc="friction during generation"),
        "solid_fraction": Key("float", PER, lo=0.0, hi=0.74, doc="solid fraction of the periodic packing"),
        "strain_per_step": _pos(PER, "isotropic compression strain per step"),
        "relax_steps": Key("int", PER, lo=0, lo_open=False, doc="relaxation steps at fixed cell"),
        "file": Key("str", DIES, doc="a saved DiePacking (netCDF) instead of generating one"),
    },
    "protocol": {
        "mode": Key("str", TP, choices=("displacement", "force", "collision"), doc="two-particle control"),
        "max_strain": Key("float", TP, lo=0.0, hi=0.2, doc="largest u/2R"),
        "n_samples": Key("int", TP, lo=2, lo_open=False, hi=MAX_RECORDS, hi_open=False, doc="points on the curve"),
        "impact_velocity": _pos(TP, "collision: speed of each sphere [m/s]"),
        "pressure": Key("float", DIES, lo=0.0, hi=1e9, hi_open=False, doc="final punch pressure [Pa]"),
        "loading_time": _pos(DIES, "duration of the linear pressure ramp [s] (physical)"),
        "strain_rate": Key("matrix3", PER, doc="velocity gradient L [1/s], dH/dt = L H"),
        **{f"strain_rate_{c}": Key("float", PER, doc=f"strain rate component {c} [1/s]") for c in COMPONENTS},
        "strain": Key("float", PER, lo=0.0, lo_open=False, doc="largest strain component to reach"),
        "temperature": _pos(TPS, "constant sintering temperature [K] (temperature_C: degC), in [0.5 T_m, T_m)"),
        "load": Key("float", TPS, lo=0.0, lo_open=False, doc="constant force pressing the spheres together [N]"),
        "duration": _pos(TPS, "physical sintering time [s]"),
        "initial_overlap": Key("float", TPS, lo=0.0, hi=0.1, doc="initial overlap delta_0 / R (the neck starts "
                               "from it)"),
        "T_sinter": _pos(HP, "sintering (hold) temperature [K] (T_sinter_C: degC), below T_m"),
        "hold": _pos(HP, "duration of the isothermal sintering stage [s]"),
        "heating_rate_K_per_min": _pos(HP, "heating rate [K/min]"),
        "cooling_rate_K_per_min": _pos(HP, "cooling rate [K/min]"),
        "unloading_time": _pos(HP, "duration of the linear unloading ramp [s]"),
    },
    "numerics": {
        "safety": Key("float", TP | DIES | PER, lo=0.0, hi=1.0,
                      doc="step / critical step of the stiffest contact (the adaptive step also stays below "
                          "0.8 of the damped limit of the whole assembly)"),
        "mass_scaling": _pos(DIES | PER | TPS, "mass scaling factor s_m"),
        "mass_scaling_mode": Key("str", HP, choices=("uniform", "per_particle"),
                                 doc="uniform: every mass times s_m; per_particle: m_i s_m max(1, (r_mean/r_i)^2)"),
        "inertia_target": _pos(DIES | TPS, "target inertia number (sets the time scaling)"),
        "expected_strain": _pos(DIE, "expected axial strain (sets the time scaling)"),
        "servo_band": _pos(DIES, "punch servo band / pressure"),
        "n_output": Key("int", DIES | PER | TPS, lo=1, lo_open=False, hi=MAX_RECORDS, hi_open=False,
                        doc="number of output records (hot_pressing: per stage; two_particle_sintering: "
                            "log-spaced in time)"),
        "settle_steps": Key("int", TP, lo=1, lo_open=False, doc="force mode: steps per load level"),
        "min_steps_per_stage": Key("int", HP, lo=1, lo_open=False,
                                   doc="fewest time steps per stage (caps the time scaling)"),
        "chunk_steps": Key("int", SINTER, lo=1, lo_open=False,
                           doc="steps between updates of the adaptive time scaling"),
        "rate_window": Key("int", HP, lo=1, lo_open=False,
                           doc="steps over which the punch strain rate is fitted for the time scaling"),
        "max_steps": Key("int", TPS, lo=1, lo_open=False, doc="give up after this many time steps"),
        "threads": Key("int", lo=1, lo_open=False, doc="numba threads"),
    },
    "output": {
        "plot": Key("bool", doc="write a PNG plot beside the netCDF"),
        "table": Key("bool", doc="write a CSV table beside the netCDF"),
        "packing": Key("str", DIES, doc="save the generated die packing to this netCDF file"),
        "particles": Key("str", choices=PARTICLE_FORMATS,
                         doc="write the particles, contacts and walls for ParaView: OUT_particles.pvd and "
                             "OUT_particles/*.vtu beside OUT.nc (dem.particle_output)"),
        "every": Key("int", lo=1, lo_open=False, hi=MAX_RECORDS, hi_open=False,
                     doc="with particles: write every N-th record (and always the first state and the last record)"),
    },
}
SECTION_KINDS = {"scene": ALL, "material": ALL, "contact": ALL, "packing": DIES | PER, "protocol": ALL,
                 "numerics": ALL, "output": ALL}
# keys of temperatures [K]; key_C is the same temperature in degC
CELSIUS_KEYS = {("material", "melting_point"), ("protocol", "temperature"), ("protocol", "T_sinter")}
TABLE_DEFAULT = frozenset({"two_particle", "two_particle_sintering", "hot_pressing"})  # output.table if absent


def _suggest(name, candidates):
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return close[0] if close else None


def unknown_key_message(sec, name, candidates, sections):
    """``unknown key 'name' in [sec]``, with the closest of ``candidates`` or, failing that, the
    first other section of ``sections`` (a mapping section -> keys) that has the key."""
    hint = _suggest(name, candidates)
    elsewhere = [s for s in sections if s != sec and name in sections[s]]
    msg = f"unknown key {name!r} in [{sec}]"
    if hint:
        msg += f"; did you mean {sec}.{hint}?"
    elif elsewhere:
        msg += f"; did you mean {elsewhere[0]}.{name}?"
    return msg


# ------------------------------------------------------------------------------------------------
# loading
# ------------------------------------------------------------------------------------------------
def deep_merge(base: dict, over: dict | None) -> dict:
    """``over`` merged into a copy of ``base``, tables recursively; a value ``None`` removes the key."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if v is None:
            out.pop(k, None)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_text_file(path, what: str = "scene file", limit: int = MAX_FILE_BYTES, fmt: str = "TOML") -> str:
    """The text of a small UTF-8 file (a leading byte-order mark dropped). A missing, unreadable
    (folder, permissions), oversized, binary or non-UTF-8 file is a SceneError naming ``path``."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.read(limit + 1)  # bounded: a device or a huge file is not read whole
    except FileNotFoundError:
        raise SceneError(f"no such {what}", path=path) from None
    except IsADirectoryError:
        raise SceneError(f"is a folder, not a {what}", path=path) from None
    except PermissionError:
        raise SceneError(f"cannot read the {what}: permission denied", path=path) from None
    except OSError as e:
        raise SceneError(f"cannot read the {what}: {e.strerror or e}", path=path) from None
    if len(data) > limit:
        raise SceneError(f"is larger than {limit // 2**20} MiB; a {what} is a small text file", path=path)
    if b"\0" in data:
        raise SceneError(f"is a binary file (it contains NUL bytes), not a {what} ({fmt} text)", path=path)
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); a {what} is "
                         f"{fmt} text in UTF-8", path=path) from None
    return text[1:] if text.startswith("\ufeff") else text


def parse_toml(text: str, path=None) -> dict:
    """``tomllib.loads(text)``; a syntax error is a SceneError, a key given twice names its
    ``section.key`` (tomllib's message does not)."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        dup = _duplicate_key(text, str(e))
        if dup is not None:
            key, line = dup
            raise SceneError(f"{key}: is given twice (again at line {line}); give each key once", path=path,
                             key=key) from None
        raise SceneError(f"not valid TOML: {e}", path=path) from None


def read_toml(path, what: str = "scene file") -> dict:
    """The TOML file ``path`` as a dict (:func:`read_text_file`, :func:`parse_toml`)."""
    return parse_toml(read_text_file(path, what), Path(path))


_KEY_PART = r"""[A-Za-z0-9_-]+|"(?:[^"\\]|\\.)*"|'[^']*'"""  # a bare, "basic" or 'literal' key


def _toml_key(text: str):
    """The dotted key at the start of ``text`` (bare or quoted parts) and the rest, or ``None``."""
    import re
    part = rf"\s*(?:{_KEY_PART})\s*"
    m = re.match(rf"({part}(?:\.{part})*)(.*)$", text)
    if not m:
        return None
    parts = re.findall(_KEY_PART, m.group(1))
    return [x[1:-1] if x[:1] in "\"'" else x for x in parts], m.group(2)


def _duplicate_key(text: str, message: str):
    """``(section.key, line)`` of the key or table a TOML error says is defined twice, else ``None``."""
    import re
    if not ("Cannot overwrite a value" in message or "twice" in message or "Duplicate" in message):
        return None
    lines = text.splitlines()
    m = re.search(r"at line (\d+)", message)
    n = int(m.group(1)) if m else max((i + 1 for i, ln in enumerate(lines) if ln.strip()), default=0)
    if not 1 <= n <= len(lines):
        return None
    header: list = []
    for ln in lines[:n - 1]:  # the table the line belongs to: the last header above it
        s = ln.strip()
        if s.startswith("["):
            k = _toml_key(s.strip("[]").strip())
            if k is not None:
                header = k[0]
    s = lines[n - 1].strip()
    if s.startswith("["):  # a table header: [a.b] declared twice, or over a key a.b
        k = _toml_key(s.strip("[]").strip())
        return (".".join(k[0]), n) if k else None
    k = _toml_key(s)
    if k is None or not k[1].lstrip().startswith("="):
        return None
    name = header + k[0]
    inline = re.search(r"Duplicate inline table key '([^']*)'", message)
    if inline:
        name.append(inline.group(1))
    return ".".join(name), n


@dataclass
class Scene:
    """A validated scene: what :func:`run_scene` needs and nothing else."""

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

    ``overrides`` is a nested dict ``{section: {key: value}}`` merged over the file; a value ``None``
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
    if isinstance((overrides or {}).get("packing"), dict) and "file" in overrides["packing"] \
            and isinstance(raw.get("packing"), dict):
        # a packing file given as an override replaces the file's generation parameters and geometry
        raw = deep_merge(raw, {"packing": None})
        if isinstance(raw.get("scene"), dict):
            raw = deep_merge(raw, {"scene": {"n_particles": None, "die_diameter": None}})
    cfg = resolve_material_file(deep_merge(raw, overrides), path, base)
    return _validate(cfg, path, base)


def material_file_table(file, base, key="material.file", path=None) -> dict:
    """The ``[material]`` table (preset and overrides) of a material file, e.g. the ``material.toml``
    that ``multisinter calibrate`` writes; ``file`` relative to the folder ``base``. The file must
    exist, be TOML with a ``[material]`` table and not name another file; its values are checked
    where the table is used, like those of a ``[material]`` section."""
    if not isinstance(file, str) or not file.strip():
        raise SceneError(f"{key}: must be the path of a material file, got {file!r}", path=path, key=key, value=file)
    p = _resolve(Path(base), file)
    if not p.is_file():
        raise SceneError(f"{key}: no such material file {p}", path=path, key=key, value=file)
    cfg = parse_toml(read_text_file(p, "material file"), p)
    mat = cfg.get("material")
    if not isinstance(mat, dict):
        raise SceneError(f"{key}: the material file {p} has no [material] table", path=path, key=key, value=file)
    if "file" in mat:
        raise SceneError("material.file: a material file cannot name another material file", path=p,
                         key="material.file", value=mat["file"])
    return dict(mat)


def resolve_material_file(cfg: dict, path=None, base=None) -> dict:
    """``cfg`` with ``[material] file = ...`` replaced by that file's table; the keys given beside
    ``file`` override the file's. ``base``: the folder relative paths start from (default: that of
    ``path``, else the current one)."""
    mat = cfg.get("material")
    if not isinstance(mat, dict) or "file" not in mat:
        return cfg
    base = base if base is not None else (Path(path).resolve().parent if path is not None else Path.cwd())
    rest = {k: v for k, v in mat.items() if k != "file"}
    return {**cfg, "material": {**material_file_table(mat["file"], base, path=path), **rest}}


def _err(path, key, value, msg):
    return SceneError(f"{key}: {msg}" if key else msg, path=path, key=key, value=value)


class _Bad(Exception):
    """What is wrong with one value (the caller adds the key)."""


def _scalar(spec: Key, v):
    """One bool / str / float / int value checked against ``spec``; returns it converted."""
    got = f"got {v!r} ({type(v).__name__})"
    if spec.type == "bool":
        if not isinstance(v, bool):
            raise _Bad(f"must be true or false, {got}")
        return v
    if spec.type == "str":
        if not isinstance(v, str):
            raise _Bad(f"must be a string, {got}")
        if spec.choices is not None and v not in spec.choices:
            hint = _suggest(v, spec.choices)
            raise _Bad(f"must be one of {', '.join(spec.choices)}, got {v!r}"
                       + (f"; did you mean {hint!r}?" if hint else ""))
        return v
    if spec.type in ("float", "int"):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            what = "an integer" if spec.type == "int" else "a number"
            extra = " (write numbers without quotes)" if isinstance(v, str) else ""
            raise _Bad(f"must be {what}, {got}{extra}")
        if isinstance(v, int) and abs(v) > (MAX_INT if spec.type == "int" else sys.float_info.max):
            shown = repr(v) if len(str(v)) <= 30 else f"an integer of {len(str(abs(v)))} digits"
            raise _Bad(f"must be finite and fit a 64-bit {'integer' if spec.type == 'int' else 'float'}, got {shown}")
        if not math.isfinite(v):
            raise _Bad(f"must be finite, got {v!r}")
        if spec.type == "int":
            if isinstance(v, float) and not v.is_integer():
                raise _Bad(f"must be an integer, got {v!r}")
            if abs(v) > MAX_INT:
                raise _Bad(f"must fit a 64-bit integer, got {v!r}")
            v = int(v)
        else:
            v = float(v)
        if not spec.in_range(v):
            raise _Bad(f"must {spec.range_text()}, got {v!r}")
        if spec.choices is not None and v not in spec.choices:
            raise _Bad(f"must be one of {', '.join(f'{c:g}' for c in spec.choices)}, got {v!r}")
        return v
    raise AssertionError(spec.type)  # pragma: no cover


def _check_value(path, sec, name, spec: Key, v):
    """Type- and range-check one value; returns it converted (int/float/list). ``*_list``: a list
    of at least ``spec.min_len`` entries, each checked like a scalar (the message names the entry)."""
    key = f"{sec}.{name}"
    got = f"got {v!r} ({type(v).__name__})"
    try:
        if spec.type.endswith("_list"):
            item = dataclasses.replace(spec, type=spec.type[:-5])
            noun = {"float": "numbers", "int": "integers", "str": "strings"}[item.type]
            if not isinstance(v, list) or len(v) < spec.min_len:
                least = "a non-empty list of" if spec.min_len == 1 else (
                    "a list of" if spec.min_len == 0 else f"a list of at least {spec.min_len}")
                raise _Bad(f"must be {least} {noun}, {got}")
            out = []
            for i, x in enumerate(v):
                try:
                    out.append(_scalar(item, x))
                except _Bad as e:
                    raise _Bad(f"entry {i + 1} of {len(v)}: {e}") from None
            return out
        if spec.type == "matrix3":
            ok = (isinstance(v, list) and len(v) == 3 and all(isinstance(r, list) and len(r) == 3 for r in v)
                  and all(isinstance(x, (int, float)) and not isinstance(x, bool) for r in v for x in r))
            if not ok:
                raise _Bad(f"must be a 3x3 nested list of numbers [[xx, xy, xz], [yx, yy, yz], [zx, zy, zz]], {got}")
            item = Key("float")
            for i, r in enumerate(v):
                for j, x in enumerate(r):
                    try:
                        _scalar(item, x)
                    except _Bad as e:
                        raise _Bad(f"must contain only finite numbers; row {i + 1}, column {j + 1}: {e}") from None
            return np.asarray(v, dtype=float).tolist()
        return _scalar(spec, v)
    except _Bad as e:
        raise _err(path, key, v, str(e)) from None


def _validate(cfg: dict, path, base: Path) -> Scene:
    if not isinstance(cfg, dict):
        raise _err(path, None, cfg, "a scene must be a table of sections")
    # -- sections -------------------------------------------------------------------------------
    for sec, body in cfg.items():
        if sec not in SCHEMA:
            hint = _suggest(sec, SCHEMA)
            raise _err(path, sec, body, f"unknown section [{sec}]"
                       + (f"; did you mean [{hint}]?" if hint else "")
                       + f" (sections: {', '.join(f'[{s}]' for s in SCHEMA)})")
        if not isinstance(body, dict):
            raise _err(path, sec, body, f"[{sec}] must be a table of keys, got {body!r}")
    scene = cfg.get("scene")
    if scene is None or "kind" not in scene:
        raise _err(path, "scene.kind", None, f"missing: every scene file needs [scene] kind = "
                   f"{' | '.join(repr(k) for k in KINDS)}")
    kind = _check_value(path, "scene", "kind", SCHEMA["scene"]["kind"], scene["kind"])
    # -- keys -----------------------------------------------------------------------------------
    out: dict[str, dict] = {}
    celsius_given = set()  # "section.key" of the temperatures given in degC
    for sec, body in cfg.items():
        if kind not in SECTION_KINDS[sec]:
            raise _err(path, sec, body, f"section [{sec}] is not used by a {kind} scene")
        schema = SCHEMA[sec]
        vals = {}
        for name, v in body.items():
            celsius = name.endswith("_C") and (sec, name[:-2]) in CELSIUS_KEYS
            if celsius:
                given, kelvin = name, name[:-2]
                if kelvin in body:
                    raise _err(path, f"{sec}.{name}", v, f"give either {sec}.{kelvin} [K] or {sec}.{name} "
                               f"[degC], not both")
                name = kelvin
            spec = schema.get(name)
            if spec is None:
                msg = unknown_key_message(sec, name, schema, SCHEMA)
                mine = [k for k, sp in schema.items() if kind in sp.kinds]
                raise _err(path, f"{sec}.{name}", v, msg + f" (keys of [{sec}] in a {kind} scene: "
                           f"{', '.join(mine) or 'none'})")
            if kind not in spec.kinds:
                users = sorted(spec.kinds)
                users = " and ".join(users) if len(users) < 3 else ", ".join(users[:-1]) + " and " + users[-1]
                raise _err(path, f"{sec}.{given if celsius else name}", v,
                           f"is not used by a {kind} scene (only by {users})")
            if celsius:
                c = _check_value(path, sec, given, Key("float"), v)
                v = c + CELSIUS_OFFSET
                celsius_given.add(f"{sec}.{name}")
                if not spec.in_range(v):
                    raise _err(path, f"{sec}.{given}", c, f"must {spec.range_text()} K, got {c!r} degC "
                               f"= {v:.6g} K")
            vals[name] = _check_value(path, sec, name, spec, v)
        out[sec] = vals
    for sec in SCHEMA:
        if kind in SECTION_KINDS[sec]:
            out.setdefault(sec, {})
    return _build(kind, out, path, base, celsius_given)


def _resolve(base: Path, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() else base / q


def _build(kind, cfg, path, base, celsius_given=frozenset()) -> Scene:
    """Cross-key checks, then the dem objects and keyword arguments."""
    from dem.simulation import ContactModel

    def fail(key, value, msg):
        return _err(path, key, value, msg)

    sc, mat, con, pk, pr, nu, op = (cfg.get(s, {}) for s in ("scene", "material", "contact", "packing",
                                                             "protocol", "numerics", "output"))
    # material and contact: the dem constructors check the ranges and name the key
    m_over = {k: v for k, v in mat.items() if k != "preset"}
    try:
        material = get_material(mat.get("preset", "NiAl"), **m_over)
    except (ValueError, KeyError) as e:
        msg = e.args[0] if e.args else str(e)
        key = next((f"material.{k}" for k in m_over if f"material.{k}" in str(msg)), None)
        raise SceneError(str(msg), path=path, key=key) from None
    sinter_kw = {"sintering_law": con.pop("sintering_law", SN_DEFAULT_LAW),
                 "neck_cap": con.pop("neck_cap", SN_DEFAULT_CAP)} if kind in SINTER else {}
    if kind in HP:
        sinter_kw["mass_conservation"] = bool(con.pop("mass_conservation", False))
    try:
        contact = ContactModel(**con)
    except ValueError as e:
        raise SceneError(str(e), path=path, key=next((f"contact.{k}" for k in con if f"contact.{k}" in str(e)),
                                                         None)) from None
    resolved = contact.resolved(material)
    threads = nu.get("threads")
    if threads is not None:
        import numba
        if threads > numba.config.NUMBA_NUM_THREADS:
            raise fail("numerics.threads", threads, f"must be <= {numba.config.NUMBA_NUM_THREADS} (the cores "
                       f"numba can use), got {threads}")
    if "every" in op and "particles" not in op:
        raise fail("output.every", op["every"], "is only used with output.particles (e.g. particles = \"vtu\")")
    common = {k: nu[k] for k in ("safety", "mass_scaling", "n_output") if k in nu}
    scene = Scene(kind, cfg, material, contact, {}, threads=threads, output=dict(op), path=path)

    if kind == "two_particle":
        scene.kwargs = {k: v for k, v in {**sc, **pr}.items() if k in ("radius", "mode", "max_strain",
                                                                        "n_samples", "impact_velocity")}
        scene.kwargs.update({k: nu[k] for k in ("safety", "settle_steps") if k in nu})
        mode = pr.get("mode", "displacement")
        if mode != "collision" and "impact_velocity" in pr:
            raise fail("protocol.impact_velocity", pr["impact_velocity"],
                       f"is only used with protocol.mode = 'collision' (mode is {mode!r})")
        if mode == "collision":
            for k in ("max_strain", "n_samples"):
                if k in pr:
                    raise fail(f"protocol.{k}", pr[k], "is not used with protocol.mode = 'collision'")
        if mode != "force" and "settle_steps" in nu:
            raise fail("numerics.settle_steps", nu["settle_steps"], "is only used with protocol.mode = 'force'")
        if "table" in op and op["table"] and mode == "collision":
            raise fail("output.table", True, "a collision has no force-penetration table; set it false")
        return scene

    if kind == "two_particle_sintering":
        T = pr.get("temperature", T_SINTER)
        _check_sintering_temperature(fail, material, "protocol.temperature", T, celsius_given)
        scene.kwargs = {"radius": sc.get("radius", 10e-6), "temperature": T, **sinter_kw,
                        **{k: pr[k] for k in ("load", "duration", "initial_overlap") if k in pr},
                        **{k: nu[k] for k in ("inertia_target", "mass_scaling", "chunk_steps", "n_output",
                                              "max_steps") if k in nu}}
        return scene

    # -- packings -------------------------------------------------------------------------------
    dist_default = "normal" if kind in DIES else "monodisperse"
    dist = pk.get("distribution", dist_default)
    for d, keys in DISTRIBUTIONS.items():
        for k in keys:
            if k in pk and d != dist:
                raise fail(f"packing.{k}", pk[k], f"is a parameter of distribution = {d!r}, but "
                           f"packing.distribution is {dist!r}")
    if dist == "histogram" and not ("bin_edges" in pk and "counts" in pk):
        raise fail("packing.bin_edges", pk.get("bin_edges"), "distribution = 'histogram' needs both "
                   "packing.bin_edges and packing.counts")
    if dist == "uniform" and not ("r_min" in pk and "r_max" in pk):
        raise fail("packing.r_min", pk.get("r_min"), "distribution = 'uniform' needs packing.r_min and "
                   "packing.r_max")
    dist_kw = {k: pk[k] for k in DISTRIBUTIONS[dist] if k in pk}
    n = sc.get("n_particles", 1751 if kind in DIES else 500)

    if kind in DIES:
        R = 0.5 * sc.get("die_diameter", 200e-6)
        if "file" in pk:
            extra = [k for k in pk if k != "file"]
            if extra:
                raise fail(f"packing.{extra[0]}", pk[extra[0]], "is a generation parameter; it cannot be "
                           "combined with packing.file (the packing is read, not generated)")
            if "packing" in op:
                raise fail("output.packing", op["packing"], "nothing is generated when packing.file is set")
            f = _resolve(base, pk["file"])
            if f.is_dir():
                raise fail("packing.file", pk["file"], f"{f} is a folder, not a saved packing (netCDF)")
            if not f.is_file():
                raise fail("packing.file", pk["file"], f"no such file: {f}")
            try:
                from dem.scenes import DiePacking
                with xr.open_dataset(f) as ds:
                    packing = DiePacking.from_dataset(ds.load())
            except Exception as e:  # noqa: BLE001 - any unreadable file is a scene error
                raise fail("packing.file", pk["file"], f"cannot read a die packing from {f}: {e}") from None
            if "n_particles" in sc and sc["n_particles"] != len(packing.radii):
                raise fail("scene.n_particles", sc["n_particles"], f"the packing file {f} holds "
                           f"{len(packing.radii)} particles")
            if "die_diameter" in sc and not math.isclose(sc["die_diameter"], 2 * packing.die_radius, rel_tol=1e-9):
                raise fail("scene.die_diameter", sc["die_diameter"], f"the packing file {f} has a die "
                           f"diameter of {2 * packing.die_radius!r} m")
            scene.packing_file = f
            scene.kwargs["packing"] = packing
        else:
            isf = pk.get("insertion_solid_fraction", 0.35)
            sw = pk.get("switch_fraction", 0.5)
            if sw <= isf:
                raise fail("packing.switch_fraction", sw, f"must exceed packing.insertion_solid_fraction ({isf})")
            radii = _trial_radii(path, n, dist, dist_kw, pk.get("seed", 0))
            if radii.max() > 0.25 * R:
                raise fail("scene.die_diameter", 2 * R, f"is too small for the largest particle (radius "
                           f"{radii.max():.3e} m must not exceed a quarter of the die radius)")
            fill = float(np.sum(4.0 / 3.0 * np.pi * radii**3) / (np.pi * R**2 * isf))  # dem.packing.height_for_fraction
            if fill < 2 * radii.max():
                raise fail("scene.die_diameter", 2 * R, f"is too large for {n} particles: their loose fill (solid "
                           f"fraction {isf:g}) would be {fill:.3e} m high, less than one particle diameter "
                           f"({2 * radii.max():.3e} m); use a smaller die or more particles")
            scene.packing_kw = {"n_particles": n, "die_diameter": 2 * R, "distribution": dist, **dist_kw,
                                **{k: pk[k] for k in ("seed", "insertion_solid_fraction", "settle_pressure",
                                                      "switch_fraction", "friction") if k in pk}}
            if "packing" in op:
                scene.save_packing = _resolve(base, op["packing"])
                why = unwritable(scene.save_packing)
                if why is not None:
                    raise fail("output.packing", op["packing"], f"{scene.save_packing}: {why}")
        if kind == "die":
            scene.kwargs.update({k: pr[k] for k in ("pressure", "loading_time") if k in pr})
            scene.kwargs.update(common)
            scene.kwargs.update({k: nu[k] for k in ("inertia_target", "expected_strain", "servo_band") if k in nu})
            return scene
        scene.kwargs["schedule"] = _hot_pressing_schedule(fail, material, pr, celsius_given)
        scene.kwargs.update(sinter_kw)
        scene.kwargs.update(common)
        scene.kwargs.update({k: nu[k] for k in ("inertia_target", "servo_band", "min_steps_per_stage",
                                                "chunk_steps", "rate_window", "mass_scaling_mode") if k in nu})
        if "die_expansion" in sc:
            scene.kwargs["die_expansion"] = sc["die_expansion"]
        return scene

    # periodic
    phi = pk.get("solid_fraction", 0.6)
    isf = pk.get("insertion_solid_fraction", 0.3)
    if isf >= phi:
        raise fail("packing.insertion_solid_fraction", isf, f"must be below packing.solid_fraction ({phi})")
    _trial_radii(path, n, dist, dist_kw, pk.get("seed", 0))
    comps = [k for k in pr if k.startswith("strain_rate_")]
    if "strain_rate" in pr and comps:
        raise fail(f"protocol.{comps[0]}", pr[comps[0]], "give protocol.strain_rate (3x3) or per-component "
                   "keys, not both")
    if "strain_rate" in pr:
        L = np.asarray(pr["strain_rate"], dtype=float)
    else:
        L = np.zeros((3, 3))
        ax = {"x": 0, "y": 1, "z": 2}
        for k in comps:
            i, j = (ax[c] for c in k[-2:])
            L[i, j] = L[j, i] = pr[k]  # a strain rate component: symmetric, no spin
    strain = pr.get("strain", 0.05)
    if strain > 0 and not np.any(L):
        raise fail("protocol.strain_rate", L.tolist(), f"is zero, so protocol.strain = {strain!r} is never "
                   "reached; give a nonzero strain rate (or strain = 0 for a relaxation)")
    scene.packing_kw = {k: pk[k] for k in ("insertion_solid_fraction", "strain_per_step", "relax_steps")
                        if k in pk}
    scene.packing_kw.update(dist_kw)
    scene.kwargs = {"n_particles": n, "distribution": dist, "solid_fraction": phi, "strain_rate": L,
                    "strain": strain, **common, **({"seed": pk["seed"]} if "seed" in pk else {})}
    return scene


def _check_sintering_temperature(fail, material, key, T, celsius_given):
    """``T`` [K] must lie in [T_switch, T_m): below the melting point and at or above the Maxwell
    switch temperature 0.5 T_m where the contacts start to sinter. The message names the key and
    the value as written (K, or degC for a ``_C`` key)."""
    if key in celsius_given:
        key, shown, unit = key + "_C", T - CELSIUS_OFFSET, "degC"
    else:
        shown, unit = T, "K"
    Tm, Ts = material.melting_point, material.T_switch
    if T >= Tm:
        raise fail(key, shown, f"must be below the melting point T_m = {Tm:g} K ({Tm - CELSIUS_OFFSET:g} degC; "
                   f"material.melting_point), got {shown!r} {unit}")
    if T < Ts:
        raise fail(key, shown, f"must be at least T_switch = 0.5 T_m = {Ts:g} K ({Ts - CELSIUS_OFFSET:g} degC), "
                   f"where the contacts start to sinter, got {shown!r} {unit}")


def _hot_pressing_schedule(fail, material, pr, celsius_given):
    """The five-stage :class:`dem.schedule.ProcessSchedule` of the [protocol] keys (SPEC 6)."""
    from dem.schedule import T_ROOM, ProcessSchedule
    T = pr.get("T_sinter", T_SINTER)
    _check_sintering_temperature(fail, material, "protocol.T_sinter", T, celsius_given)
    if T <= T_ROOM:  # only with a material whose 0.5 T_m lies below room temperature
        key = "protocol.T_sinter_C" if "protocol.T_sinter" in celsius_given else "protocol.T_sinter"
        raise fail(key, T, f"must exceed room temperature T_room = {T_ROOM} K, got {T!r} K")
    kw = {"pressure": pr.get("pressure", 30e6), "T_sinter": T, "hold": pr.get("hold", 1800.0),
          "loading_time": pr.get("loading_time", 60.0),
          "heating_rate": pr.get("heating_rate_K_per_min", 20.0) / 60.0,
          "cooling_rate": pr.get("cooling_rate_K_per_min", 20.0) / 60.0,
          "unloading_time": pr.get("unloading_time", 60.0)}
    try:
        return ProcessSchedule.hot_pressing(**kw)
    except ValueError as e:  # pragma: no cover - every key is range-checked above
        raise fail(None, None, f"protocol: cannot build the hot-pressing schedule: {e}") from None


def _trial_radii(path, n, dist, dist_kw, seed):
    """Draw the radii once now so that a bad distribution fails before any work."""
    from dem.packing import sample_radii
    try:
        return sample_radii(n, np.random.default_rng(seed), dist, **dist_kw)
    except ValueError as e:
        key = next((w.strip(".,:()'") for w in str(e).split() if w.startswith("packing.")), None)
        raise SceneError(str(e), path=path, key=key) from None


# ------------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------------
def _jsonable(cfg):
    return json.loads(json.dumps(cfg, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)))


def _probe(folder: Path):
    """Create and remove a file in ``folder``: the one sure test that it can be written (permission
    bits, read-only file systems, ACLs, quotas of zero); raises OSError."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".multisinter-probe-")
    os.close(fd)
    os.unlink(tmp)


def unwritable(target, folder: bool = False, create: bool = False) -> str | None:
    """Why the output location ``target`` could not be written, or ``None`` (:func:`check_writable`)."""
    t = Path(target)
    if create and not folder:  # a file whose missing folders are created
        if t.is_dir():
            return "is a folder; give a file name"
        anc = t.resolve().parent
        while not anc.exists():
            anc = anc.parent
        if not anc.is_dir():
            return f"{anc} is a file, not a folder"
        return unwritable(t.parent, folder=True)
    if folder:
        if t.exists() and not t.is_dir():
            return "exists and is not a folder"
        where = t.resolve() if t.exists() else t.resolve().parent
        while not where.exists():
            where = where.parent
        if not where.is_dir():
            return f"{where} is a file, not a folder"
    else:
        if t.is_dir():
            return "is a folder; give a file name"
        where = t.resolve().parent
        if not where.is_dir():
            anc = where
            while not anc.exists():
                anc = anc.parent
            return f"{anc} is a file, not a folder" if not anc.is_dir() else f"folder {where} does not exist"
    try:
        _probe(where)
    except OSError as e:
        return f"folder {where} is not writable ({e.strerror or e})"
    return None


def check_writable(target, option: str = "-o", *, folder: bool = False, create: bool = False, path=None) -> Path:
    """Refuse, before any work starts, an output location that could not be written; returns
    ``Path(target)``. ``folder=False``: ``target`` is a file to (re)place; its folder must exist
    (``create``: or is created) and be writable and ``target`` must not be a folder.
    ``folder=True``: ``target`` is a folder that is created with its missing parents (``mkdir -p``);
    it, or else its nearest existing ancestor, must be a writable folder (a file in the way is
    refused). Nothing is left behind: writability is probed with a file removed at once. The
    SceneError names ``option`` and ``target`` as given."""
    why = unwritable(target, folder, create)
    if why is not None:
        raise SceneError(f"{option} {target}: {why}", path=path, key=option, value=str(target))
    return Path(target)


def run_scene(source, progress: bool = True, overrides: dict | None = None,
              threads: int | None = None, particles=None, checkpoint=None,
              checkpoint_every: int | None = None) -> xr.Dataset:
    """Validate a scene (path, dict or :class:`Scene`) and run it; returns the scene's dataset with
    the validated configuration in ``attrs["scene_config"]`` (JSON) and the file in
    ``attrs["scene_file"]``. ``overrides``: nested dict merged over the file (``None`` removes a key).
    ``checkpoint``: a netCDF path for the scene function's checkpoints (hot_pressing only; a file
    that exists is resumed from, bit for bit), written every ``checkpoint_every`` records.
    ``threads``: numba threads for this run (default: ``numerics.threads`` or unchanged).
    ``particles``: the base name ``OUT`` of the particle output the scene's ``output.particles``
    asks for (``OUT_particles.pvd``, ``OUT_particles/``; :mod:`dem.particle_output`); required then,
    and refused otherwise."""
    scene = source if isinstance(source, Scene) else load_scene(source, overrides)
    if isinstance(source, Scene) and overrides:
        raise TypeError("overrides apply to a file or dict, not to an already validated Scene")
    ck_kw = {}  # checkpoints: only the scene functions that take them (dem.scenes.hot_pressing)
    if checkpoint is not None or checkpoint_every is not None:
        if scene.kind not in HP:
            raise SceneError(f"a {scene.kind} scene has no checkpoints (only {', '.join(sorted(HP))} "
                             "scenes do)", path=scene.path, key="scene.kind", value=scene.kind)
        if checkpoint is None:
            raise SceneError("checkpoint_every is given without a checkpoint file", path=scene.path)
        ck_kw["checkpoint"] = str(checkpoint)
        if checkpoint_every is not None:
            ck_kw["checkpoint_every"] = int(checkpoint_every)
    from dem import scenes as S
    from dem.particle_output import ParticleOutput

    fmt = scene.output.get("particles")
    if fmt is not None and particles is None:
        raise SceneError("output.particles is set: give the base name of the particle files (run_scene(..., "
                         "particles='results/run'); multisinter run uses OUT of -o OUT.nc)", path=scene.path,
                         key="output.particles", value=fmt)
    if fmt is None and particles is not None:
        raise SceneError(f"particles={str(particles)!r}: the scene does not ask for particle output (set "
                         "output.particles = \"vtu\")", path=scene.path, key="output.particles")
    writer = None
    if fmt is not None:
        try:
            writer = ParticleOutput(particles, every=scene.output.get("every", 1), fmt=fmt)
        except ValueError as e:
            raise SceneError(str(e), path=scene.path, key="output.particles", value=fmt) from None

    n_threads = threads or scene.threads
    old = None
    if n_threads:
        import numba
        old = numba.get_num_threads()
        numba.set_num_threads(int(n_threads))
    try:
        kw = dict(scene.kwargs)
        if writer is not None:
            kw["particle_output"] = writer
        if scene.kind == "two_particle":
            ds = S.two_particle(scene.material, scene.contact, progress=progress, **kw)
        elif scene.kind == "two_particle_sintering":
            ds = S.two_particle_sintering(scene.material, scene.contact, **kw)
        elif scene.kind in DIES:
            if "packing" not in kw:
                pk = S.generate_die_packing(material=scene.material, progress=progress, **scene.packing_kw)
                if scene.save_packing is not None:
                    write_atomic(scene.save_packing, lambda tmp: pk.to_dataset().to_netcdf(tmp))
                kw["packing"] = pk
            run = S.die if scene.kind == "die" else S.hot_pressing
            ds = run(material=scene.material, contact=scene.contact, progress=progress, **kw, **ck_kw)
        else:
            ds = S.periodic(scene.material, scene.contact, progress=progress, packing_kw=scene.packing_kw, **kw)
    except ValueError as e:
        # what only the run can find out (a random insertion that does not fit, say) is still a
        # problem of the scene's values: report it the same way
        raise SceneError(f"during the run: {e}", path=scene.path) from e
    finally:
        if old is not None:
            import numba
            numba.set_num_threads(old)
    ds.attrs["scene_file"] = str(scene.path) if scene.path else ""
    ds.attrs["scene_config"] = json.dumps(_jsonable(scene.config), sort_keys=True)
    if "description" in scene.config.get("scene", {}):
        ds.attrs["description"] = scene.config["scene"]["description"]
    if scene.packing_file is not None:
        ds.attrs["packing_file"] = str(scene.packing_file)
    if writer is not None:
        ds.attrs["particle_output"] = str(writer.pvd)
    return ds


__all__ = ["SceneError", "Scene", "SCHEMA", "load_scene", "run_scene", "read_toml", "read_text_file",
           "parse_toml", "deep_merge", "write_atomic", "check_writable", "MAX_PARTICLES", "MAX_RECORDS"]
