"""multisinter.workflows: scene files, orchestration, the store and the command line.

Importing it registers the ``ds.sinter`` xarray accessor (:mod:`workflows.accessor`)."""

if __name__ != "multisinter.workflows":  # imported as a top-level "workflows" from a source tree
    raise ImportError(
        "this package is multisinter.workflows: import multisinter.workflows "
        "(pip install -e . installs the namespace)"
    )

from . import accessor  # noqa: F401 - registers ds.sinter
