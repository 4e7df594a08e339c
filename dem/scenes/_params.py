"""Parameters of a scene and the registry of scenes.

A scene's parameters are a frozen dataclass whose fields are declared with :func:`param`: the
default, the unit, the bounds and a one-line description of each live there and nowhere else.
``section`` names the group a parameter belongs to (``scene`` geometry, ``packing``, ``contact``,
``protocol``, ``numerics``), which is where a scene file puts it; a field without a section is a
parameter of the Python call only (an array, a schedule object, a checkpoint path).

A scene's public function with keyword arguments (``hot_pressing(packing, material, contact,
pressure=..., ...)``) is built from its parameter class and its ``run`` by
:func:`keyword_function`: its signature, defaults and the parameter section of its docstring come
from the fields, so that each parameter is stated once.

:class:`Scene` ties a parameter class to its run function, its table and (registered from
``workflows.plots``, which holds the matplotlib code) its plot; :data:`SCENES` maps the scene
kind to it.
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import textwrap
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

MAX_PARTICLES = 1_000_000  # particles of one run (~2-3 kB each: ~3 GB; workflows.scenefile)
MAX_RECORDS = 100_000  # output records of one run (n_output, n_samples)


def param(
    default,
    doc: str,
    *,
    units: str = "",
    section: str | None = None,
    type: str | None = None,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = True,
    hi_open: bool = True,
    choices: tuple | None = None,
    min_len: int = 1,
    key_doc: str | None = None,
):
    """A dataclass field of scene parameters with its metadata.

    Parameters
    ----------
    default
        The default value (``None``: "not given", resolved by the run).
    doc : str
        One line: what the parameter is.
    units : str
        SI unit (``"1"`` dimensionless, ``""`` for text and flags).
    section : str, optional
        The group of the parameter (``scene``, ``packing``, ``contact``, ``protocol``,
        ``numerics``); ``None`` for call-only parameters.
    type : str, optional
        ``float | int | bool | str | matrix3 | float_list``; default from the default's type.
    lo, hi : float, optional
        Bounds; ``lo_open`` / ``hi_open`` say whether they are excluded (default: yes).
    choices : tuple, optional
        The allowed values of a text parameter.
    min_len : int
        Fewest entries of a list parameter.
    key_doc : str, optional
        A longer description for the scene-file key (default: ``doc`` and the unit).

    Returns
    -------
    dataclasses.Field
    """
    if type is None:
        type = (
            "bool"
            if isinstance(default, bool)
            else "int"
            if isinstance(default, int)
            else "str"
            if isinstance(default, str)
            else "float"
        )
    meta = {
        "doc": doc,
        "units": units,
        "section": section,
        "type": type,
        "lo": lo,
        "hi": hi,
        "lo_open": lo_open,
        "hi_open": hi_open,
        "choices": choices,
        "min_len": min_len,
        "key_doc": key_doc,
    }
    return field(default=default, metadata={"param": meta})


def specs(cls) -> dict[str, dict]:
    """``{field name: metadata}`` of the :func:`param` fields of a parameter class (in order)."""
    return {f.name: f.metadata["param"] for f in dataclasses.fields(cls) if "param" in f.metadata}


def defaults(cls) -> dict[str, Any]:
    """``{field name: default}`` of a parameter class."""
    return {f.name: f.default for f in dataclasses.fields(cls)}


def range_text(m: dict) -> str:
    """``lie in (0, 0.2)``, ``be >= 1``, ... for the bounds of a parameter's metadata ``m``."""
    f = (lambda x: f"{int(x):,}") if m["type"].startswith("int") else (lambda x: f"{x:g}")
    lo, hi = m["lo"], m["hi"]
    if lo is not None and hi is not None:
        return (
            f"lie in {'(' if m['lo_open'] else '['}{f(lo)}, {f(hi)}{')' if m['hi_open'] else ']'}"
        )
    if lo is not None:
        return f"be {'>' if m['lo_open'] else '>='} {f(lo)}"
    if hi is not None:
        return f"be {'<' if m['hi_open'] else '<='} {f(hi)}"
    return ""


def in_range(m: dict, v) -> bool:
    """Whether the number ``v`` lies within the bounds of the metadata ``m``."""
    lo, hi = m["lo"], m["hi"]
    if lo is not None and (v <= lo if m["lo_open"] else v < lo):
        return False
    if hi is not None and (v >= hi if m["hi_open"] else v > hi):
        return False
    return True


