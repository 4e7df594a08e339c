"""Scene files: TOML in, a validated scene out, then a run that returns an ``xarray.Dataset``.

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
parameters of the registered scenes: :data:`SCHEMA` is built from their parameter dataclasses
(type, bounds, doc; :func:`build_schema`), a key is used by the kinds whose parameters declare it,
and its default is the dataclass field's. A scene's own rules between keys and its keyword
arguments come from its ``from_file`` (:class:`FileValues`); :func:`run_scene` runs it through the
registry.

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

from multisinter.dem.atomic import write_atomic  # noqa: F401 (one atomic write for the package; re-exported)
from multisinter.dem.material import PRESETS, Material, get_material
from multisinter.dem.particle_output import FORMATS as PARTICLE_FORMATS
from multisinter.dem.scenes import (
    DISTRIBUTIONS,
    MAX_PARTICLES,
    MAX_RECORDS,
    SCENES,
    DiePackingParams,
)
from multisinter.dem.scenes._params import in_range, range_text
from multisinter.dem.scenes._params import specs as param_specs

KINDS = tuple(SCENES)  # the registered scenes (dem.scenes.SCENES), in registry order
ALL = frozenset(KINDS)
CHECKPOINT_KINDS = frozenset(
    k for k, sc in SCENES.items() if sc.checkpoints
)  # run_scene(checkpoint=...)
DIES = frozenset(
    k for k, sc in SCENES.items() if sc.packing is DiePackingParams
)  # packing.file, output.packing
COMPONENTS = (
    "xx",
    "yy",
    "zz",
    "xy",
    "xz",
    "yz",
)  # the keys name_xx ... of a 3x3 (matrix3) parameter
CELSIUS_OFFSET = 273.15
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
        return range_text(vars(self))

    def in_range(self, v):
        return in_range(vars(self), v)


_MATERIAL_KEYS = {"preset": Key("str", choices=tuple(sorted(PRESETS)), doc="material preset")}
for _f in fields(Material):
    # ranges are checked by Material itself (its ValueError names material.<key>)
    _MATERIAL_KEYS[_f.name] = Key(
        "str" if _f.name == "name" else "float", doc=f"Material.{_f.name}"
    )
# dem.simulation.ContactModel (every scene); the other [contact] keys are scene parameters
CONTACT_KEYS = {
    "elastic": Key("str", choices=("hertz", "linear"), doc="Hertz (Eq. 5) or linear (Eqs. 2-3)"),
    "friction": Key("float", lo=0.0, lo_open=False, doc="Coulomb coefficient (default: material)"),
    "damping_ratio": Key("float", lo=0.0, lo_open=False, doc="xi of Eq. 9 (default: material)"),
    "rotation": Key("bool", doc="particle rotation (default: on when friction > 0)"),
}
SECTIONS = ("scene", "material", "contact", "packing", "protocol", "numerics", "output")


def scene_parameters(kind) -> list[tuple[str, str, type]]:
    """``[(section, field name, parameter class), ...]``: the scene-file keys of the parameters of
    the scene ``kind`` (its parameter class and its packing's), in declaration order."""
    sc = SCENES[kind]
    out = []
    for cls in (sc.params, sc.packing):
        if cls is not None:
            out += [
                (m["section"], name, cls) for name, m in param_specs(cls).items() if m["section"]
            ]
    return out


def _param_key(m: dict, kinds) -> Key:
    units = m["units"]
    doc = m["key_doc"] or (f"{m['doc']} [{units}]" if units not in ("", "1") else m["doc"])
    return Key(
        m["type"],
        frozenset(kinds),
        lo=m["lo"],
        hi=m["hi"],
        lo_open=m["lo_open"],
        hi_open=m["hi_open"],
        choices=m["choices"],
        doc=doc,
        min_len=m["min_len"],
    )


def build_schema() -> dict[str, dict[str, Key]]:
    """The scene-file schema: the keys every scene has (kind, material, contact model, threads,
    output) and the parameters of the registered scenes (:data:`dem.scenes.SCENES`), each key used
    by the kinds that declare it. A parameter declared by several scenes must have one type and
    range; its doc is the first scene's."""
    kinds_now = tuple(SCENES)
    schema: dict[str, dict[str, Key]] = {sec: {} for sec in SECTIONS}
    schema["scene"] = {
        "kind": Key("str", choices=kinds_now, doc=" | ".join(kinds_now)),
        "description": Key("str", doc="free text, copied to the dataset"),
    }
    schema["material"] = _MATERIAL_KEYS
    schema["contact"] = dict(CONTACT_KEYS)
    users: dict[tuple, list] = {}
    first: dict[tuple, dict] = {}
    for kind in kinds_now:
        for sec, name, cls in scene_parameters(kind):
            m = param_specs(cls)[name]
            if (sec, name) in first:
                f = first[(sec, name)]
                same = ("type", "lo", "hi", "lo_open", "hi_open", "choices", "min_len")
                if any(f[k] != m[k] for k in same):

                    def text(x):
                        return (
                            f"{x['type']}"
                            + (f" that must {range_text(x)}" if range_text(x) else "")
                            + (
                                f" among {', '.join(map(str, x['choices']))}"
                                if x["choices"]
                                else ""
                            )
                        )

                    raise TypeError(
                        f"{sec}.{name}: {cls.__name__} declares it as {text(m)}, the "
                        f"{users[(sec, name)][0]} scene as {text(f)}; one key has one type and "
                        "range "
                        "(use the shared declaration of dem.scenes.common_params, or another name)"
                    )
            else:
                first[(sec, name)] = m
            users.setdefault((sec, name), []).append(kind)
    for (sec, name), kinds in users.items():
        key = _param_key(first[(sec, name)], kinds)
        other = {}  # the docs of the other scenes that declare it, where they say something else
        for kind in kinds[1:]:
            m = next(
                param_specs(cls)[n]
                for s_, n, cls in scene_parameters(kind)
                if (s_, n) == (sec, name)
            )
            if m["doc"] != first[(sec, name)]["doc"] and m["doc"] not in other.values():
                other[kind] = m["doc"]
        if other:
            key = dataclasses.replace(
                key, doc=key.doc + "".join(f"; {k}: {d}" for k, d in other.items())
            )
        schema[sec][name] = key
        if key.type == "matrix3":  # its components as keys of their own (symmetric, no spin)
            for c in COMPONENTS:
                schema[sec][f"{name}_{c}"] = Key(
                    "float", key.kinds, doc=f"{name} component {c} [{first[(sec, name)]['units']}]"
                )
    if DIES:
        schema["packing"]["file"] = Key(
            "str", DIES, doc="a saved DiePacking (netCDF) instead of generating one"
        )
    schema["numerics"]["threads"] = Key("int", lo=1, lo_open=False, doc="numba threads")
    schema["output"] = {
        "plot": Key("bool", doc="write a PNG plot beside the netCDF"),
        "table": Key("bool", doc="write a CSV table beside the netCDF"),
        **(
            {"packing": Key("str", DIES, doc="save the generated die packing to this netCDF file")}
            if DIES
            else {}
        ),
        "particles": Key(
            "str",
            choices=PARTICLE_FORMATS,
            doc="write the particles, contacts and walls for ParaView: OUT_particles.pvd and "
            "OUT_particles/*.vtu beside OUT.nc (dem.particle_output)",
        ),
        "every": Key(
            "int",
            lo=1,
            lo_open=False,
            hi=MAX_RECORDS,
            hi_open=False,
            doc="with particles: write every N-th record (and always the first state and the last "
            "record)",
        ),
    }
    return schema


SCHEMA: dict[str, dict[str, Key]] = build_schema()
# a section is used by the kinds that have a key in it (material, contact, output: every kind)
SECTION_KINDS = {
    sec: ALL
    if sec in ("scene", "material", "contact", "protocol", "numerics", "output")
    else frozenset().union(*(k.kinds for k in keys.values()))
    for sec, keys in SCHEMA.items()
}
# keys of temperatures [K]; key_C is the same temperature in degC: material.melting_point and every
# scene parameter in K
CELSIUS_KEYS = {("material", "melting_point")} | {
    (sec, name)
    for kind in KINDS
    for sec, name, cls in scene_parameters(kind)
    if param_specs(cls)[name]["units"] == "K"
}
TABLE_DEFAULT = frozenset(
    k for k, sc in SCENES.items() if sc.table_default
)  # output.table if absent


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, float):
        return repr(v)
    return str(v)


