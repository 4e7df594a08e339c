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

Several processes that start on an empty cache at once (the dask workers of a first run) would
also each compile the same specializations, each paying the full compilation.
:func:`install` therefore also wraps ``Dispatcher.compile`` of every cached function: the first
process to compile a specialization (function and argument types) holds an exclusive
``fcntl.flock`` on a ``.<digest of the types>.compiling`` file beside the function's index while it
compiles and saves it; another process that needs the same specialization waits, then loads it
from the cache. Processes that compile different specializations work in parallel (a sweep gives
its second worker a different part to compile first:
``homogenization.rve.compile_sintering_kernels``).
A lock is requested only on a miss in the process's own overloads, inside numba's in-process
compiler lock, and while it is held only callees are compiled (a call graph has no cycles), so
that no two processes can wait on each other.

The stamp is added everywhere; the locks need ``fcntl``: where it does not exist (Windows) or the
lock file cannot be created (a read-only cache folder, where numba does not write either), numba's
own behaviour is kept.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from numba.core import sigutils
from numba.core.caching import IndexDataCacheFile
from numba.core.compiler_lock import global_compiler_lock
from numba.core.dispatcher import Dispatcher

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


def _compile_locked(compile_):
    @functools.wraps(compile_)
    def wrapper(self, sig):
        index = getattr(
            getattr(getattr(self, "_cache", None), "_cache_file", None), "_index_path", None
        )
        if index is None:  # not a cached function
            return compile_(self, sig)
        with global_compiler_lock:
            args, _ = sigutils.normalize_signature(sig)
            if tuple(args) in self.overloads:  # compiled or loaded in this process already
                return compile_(self, sig)
            tag = hashlib.sha256(str(tuple(args)).encode()).hexdigest()[:16]
            try:
                fh = open(f"{index}.{tag}.compiling", "a")
            except OSError:
                return compile_(self, sig)
            with fh:  # closing the file releases the lock
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
                return compile_(self, sig)

    setattr(wrapper, _MARK, True)
    return wrapper


def installed() -> bool:
    """Whether the cache of this process is locked."""
    return bool(getattr(IndexDataCacheFile.save, _MARK, False))


def install() -> bool:
    """Lock numba's cache index and its compilations and stamp it with :func:`package_digest` for
    this process (idempotent). Returns whether it is locked."""
    if not getattr(IndexDataCacheFile.__init__, _MARK, False):
        IndexDataCacheFile.__init__ = _stamped(IndexDataCacheFile.__init__, package_digest())
    if fcntl is None:
        return False
    if not installed():
        IndexDataCacheFile.save = _locked(IndexDataCacheFile.save, fcntl.LOCK_EX)
        IndexDataCacheFile.load = _locked(IndexDataCacheFile.load, fcntl.LOCK_SH)
    if not getattr(Dispatcher.compile, _MARK, False):
        Dispatcher.compile = _compile_locked(Dispatcher.compile)
    return True
