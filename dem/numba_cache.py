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
Where ``fcntl`` does not exist (Windows) or the lock file cannot be created (a read-only cache
folder, where numba does not write either), numba's own behaviour is kept.
"""
from __future__ import annotations

import functools

try:
    import fcntl
except ImportError:  # pragma: no cover - not POSIX
    fcntl = None

__all__ = ["install", "installed"]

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


def installed() -> bool:
    """Whether the cache of this process is locked."""
    from numba.core.caching import IndexDataCacheFile
    return bool(getattr(IndexDataCacheFile.save, _MARK, False))


def install() -> bool:
    """Lock numba's cache index for this process (idempotent). Returns whether it is locked."""
    if fcntl is None:
        return False
    from numba.core.caching import IndexDataCacheFile
    if not installed():
        IndexDataCacheFile.save = _locked(IndexDataCacheFile.save, fcntl.LOCK_EX)
        IndexDataCacheFile.load = _locked(IndexDataCacheFile.load, fcntl.LOCK_SH)
    return True