def example_file(kind: str) -> str:
    """A commented scene file of the scene ``kind``: every key it takes, commented out at its
    default with its doc (uncomment a line to change it); the [material], [contact] and [output]
    keys every scene has are named in comments.

    Parameters
    ----------
    kind : str
        A registered scene (:data:`dem.scenes.SCENES`).

    Returns
    -------
    str
        TOML text; it loads as it is where the defaults make a scene (a periodic cell needs a
        strain rate).
    """
    entry = SCENES[kind]
    lines = [f"# {entry.doc}", "[scene]", f"kind = {json.dumps(kind)}"]
    by_section: dict[str, list] = {}
    for sec, name, cls in scene_parameters(kind):
        by_section.setdefault(sec, []).append((name, cls))
    for sec in SECTIONS:
        if kind not in SECTION_KINDS[sec]:
            continue
        if sec != "scene":
            lines += ["", f"[{sec}]"]
        if sec == "material":
            lines.append(
                'preset = "NiAl"                # or file = "material.toml"; override any Material '
                "field here"
            )
        elif sec == "contact":
            lines.append(
                '# elastic = "hertz"            # hertz (Eq. 5) | linear (Eqs. 2-3); friction, '
                "damping_ratio, "
                "rotation: the material's"
            )
        elif sec == "output":
            lines.append('# plot = true, table = true, particles = "vtu", every = 1')
        for name, cls in by_section.get(sec, []):
            d = next(f.default for f in fields(cls) if f.name == name)
            m = param_specs(cls)[name]
            text = f"# {name} = {_toml_value(d)}" if d is not None else f"# {name} ="
            lines.append(f"{text:<30} # {_param_key(m, [kind]).doc}")
    return "\n".join(lines) + "\n"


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
    """``over`` merged into a copy of ``base``, tables recursively; a value ``None`` removes the
    key."""
    out = copy.deepcopy(base)
    for k, v in (over or {}).items():
        if v is None:
            out.pop(k, None)
        elif isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = copy.deepcopy(v)
    return out


