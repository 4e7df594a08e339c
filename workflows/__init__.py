"""multisinter.workflows: scene files, orchestration, the store and the command line.

Importing it registers the ``ds.sinter`` xarray accessor (:mod:`workflows.accessor`)."""
from . import accessor  # noqa: F401 - registers ds.sinter