def check(params) -> None:
    """Validate the :func:`param` fields of ``params`` (a parameter dataclass instance): numbers
    finite and within their bounds, text among its choices. ``None`` is accepted where it is the
    default. Raises ``ValueError`` naming ``section.name`` (or the field name), the allowed range
    and the value."""
    dflt = defaults(type(params))
    for name, m in specs(type(params)).items():
        v = getattr(params, name)
        if v is None and dflt[name] is None:
            continue
        key = f"{m['section']}.{name}" if m["section"] else name
        if m["type"] in ("float", "int"):
            if isinstance(v, (bool, np.bool_)) or not isinstance(
                v, (int, float, np.integer, np.floating)
            ):
                raise ValueError(f"{key} must be a number, got {v!r}")
            if not math.isfinite(v):
                raise ValueError(f"{key} must be finite, got {v!r}")
            if m["type"] == "int" and int(v) != v:
                raise ValueError(f"{key} must be a whole number, got {v!r}")
            if not in_range(m, v):
                raise ValueError(f"{key} must {range_text(m)}, got {v!r}")
        elif m["type"] == "str" and m["choices"] is not None and v not in m["choices"]:
            raise ValueError(f"{key} must be one of {', '.join(m['choices'])}, got {v!r}")


# ------------------------------------------------------------------------------------------------
# the public keyword function of a scene, built from its parameter class and its run
# ------------------------------------------------------------------------------------------------
_POSITIONAL = inspect.Parameter.POSITIONAL_OR_KEYWORD
_KEYWORD = inspect.Parameter.KEYWORD_ONLY


def _doc_sections(doc: str | None) -> dict[str, list[str]]:
    """The sections of a numpy-style docstring: ``{"": summary lines, "Parameters": lines, ...}``
    (the lines of each section without its title and underline)."""
    lines = inspect.cleandoc(doc or "").splitlines()
    out: dict[str, list[str]] = {"": []}
    title = ""
    i = 0
    while i < len(lines):
        if i + 1 < len(lines) and lines[i].strip() and set(lines[i + 1].strip()) == {"-"}:
            title = lines[i].strip()
            out[title] = []
            i += 2
            continue
        out[title].append(lines[i])
        i += 1
    return out


def _doc_entries(lines: list[str]) -> dict[str, list[str]]:
    """``{name: entry lines}`` of a numpy-style ``Parameters`` section; an entry that documents
    several names (``positions, radii, H : numpy.ndarray``) is the same list under each."""
    out: dict[str, list[str]] = {}
    entry: list[str] | None = None
    for line in lines:
        if line.strip() and not line.startswith(" "):
            entry = [line]
            for name in line.split(" : ")[0].split(","):
                out[name.strip()] = entry
        elif entry is not None:
            entry.append(line)
    for entry in out.values():
        while entry and not entry[-1].strip():
            entry.pop()
    return out


def _field_doc(f: dataclasses.Field) -> list[str]:
    """The docstring entry of a parameter field: type and default, then its doc, unit, scene-file
    key and bounds."""
    m = f.metadata.get("param")
    head = f"{f.name} : {f.type}, default {f.default!r}"
    if m is None:
        return [head]
    text = m["doc"] + (f" [{m['units']}]" if m["units"] else "")
    if m["section"]:
        text += f"; scene file ``{m['section']}.{f.name}``"
    rng = range_text(m) if m["type"] in ("float", "int") else ""
    if rng:
        text += f"; must {rng}"
    if m["choices"]:
        text += f"; one of {', '.join(m['choices'])}"
    return [head, textwrap.fill(f"{text}.", 96, initial_indent="    ", subsequent_indent="    ")]