def read_text_file(
    path, what: str = "scene file", limit: int = MAX_FILE_BYTES, fmt: str = "TOML"
) -> str:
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
        raise SceneError(
            f"is larger than {limit // 2**20} MiB; a {what} is a small text file", path=path
        )
    if b"\0" in data:
        raise SceneError(
            f"is a binary file (it contains NUL bytes), not a {what} ({fmt} text)", path=path
        )
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise SceneError(
            f"is not UTF-8 text (byte 0x{data[e.start]:02x} at offset {e.start}); a {what} is "
            f"{fmt} text in UTF-8",
            path=path,
        ) from None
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
            raise SceneError(
                f"{key}: is given twice (again at line {line}); give each key once",
                path=path,
                key=key,
            ) from None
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
    """``(section.key, line)`` of the key or table a TOML error says is defined twice, else
    ``None``."""
    import re

    if not ("Cannot overwrite a value" in message or "twice" in message or "Duplicate" in message):
        return None
    lines = text.splitlines()
    m = re.search(r"at line (\d+)", message)
    n = (
        int(m.group(1))
        if m
        else max((i + 1 for i, ln in enumerate(lines) if ln.strip()), default=0)
    )
    if not 1 <= n <= len(lines):
        return None
    header: list = []
    for ln in lines[: n - 1]:  # the table the line belongs to: the last header above it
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
    return _validate(cfg, path, base)


