"""TOML in: small text files read safely, parsed with the key given twice named, merged with
overrides (``--set``), and material files resolved.

Every scene, workflow, calibration and material file goes through :func:`read_text_file` (a
readable UTF-8 text file of at most :data:`MAX_FILE_BYTES`: a folder, a missing or unreadable
file, a binary file are refused by name) and :func:`parse_toml` (the standard library's
``tomllib``; a key given twice is refused naming its ``section.key`` and line, which tomllib's own
message does not). Overrides are nested dicts ``{section: {key: value}}`` merged by
:func:`deep_merge`; :func:`parse_set` makes them from the ``--set SECTION.KEY=VALUE`` items of the
command line. ``[material] file = "material.toml"`` is replaced by that file's ``[material]``
table (:func:`resolve_material_file`). Every problem is a :class:`~workflows.errors.SceneError`
naming the file.
"""

from __future__ import annotations

import copy
import re
import tomllib
from pathlib import Path

from .errors import SceneError, scene_error

__all__ = [
    "MAX_FILE_BYTES",
    "deep_merge",
    "read_text_file",
    "parse_toml",
    "read_toml",
    "parse_set",
    "resolve_path",
    "material_file_table",
    "resolve_material_file",
]

MAX_FILE_BYTES = 10 * 2**20  # a scene or workflow file is a small text file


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
    part = rf"\s*(?:{_KEY_PART})\s*"
    m = re.match(rf"({part}(?:\.{part})*)(.*)$", text)
    if not m:
        return None
    parts = re.findall(_KEY_PART, m.group(1))
    return [x[1:-1] if x[:1] in "\"'" else x for x in parts], m.group(2)


def _duplicate_key(text: str, message: str):
    """``(section.key, line)`` of the key or table a TOML error says is defined twice, else
    ``None``."""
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


def material_file_table(file, base, key="material.file", path=None) -> dict:
    """The ``[material]`` table (preset and overrides) of a material file, e.g. the
    ``material.toml`` that ``multisinter calibrate`` writes; ``file`` relative to the folder
    ``base``. The file must exist, be TOML with a ``[material]`` table and not name another file;
    its values are checked where the table is used, like those of a ``[material]`` section."""
    if not isinstance(file, str) or not file.strip():
        raise scene_error(path, key, file, f"must be the path of a material file, got {file!r}")
    p = resolve_path(Path(base), file)
    if not p.is_file():
        raise scene_error(path, key, file, f"no such material file {p}")
    cfg = parse_toml(read_text_file(p, "material file"), p)
    mat = cfg.get("material")
    if not isinstance(mat, dict):
        raise scene_error(path, key, file, f"the material file {p} has no [material] table")
    if "file" in mat:
        raise scene_error(
            p, "material.file", mat["file"], "a material file cannot name another material file"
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


def resolve_path(base: Path, p: str) -> Path:
    """``p`` (``~`` expanded) relative to the folder ``base``, unless it is absolute."""
    q = Path(p).expanduser()
    return q if q.is_absolute() else base / q


def parse_set(items):
    """``["section.key=VALUE", ...]`` -> nested overrides; VALUE is read as a TOML value (``300``,
    ``1e-3``, ``true``, ``[1, 2]``, ``"text"``); a bare word that is no TOML value is a string."""
    over: dict = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        parts = name.strip().split(".")
        if not sep or len(parts) != 2 or not all(parts):
            raise SceneError(
                f"--set expects SECTION.KEY=VALUE (e.g. scene.n_particles=300), got {item!r}"
            )
        try:
            value = tomllib.loads(f"v = {text.strip()}")["v"]
        except tomllib.TOMLDecodeError:
            value = text.strip()
        over = deep_merge(over, {parts[0]: {parts[1]: value}})
    return over
