"""The versions of the libraries that decide a result's numbers, for the provenance attributes of
every dataset the project writes (a chaotic packing's trajectory depends on them: README,
"Reproducibility")."""
from __future__ import annotations

import functools
from importlib import metadata

__all__ = ["LIBRARIES", "library_versions"]

# attribute name -> distribution name
LIBRARIES = {"numba_version": "numba", "llvmlite_version": "llvmlite", "numpy_version": "numpy",
             "scipy_version": "scipy", "xarray_version": "xarray", "dask_version": "dask",
             "scikit_fem_version": "scikit-fem", "python_version": None}


@functools.lru_cache(maxsize=1)
def library_versions() -> dict:
    """``{"numba_version": "0.68.1", ...}``; ``"not installed"`` for a missing library."""
    import platform
    out = {}
    for attr, dist in LIBRARIES.items():
        if dist is None:
            out[attr] = platform.python_version()
            continue
        try:
            out[attr] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[attr] = "not installed"
    return out
