"""One atomic write for every file the package writes (datasets, checkpoints, particle output,
reports): the content goes to a temporary name in the target's own folder, is flushed to disk, and
is renamed onto the target; on any failure the temporary file is removed and the target is left as
it was. A reader therefore sees the old file or the new one, never a part."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Callable

__all__ = ["write_atomic"]


def _fsync(path):
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except (
        OSError
    ):  # a file system without fsync (some network mounts): the rename still protects readers
        pass
    finally:
        os.close(fd)


def write_atomic(path, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp)`` on a temporary name in ``path``'s folder, flush it, then rename it onto
    ``path`` (``os.replace``); on any failure, the temporary file is removed and ``path`` is left as
    it was. The file gets the permissions of a newly created file (``0666`` less the umask).
    Returns ``path``."""
    path = Path(path)
    try:
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".part")
    except OSError as e:  # name the file the user asked for, not the temporary one
        raise OSError(e.errno, f"cannot write {path}: {e.strerror}") from None
    os.close(fd)
    mask = os.umask(0)
    os.umask(mask)
    os.chmod(tmp, 0o666 & ~mask)  # mkstemp makes 0600; the result gets the usual permissions
    try:
        write(tmp)
        _fsync(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