def keyword_function(
    run: Callable,
    params: type,
    name: str,
    summary: str,
    *,
    leading: tuple[str, ...] = ("material", "contact"),
    packing: type | None = None,
    packing_fields: tuple[str, ...] = (),
    packing_kw_unless: str | None = None,
) -> Callable:
    """The public function of a scene with keyword arguments, built from its parameter class.

    The function takes ``leading`` (fields of ``params`` or arguments of ``run``) by position or
    keyword, then by keyword only every field of ``params`` (their defaults), the fields
    ``packing_fields`` of ``packing`` and every further option of ``run`` (its defaults). A call
    builds ``params(**fields)`` (which checks them), with ``packing`` also
    ``packing(**packing_fields, **packing_kw)`` (``packing_kw`` left out where the argument
    ``packing_kw_unless`` is given), and returns ``run(params, **the rest)``. An unknown keyword
    raises ``TypeError`` naming it.

    Parameters
    ----------
    run : callable
        ``run(params, material=None, contact=None, *, options...)``.
    params : type
        The frozen parameter dataclass of the scene.
    name : str
        The function's name (the attribute of the scene module it is assigned to).
    summary : str
        The first paragraph(s) of its docstring; the parameter section is generated.
    leading : tuple of str
        The arguments taken by position, in order.
    packing : type, optional
        A parameter class of the packing, built by the function and passed as ``run``'s
        ``packing``; its fields ``packing_fields`` are keywords and the keyword ``packing_kw``
        (a dict) gives the others.
    packing_fields : tuple of str
        The fields of ``packing`` that are keywords of the function.
    packing_kw_unless : str, optional
        An argument of ``run`` whose value (not ``None``) makes the packing generation moot, so
        that ``packing_kw`` is left out.

    Returns
    -------
    callable
        With ``__signature__``, ``__doc__``, ``__module__`` (that of ``params``) and the
        attributes ``params`` and ``run``.
    """
    fields = {f.name: f for f in dataclasses.fields(params)}
    pk_fields = {f.name: f for f in dataclasses.fields(packing)} if packing is not None else {}
    options = list(inspect.signature(run).parameters.values())[1:]  # after params
    by_option = {o.name: o for o in options}
    if packing is not None:
        del by_option["packing"]

    def field_parameter(f, kind):
        return inspect.Parameter(f.name, kind, default=f.default, annotation=f.type)

    sig_params = []
    for n in leading:
        if n in fields:
            sig_params.append(field_parameter(fields[n], _POSITIONAL))
        else:
            sig_params.append(by_option[n].replace(kind=_POSITIONAL))
    sig_params += [field_parameter(f, _KEYWORD) for n, f in fields.items() if n not in leading]
    sig_params += [field_parameter(pk_fields[n], _KEYWORD) for n in packing_fields]
    sig_params += [o.replace(kind=_KEYWORD) for n, o in by_option.items() if n not in leading]
    if packing is not None:
        sig_params.append(
            inspect.Parameter("packing_kw", _KEYWORD, default=None, annotation="dict")
        )
    sig = inspect.Signature(sig_params, return_annotation=inspect.signature(run).return_annotation)

    def scene_function(*args, **kwargs):
        try:
            bound = sig.bind(*args, **kwargs)
        except TypeError as e:
            raise TypeError(f"{name}() {e}") from None
        bound.apply_defaults()
        a = dict(bound.arguments)
        p = params(**{k: a.pop(k) for k in fields})
        if packing is not None:
            extra = a.pop("packing_kw") or {}
            if packing_kw_unless is not None and a[packing_kw_unless] is not None:
                extra = {}
            a["packing"] = packing(**{k: a.pop(k) for k in packing_fields}, **extra)
        return run(p, **a)

    scene_function.__name__ = scene_function.__qualname__ = name
    scene_function.__module__ = params.__module__
    scene_function.__signature__ = sig
    scene_function.__doc__ = _keyword_doc(sig, run, params, packing, summary)
    scene_function.params = params
    scene_function.run = run
    return scene_function


