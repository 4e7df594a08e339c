"""numba's on-disk cache made safe for several processes at once.

Every ``@njit(cache=True)`` function keeps an index file (``*.nbi``: signature -> data file) and
one data file per compiled specialization (``*.N.nbc``) in ``__pycache__`` (or
``NUMBA_CACHE_DIR``). numba's ``IndexDataCacheFile.save`` reads the index, picks the first free
number, writes the index, then the data file, without a lock. Two processes that compile
different specializations of one function at the same moment (the dask workers of a first run
do) can both pick number 1: the index then maps a signature to the machine code of another
signature, and every later process that loads it from the cache crashes (a segmentation fault)
until the files are deleted (numba issues 4807 and 10128).

:func:`install` wraps ``save`` in an exclusive and ``load`` in a shared ``fcntl.flock`` on a
``.lock`` file beside the index, so that a save (read index, choose name, write both files) is
atomic with respect to every other save and load. It is called when :mod:`dem` is imported,
before any kernel module, so every process of the project (CLI, tests, dask workers) uses it.
numba also keys a cache entry only on the source file of the function itself (its modification
time and size): a kernel that inlines a law or reads a constant from another module of ``dem``
keeps its stale machine code when only that other module changes (after a ``git pull`` into an
editable install, say), and the process crashes or computes the old law. :func:`install` therefore
adds a digest of every ``dem/*.py`` to the source stamp of every index, so that a change anywhere
in the package recompiles its kernels.

The stamp is added everywhere; the lock needs ``fcntl``: where it does not exist (Windows) or the lock file cannot be created (a read-only cache
folder, where numba does not write either), numba's own behaviour is kept.
"""
from __future__ import annotations

import functools
import hashlib
from pathlib import Path

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["install", "installed", "package_digest"]

_MARK = "_multisinter_locked"


def _locked(method, mode):
    @functools.wraps(method)
    def wrapper(self, *args, **kwargs):
        try:
            fh = open(self._index_path + ".lock", "a")
        except OSError:
            return method(self, *args, **kwargs)
        with fh:  # closing the file releases the lock
            fcntl.flock(fh.fileno(), mode)
            return method(self, *args, **kwargs)

    setattr(wrapper, _MARK, True)
    return wrapper


def package_digest() -> str:
    """sha256 of the names and contents of every module of the ``dem`` package."""
    h = hashlib.sha256()
    for p in sorted(Path(__file__).resolve().parent.glob("*.py")):
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()


def _stamped(init, digest):
    @functools.wraps(init)
    def wrapper(self, cache_path, filename_base, source_stamp):
        init(self, cache_path, filename_base, (source_stamp, digest))

    setattr(wrapper, _MARK, True)
    return wrapper


def installed() -> bool:
    """Whether the cache of this process is locked."""
    from numba.core.caching import IndexDataCacheFile
    return bool(getattr(IndexDataCacheFile.save, _MARK, False))


def install() -> bool:
    """Lock numba's cache index and stamp it with :func:`package_digest` for this process
    (idempotent). Returns whether it is locked."""
    from numba.core.caching import IndexDataCacheFile
    if not getattr(IndexDataCacheFile.__init__, _MARK, False):
        IndexDataCacheFile.__init__ = _stamped(IndexDataCacheFile.__init__, package_digest())
    if fcntl is None:
        return False
    if not installed():
        IndexDataCacheFile.save = _locked(IndexDataCacheFile.save, fcntl.LOCK_EX)
        IndexDataCacheFile.load = _locked(IndexDataCacheFile.load, fcntl.LOCK_SH)
    return True
