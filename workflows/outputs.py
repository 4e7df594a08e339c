"""Output locations checked before any work starts: a run never ends in a place it cannot write.

:func:`check_writable` refuses an output file or folder that could not be written (a missing or
read-only folder, a file in the way of a folder, a folder where a file is to go), naming the
option or key and the location as given; :func:`unwritable` says why. Writability is probed with
a file that is created and removed at once (:func:`_probe`: the one sure test, for permission
bits, read-only file systems, ACLs and quotas of zero), so nothing is left behind.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from .errors import SceneError

__all__ = ["unwritable", "check_writable"]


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