def _keyword_doc(sig, run, params, packing, summary) -> str:
    """The docstring of a :func:`keyword_function`: ``summary``, an entry per argument (a field's
    from its metadata, an option's from ``run``'s docstring), and ``run``'s Returns and Raises."""
    run_doc = _doc_sections(run.__doc__)
    options = _doc_entries(run_doc.get("Parameters", []))
    fields = {f.name: f for f in dataclasses.fields(params)}
    pk_fields = {f.name: f for f in dataclasses.fields(packing)} if packing is not None else {}
    lines = [inspect.cleandoc(summary), "", "Parameters", "----------"]
    done = []
    for n in sig.parameters:
        if n in fields:
            lines += _field_doc(fields[n])
        elif n in pk_fields:
            lines += _field_doc(pk_fields[n])
        elif n == "packing_kw" and packing is not None:
            lines += [
                "packing_kw : dict, optional",
                f"    Further fields of :class:`{packing.__name__}` (the packing generated).",
            ]
        elif n in options:
            if not any(options[n] is e for e in done):
                done.append(options[n])
                lines += options[n]
        else:
            lines += [n, f"    As :func:`{run.__name__}`."]
    for title in ("Returns", "Raises"):
        body = [x for x in run_doc.get(title, [])]
        while body and not body[-1].strip():
            body.pop()
        if body:
            lines += ["", title, "-" * len(title), *body]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Scene:
    """One registered scene.

    Parameters
    ----------
    params : type
        Its frozen parameter dataclass (:func:`param` fields).
    run : callable
        ``run(params, material=None, contact=None, **options) -> xarray.Dataset``.
    function : str, optional
        The public function of :mod:`dem.scenes` that runs it with keyword arguments (what a
        scene file is turned into, and what ``multisinter check`` names); without one,
        :meth:`call` builds the parameters and calls ``run``.
    packing : type, optional
        The parameter class of the packing the scene generates (e.g. ``DiePackingParams``).
    from_file : callable, optional
        ``from_file(values) -> dict``: the cross-parameter rules of the scene as a scene file
        states them and the keyword arguments of ``function`` (``values``: a
        ``workflows.scenefile.FileValues``); default: the parameters given, as they are.
    table : callable, optional
        ``table(ds) -> [(column name, values), ...]`` or ``None`` where a dataset has none.
    table_default : bool
        Whether a scene file writes the table when ``output.table`` is absent.
    checkpoints : bool
        Whether the run writes and resumes checkpoints (``checkpoint=`` keyword).
    plot : callable, optional
        ``plot(ds, path) -> path``; registered with :func:`register_plot`.
    """

    params: type
    run: Callable
    function: str | None = None
    packing: type | None = None
    from_file: Callable | None = None
    table: Callable | None = None
    table_default: bool = False
    checkpoints: bool = False
    plot: Callable | None = None

    @property
    def doc(self) -> str:
        """The first line of the parameter class's docstring."""
        return (self.params.__doc__ or "").strip().splitlines()[0]

    @property
    def entry_point(self) -> str:
        """The dotted name of what :meth:`call` runs."""
        if self.function is not None:
            return f"multisinter.dem.scenes.{self.function}"
        return f"{self.run.__module__}.{self.run.__name__}"

    def call(self, material=None, contact=None, **kwargs):
        """Run the scene with keyword arguments: through its public function (looked up in
        :mod:`dem.scenes` at call time), or, without one, ``run(params(**fields), material,
        contact, **options)`` (the keyword arguments that are not parameter fields are options of
        ``run``: ``progress``, ``particle_output``, ...).

        Parameters
        ----------
        material : dem.material.Material, optional
        contact : dem.simulation.ContactModel, optional
        **kwargs
            Keyword arguments of the public function (parameters and options).

        Returns
        -------
        xarray.Dataset
        """
        if self.function is not None:
            # lazy: dem.scenes imports this module (the registry lives here)
            from multisinter.dem import scenes

            return getattr(scenes, self.function)(material=material, contact=contact, **kwargs)
        names = {f.name for f in dataclasses.fields(self.params)}
        params = self.params(**{k: v for k, v in kwargs.items() if k in names})
        return self.run(
            params, material, contact, **{k: v for k, v in kwargs.items() if k not in names}
        )


SCENES: dict[str, Scene] = {}


def register_plot(kind: str, fn: Callable) -> Callable:
    """Register ``fn(ds, path)`` as the plot of the scene ``kind``; returns ``fn``."""
    SCENES[kind] = dataclasses.replace(SCENES[kind], plot=fn)
    return fn


# ------------------------------------------------------------------------------------------------
# shared pieces of the packings
# ------------------------------------------------------------------------------------------------
DISTRIBUTIONS = {  # distribution -> its parameters (dem.packing.sample_radii)
    "normal": ("mean_diameter", "std_diameter", "min_diameter", "max_diameter"),
    "monodisperse": ("radius",),
    "uniform": ("r_min", "r_max"),
    "histogram": ("bin_edges", "counts"),
}
SIZE_KEYS = tuple(k for keys in DISTRIBUTIONS.values() for k in keys)


@dataclass(frozen=True)
class SizeDistribution:
    """Parameters of the particle size distribution (:func:`dem.packing.sample_radii`); ``None``:
    the distribution's own default."""

    mean_diameter: float | None = param(
        None, "normal: mean diameter", units="m", section="packing", lo=0.0
    )
    std_diameter: float | None = param(
        None, "normal: standard deviation of the diameter", units="m", section="packing", lo=0.0
    )
    min_diameter: float | None = param(
        None, "normal: truncation below", units="m", section="packing", lo=0.0
    )
    max_diameter: float | None = param(
        None, "normal: truncation above", units="m", section="packing", lo=0.0
    )
    radius: float | None = param(None, "monodisperse: radius", units="m", section="packing", lo=0.0)
    r_min: float | None = param(
        None, "uniform: smallest radius", units="m", section="packing", lo=0.0
    )
    r_max: float | None = param(
        None, "uniform: largest radius", units="m", section="packing", lo=0.0
    )
    bin_edges: tuple | None = param(
        None,
        "histogram: diameter bin edges",
        units="m",
        section="packing",
        type="float_list",
        lo=0.0,
        min_len=2,
    )
    counts: tuple | None = param(
        None,
        "histogram: number per bin",
        units="1",
        section="packing",
        type="float_list",
        lo=0.0,
        lo_open=False,
    )

    def size_kw(self) -> dict:
        """The size parameters that are given, as keyword arguments of ``sample_radii``."""
        return {k: getattr(self, k) for k in SIZE_KEYS if getattr(self, k) is not None}
