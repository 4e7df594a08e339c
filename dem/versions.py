"""The versions of the libraries that decide a result's numbers, for the provenance attributes of
every dataset the project writes (a chaotic packing's trajectory depends on them:
docs/reproducibility.md)."""

from __future__ import annotations

import functools
import platform
from importlib import metadata

__all__ = ["LIBRARIES", "library_versions", "MODEL_REVISION", "version", "model_version"]

# The revision of the numerics: part of every task key of the result store (with the package
# version, :func:`model_version`), so results of another revision are recomputed,
# never reused. Bump rule: add one whenever a change can change the numbers of any result (a
# contact law, an integrator or time-scaling detail, a settling criterion, a default parameter,
# compiler flags), in the same commit as that change; never for refactors that keep every result
# bit for bit. What each revision changed: CHANGELOG.md ("Model revisions").
MODEL_REVISION = 5

# attribute name -> distribution name
LIBRARIES = {
    "numba_version": "numba",
    "llvmlite_version": "llvmlite",
    "numpy_version": "numpy",
    "scipy_version": "scipy",
    "xarray_version": "xarray",
    "dask_version": "dask",
    "scikit_fem_version": "scikit-fem",
    "python_version": None,
}


@functools.lru_cache(maxsize=1)
def library_versions() -> dict:
    """``{"numba_version": "0.68.1", ...}``; ``"not installed"`` for a missing library."""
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


def version() -> str:
    """The installed version of the ``multisinter`` distribution, ``"unknown"`` when it is not
    installed."""
    try:
        return metadata.version("multisinter")
    except Exception:  # noqa: BLE001 - not installed
        return "unknown"


def model_version() -> str:
    """``"<package version>+rev<MODEL_REVISION>"`` (:data:`MODEL_REVISION`, read at each call): the
    model version in every task key and result file (``workflows.store``) and in the packing
    library's files (``homogenization.library``)."""
    return f"{version()}+rev{int(MODEL_REVISION)}"