def material_file_table(file, base, key="material.file", path=None) -> dict:
    """The ``[material]`` table (preset and overrides) of a material file, e.g. the
    ``material.toml``
    that ``multisinter calibrate`` writes; ``file`` relative to the folder ``base``. The file must
    exist, be TOML with a ``[material]`` table and not name another file; its values are checked
    where the table is used, like those of a ``[material]`` section."""
    if not isinstance(file, str) or not file.strip():
        raise SceneError(
            f"{key}: must be the path of a material file, got {file!r}",
            path=path,
            key=key,
            value=file,
        )
    p = _resolve(Path(base), file)
    if not p.is_file():
        raise SceneError(f"{key}: no such material file {p}", path=path, key=key, value=file)
    cfg = parse_toml(read_text_file(p, "material file"), p)
    mat = cfg.get("material")
    if not isinstance(mat, dict):
        raise SceneError(
            f"{key}: the material file {p} has no [material] table", path=path, key=key, value=file
        )
    if "file" in mat:
        raise SceneError(
            "material.file: a material file cannot name another material file",
            path=p,
            key="material.file",
            value=mat["file"],
        )
    return dict(mat)


def resolve_material_file(cfg: dict, path=None, base=None) -> dict:
    """``cfg`` with ``[material] file = ...`` replaced by that file's table; the keys given beside
    ``file`` override the file's. ``base``: the folder relative paths start from (default: that of
    ``path``, else the current one)."""
    mat = cfg.get("material")
    if not isinstance(mat, dict) or "file" not in mat:
        return cfg
    base = (
        base
        if base is not None
        else (Path(path).resolve().parent if path is not None else Path.cwd())
    )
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
            raise _Bad(
                f"must be one of {', '.join(spec.choices)}, got {v!r}"
                + (f"; did you mean {hint!r}?" if hint else "")
            )
        return v
    if spec.type in ("float", "int"):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            what = "an integer" if spec.type == "int" else "a number"
            extra = " (write numbers without quotes)" if isinstance(v, str) else ""
            raise _Bad(f"must be {what}, {got}{extra}")
        if isinstance(v, int) and abs(v) > (MAX_INT if spec.type == "int" else sys.float_info.max):
            shown = repr(v) if len(str(v)) <= 30 else f"an integer of {len(str(abs(v)))} digits"
            raise _Bad(
                f"must be finite and fit a 64-bit {'integer' if spec.type == 'int' else 'float'}, "
                f"got {shown}"
            )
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
    of at least ``spec.min_len`` entries, each checked like a scalar (the message names the
    entry)."""
    key = f"{sec}.{name}"
    got = f"got {v!r} ({type(v).__name__})"
    try:
        if spec.type.endswith("_list"):
            item = dataclasses.replace(spec, type=spec.type[:-5])
            noun = {"float": "numbers", "int": "integers", "str": "strings"}[item.type]
            if not isinstance(v, list) or len(v) < spec.min_len:
                least = (
                    "a non-empty list of"
                    if spec.min_len == 1
                    else (
                        "a list of" if spec.min_len == 0 else f"a list of at least {spec.min_len}"
                    )
                )
                raise _Bad(f"must be {least} {noun}, {got}")
            out = []
            for i, x in enumerate(v):
                try:
                    out.append(_scalar(item, x))
                except _Bad as e:
                    raise _Bad(f"entry {i + 1} of {len(v)}: {e}") from None
            return out
        if spec.type == "matrix3":
            ok = (
                isinstance(v, list)
                and len(v) == 3
                and all(isinstance(r, list) and len(r) == 3 for r in v)
                and all(
                    isinstance(x, (int, float)) and not isinstance(x, bool) for r in v for x in r
                )
            )
            if not ok:
                raise _Bad(
                    "must be a 3x3 nested list of numbers [[xx, xy, xz], [yx, yy, yz], [zx, zy, "
                    f"zz]], {got}"
                )
            item = Key("float")
            for i, r in enumerate(v):
                for j, x in enumerate(r):
                    try:
                        _scalar(item, x)
                    except _Bad as e:
                        raise _Bad(
                            f"must contain only finite numbers; row {i + 1}, column {j + 1}: {e}"
                        ) from None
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
            raise _err(
                path,
                sec,
                body,
                f"unknown section [{sec}]"
                + (f"; did you mean [{hint}]?" if hint else "")
                + f" (sections: {', '.join(f'[{s}]' for s in SCHEMA)})",
            )
        if not isinstance(body, dict):
            raise _err(path, sec, body, f"[{sec}] must be a table of keys, got {body!r}")
    scene = cfg.get("scene")
    if scene is None or "kind" not in scene:
        raise _err(
            path,
            "scene.kind",
            None,
            f"missing: every scene file needs [scene] kind = {' | '.join(repr(k) for k in KINDS)}",
        )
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
                    raise _err(
                        path,
                        f"{sec}.{name}",
                        v,
                        f"give either {sec}.{kelvin} [K] or {sec}.{name} [degC], not both",
                    )
                name = kelvin
            spec = schema.get(name)
            if spec is None:
                msg = unknown_key_message(sec, name, schema, SCHEMA)
                mine = [k for k, sp in schema.items() if kind in sp.kinds]
                raise _err(
                    path,
                    f"{sec}.{name}",
                    v,
                    msg + f" (keys of [{sec}] in a {kind} scene: {', '.join(mine) or 'none'})",
                )
            if kind not in spec.kinds:
                users = sorted(spec.kinds)
                users = (
                    " and ".join(users)
                    if len(users) < 3
                    else ", ".join(users[:-1]) + " and " + users[-1]
                )
                raise _err(
                    path,
                    f"{sec}.{given if celsius else name}",
                    v,
                    f"is not used by a {kind} scene (only by {users})",
                )
            if celsius:
                c = _check_value(path, sec, given, Key("float"), v)
                v = c + CELSIUS_OFFSET
                celsius_given.add(f"{sec}.{name}")
                if not spec.in_range(v):
                    raise _err(
                        path,
                        f"{sec}.{given}",
                        c,
                        f"must {spec.range_text()} K, got {c!r} degC = {v:.6g} K",
                    )
            vals[name] = _check_value(path, sec, name, spec, v)
        out[sec] = vals
    for sec in SCHEMA:
        if kind in SECTION_KINDS[sec]:
            out.setdefault(sec, {})
    return _build(kind, out, path, base, celsius_given)


def _resolve(base: Path, p: str) -> Path:
    q = Path(p).expanduser()
    return q if q.is_absolute() else base / q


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
        return _err(self.path, key, value, msg)

    def resolve(self, p) -> Path:
        """A path of the file, relative to its folder."""
        return _resolve(self.base, p)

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
        (:func:`_check_sintering_temperature`)."""
        _check_sintering_temperature(self.fail, self.material, key, T, self.celsius_given)


