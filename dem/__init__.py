"""multisinter.dem: the numba discrete element microscale (particles, contacts, walls,
periodic cell, integrator, scenes). Imports nothing else of the project."""

if __name__ != "multisinter.dem":  # imported as a top-level "dem" from a source tree
    raise ImportError(
        "this package is multisinter.dem: import multisinter.dem "
        "(pip install -e . installs the namespace)"
    )

from . import numba_cache as _numba_cache

_numba_cache.install()  # before any kernel module compiles or loads from the cache

from .material import PRESETS, Material, get_material  # noqa: E402 - after the lock above
from .schedule import ProcessSchedule, Stage  # noqa: E402

__all__ = ["Material", "get_material", "PRESETS", "ProcessSchedule", "Stage"]
