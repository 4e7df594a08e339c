"""multisinter: multiscale modelling of pressure-assisted sintering (hot pressing) of metal powders.

The distribution installs one namespace:

* :mod:`multisinter.dem` -- the numba discrete element microscale (particles, contacts, walls,
  the periodic cell, integrators, scenes);
* :mod:`multisinter.homogenization` -- from RVE runs to the continuum (stress averaging,
  identification, constitutive tables, material points);
* :mod:`multisinter.fem` -- the scikit-fem axisymmetric die model of the specimen;
* :mod:`multisinter.workflows` -- scene and workflow files, dask orchestration, the xarray store,
  reports and the ``multisinter`` command (``python -m multisinter`` is the same program).

The four subpackages live in the top-level folders ``dem/``, ``homogenization/``, ``fem/`` and
``workflows/`` of the source tree; ``pyproject.toml`` maps them under this package.
"""

from pathlib import Path as _Path

__version__ = "0.1.0"

# A source checkout used without installing it (``PYTHONPATH=CHECKOUT``, as the benchmarks that
# compare two commits in git worktrees do): the subpackages sit beside this folder. An installed
# copy has them inside it, and this adds nothing.
_tree = _Path(__file__).resolve().parent.parent
if (_tree / "pyproject.toml").is_file() and (_tree / "dem" / "__init__.py").is_file():
    if str(_tree) not in __path__:
        __path__.append(str(_tree))
del _Path, _tree