def _build(kind, cfg, path, base, celsius_given=frozenset()) -> Scene:
    """The material and contact model, then the scene's own rules and keyword arguments (its
    ``from_file``, :data:`dem.scenes.SCENES`)."""
    from multisinter.dem.simulation import ContactModel

    def fail(key, value, msg):
        return _err(path, key, value, msg)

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
        import numba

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
        raise fail(
            key,
            shown,
            f"must be below the melting point T_m = {Tm:g} K ({Tm - CELSIUS_OFFSET:g} degC; "
            f"material.melting_point), got {shown!r} {unit}",
        )
    if T < Ts:
        raise fail(
            key,
            shown,
            f"must be at least T_switch = 0.5 T_m = {Ts:g} K ({Ts - CELSIUS_OFFSET:g} degC), "
            f"where the contacts start to sinter, got {shown!r} {unit}",
        )


def _trial_radii(path, n, dist, dist_kw, seed):
    """Draw the radii once now so that a bad distribution fails before any work."""
    from multisinter.dem.packing import sample_radii

    try:
        return sample_radii(n, np.random.default_rng(seed), dist, **dist_kw)
    except ValueError as e:
        key = next((w.strip(".,:()'") for w in str(e).split() if w.startswith("packing.")), None)
        raise SceneError(str(e), path=path, key=key) from None


