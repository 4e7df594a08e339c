"""The scene-file schema and the checks of its values.

:data:`SCHEMA` (section -> key -> :class:`Key`) is built from the parameter dataclasses of the
registered scenes (:data:`dem.scenes.SCENES`; :func:`build_schema`): the keys every scene has
(kind, material, contact model, threads, output) and each scene's parameters (type, bounds, doc),
a key used by the kinds whose parameters declare it, its default the dataclass field's.
:func:`example_file` writes a commented scene file of a kind from it.

:func:`check_value` checks one value against its :class:`Key`, :func:`validate_scene` a whole
scene configuration against the schema (sections, keys, the kind that uses them, ``_C`` keys in
degC). Every problem is a :class:`~workflows.errors.SceneError` naming the ``section.key`` and the
value, with the closest valid name for a misspelt one (:func:`suggest`,
:func:`unknown_key_message`). The rules of values, shared with workflow files
(:mod:`workflows.workflow`):

- numbers are finite (``nan``, ``inf`` and integers beyond float range are refused), also inside
  lists (``packing.bin_edges``, ``protocol.strain_rate``: the message names the entry); integers
  fit a 64-bit integer (the kernels' type);
- a key that exists but is not used by the scene's kind (``protocol.pressure`` in a two-particle
  scene) is an error: a silently ignored key is a wrong result nobody notices;
- a sintering temperature lies in [T_switch, T_m) of the material
  (:func:`check_sintering_temperature`).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import sys
from dataclasses import dataclass, fields

import numpy as np

from multisinter.dem.material import PRESETS, Material
from multisinter.dem.particle_output import FORMATS as PARTICLE_FORMATS
from multisinter.dem.scenes import MAX_RECORDS, SCENES, DiePackingParams
from multisinter.dem.scenes._params import in_range, range_text
from multisinter.dem.scenes._params import specs as param_specs

from .errors import scene_error

__all__ = [
    "Key",
    "SCHEMA",
    "build_schema",
    "scene_parameters",
    "example_file",
    "suggest",
    "unknown_key_message",
    "check_value",
    "validate_scene",
    "check_sintering_temperature",
]

KINDS = tuple(SCENES)  # the registered scenes (dem.scenes.SCENES), in registry order
ALL = frozenset(KINDS)
# the kinds of run_scene(checkpoint=...)
CHECKPOINT_KINDS = frozenset(k for k, sc in SCENES.items() if sc.checkpoints)
# the kinds with a die packing: packing.file, output.packing
DIES = frozenset(k for k, sc in SCENES.items() if sc.packing is DiePackingParams)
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


def suggest(name, candidates):
    """The closest of ``candidates`` to a misspelt ``name`` (difflib ratio >= 0.6), or ``None``."""
    close = difflib.get_close_matches(name, list(candidates), n=1, cutoff=0.6)
    return close[0] if close else None


def unknown_key_message(sec, name, candidates, sections):
    """``unknown key 'name' in [sec]``, with the closest of ``candidates`` or, failing that, the
    first other section of ``sections`` (a mapping section -> keys) that has the key."""
    hint = suggest(name, candidates)
    elsewhere = [s for s in sections if s != sec and name in sections[s]]
    msg = f"unknown key {name!r} in [{sec}]"
    if hint:
        msg += f"; did you mean {sec}.{hint}?"
    elif elsewhere:
        msg += f"; did you mean {elsewhere[0]}.{name}?"
    return msg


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
            hint = suggest(v, spec.choices)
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


def check_value(path, sec, name, spec: Key, v):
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
        raise scene_error(path, key, v, str(e)) from None


def validate_scene(cfg: dict, path) -> tuple[str, dict, set]:
    """``(kind, sections, celsius_given)`` of a scene configuration checked against
    :data:`SCHEMA`: every section and key known and used by the kind, every value checked
    (:func:`check_value`), ``key_C`` temperatures converted to K; ``sections`` has every section
    of the kind (empty where not given), ``celsius_given`` the ``section.key`` given in degC.
    ``path``: the file, for the messages."""
    if not isinstance(cfg, dict):
        raise scene_error(path, None, cfg, "a scene must be a table of sections")
    # -- sections -------------------------------------------------------------------------------
    for sec, body in cfg.items():
        if sec not in SCHEMA:
            hint = suggest(sec, SCHEMA)
            raise scene_error(
                path,
                sec,
                body,
                f"unknown section [{sec}]"
                + (f"; did you mean [{hint}]?" if hint else "")
                + f" (sections: {', '.join(f'[{s}]' for s in SCHEMA)})",
            )
        if not isinstance(body, dict):
            raise scene_error(path, sec, body, f"[{sec}] must be a table of keys, got {body!r}")
    scene = cfg.get("scene")
    if scene is None or "kind" not in scene:
        raise scene_error(
            path,
            "scene.kind",
            None,
            f"missing: every scene file needs [scene] kind = {' | '.join(repr(k) for k in KINDS)}",
        )
    kind = check_value(path, "scene", "kind", SCHEMA["scene"]["kind"], scene["kind"])
    # -- keys -----------------------------------------------------------------------------------
    out: dict[str, dict] = {}
    celsius_given = set()  # "section.key" of the temperatures given in degC
    for sec, body in cfg.items():
        if kind not in SECTION_KINDS[sec]:
            raise scene_error(path, sec, body, f"section [{sec}] is not used by a {kind} scene")
        schema = SCHEMA[sec]
        vals = {}
        for name, v in body.items():
            celsius = name.endswith("_C") and (sec, name[:-2]) in CELSIUS_KEYS
            if celsius:
                given, kelvin = name, name[:-2]
                if kelvin in body:
                    raise scene_error(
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
                raise scene_error(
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
                raise scene_error(
                    path,
                    f"{sec}.{given if celsius else name}",
                    v,
                    f"is not used by a {kind} scene (only by {users})",
                )
            if celsius:
                c = check_value(path, sec, given, Key("float"), v)
                v = c + CELSIUS_OFFSET
                celsius_given.add(f"{sec}.{name}")
                if not spec.in_range(v):
                    raise scene_error(
                        path,
                        f"{sec}.{given}",
                        c,
                        f"must {spec.range_text()} K, got {c!r} degC = {v:.6g} K",
                    )
            vals[name] = check_value(path, sec, name, spec, v)
        out[sec] = vals
    for sec in SCHEMA:
        if kind in SECTION_KINDS[sec]:
            out.setdefault(sec, {})
    return kind, out, celsius_given


def check_sintering_temperature(fail, material, key, T, celsius_given):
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