# ------------------------------------------------------------------------------------------------
# running
# ------------------------------------------------------------------------------------------------
def _jsonable(cfg):
    return json.loads(
        json.dumps(cfg, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    )


def _probe(folder: Path):
    """Create and remove a file in ``folder``: the one sure test that it can be written (permission
    bits, read-only file systems, ACLs, quotas of zero); raises OSError."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=".multisinter-probe-")
    os.close(fd)
    os.unlink(tmp)


def unwritable(target, folder: bool = False, create: bool = False) -> str | None:
    """Why the output location ``target`` could not be written, or ``None``
    (:func:`check_writable`)."""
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
            return (
                f"{anc} is a file, not a folder"
                if not anc.is_dir()
                else f"folder {where} does not exist"
            )
    try:
        _probe(where)
    except OSError as e:
        return f"folder {where} is not writable ({e.strerror or e})"
    return None


def check_writable(
    target, option: str = "-o", *, folder: bool = False, create: bool = False, path=None
) -> Path:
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


def run_scene(
    source,
    progress: bool = True,
    overrides: dict | None = None,
    threads: int | None = None,
    particles=None,
    checkpoint=None,
    checkpoint_every: int | None = None,
) -> xr.Dataset:
    """Validate a scene (path, dict or :class:`Scene`) and run it; returns the scene's dataset with
    the validated configuration in ``attrs["scene_config"]`` (JSON) and the file in
    ``attrs["scene_file"]``. ``overrides``: nested dict merged over the file (``None`` removes a
    key).
    ``checkpoint``: a netCDF path for the scene function's checkpoints (hot_pressing only; a file
    that exists is resumed from, bit for bit), written every ``checkpoint_every`` records.
    ``threads``: numba threads for this run (default: ``numerics.threads`` or unchanged).
    ``particles``: the base name ``OUT`` of the particle output the scene's ``output.particles``
    asks for (``OUT_particles.pvd``, ``OUT_particles/``; :mod:`dem.particle_output`); required then,
    and refused otherwise."""
    scene = source if isinstance(source, Scene) else load_scene(source, overrides)
    if isinstance(source, Scene) and overrides:
        raise TypeError("overrides apply to a file or dict, not to an already validated Scene")
    entry = SCENES[scene.kind]
    ck_kw = {}  # checkpoints: only the scenes that take them (dem.scenes.hot_pressing)
    if checkpoint is not None or checkpoint_every is not None:
        if not entry.checkpoints:
            raise SceneError(
                f"a {scene.kind} scene has no checkpoints (only "
                f"{', '.join(sorted(CHECKPOINT_KINDS))} "
                "scenes do)",
                path=scene.path,
                key="scene.kind",
                value=scene.kind,
            )
        if checkpoint is None:
            raise SceneError("checkpoint_every is given without a checkpoint file", path=scene.path)
        ck_kw["checkpoint"] = str(checkpoint)
        if checkpoint_every is not None:
            ck_kw["checkpoint_every"] = int(checkpoint_every)
    from multisinter.dem import scenes as S
    from multisinter.dem.particle_output import ParticleOutput

    fmt = scene.output.get("particles")
    if fmt is not None and particles is None:
        raise SceneError(
            "output.particles is set: give the base name of the particle files (run_scene(..., "
            "particles='results/run'); multisinter run uses OUT of -o OUT.nc)",
            path=scene.path,
            key="output.particles",
            value=fmt,
        )
    if fmt is None and particles is not None:
        raise SceneError(
            f"particles={str(particles)!r}: the scene does not ask for particle output (set "
            'output.particles = "vtu")',
            path=scene.path,
            key="output.particles",
        )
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
        if scene.packing_kw is not None:
            if (
                entry.packing is DiePackingParams
            ):  # generated here, so that output.packing can save it
                pk = S.generate_die_packing(
                    material=scene.material, progress=progress, **scene.packing_kw
                )
                if scene.save_packing is not None:
                    write_atomic(scene.save_packing, lambda tmp: pk.to_dataset().to_netcdf(tmp))
                kw["packing"] = pk
            else:
                kw["packing_kw"] = scene.packing_kw
        ds = entry.call(scene.material, scene.contact, progress=progress, **kw, **ck_kw)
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


__all__ = [
    "SceneError",
    "Scene",
    "SCHEMA",
    "FileValues",
    "build_schema",
    "example_file",
    "load_scene",
    "run_scene",
    "read_toml",
    "read_text_file",
    "parse_toml",
    "deep_merge",
    "write_atomic",
    "check_writable",
    "MAX_PARTICLES",
    "MAX_RECORDS",
]
