"""Scenes of the DEM: two particles, two sintering spheres, the die, hot pressing, the periodic
cell.

Each scene is one module of this package: a frozen parameter dataclass (defaults, units, bounds
and a one-line doc per field; :func:`dem.scenes._params.param`, and for a parameter several scenes
share, its one declaration in :mod:`dem.scenes.common_params`), a ``run(params, material,
contact, ...) -> xarray.Dataset``, its public function with keyword arguments
(``hot_pressing(...)``) built from the two by :func:`dem.scenes._params.keyword_function`
(signature, defaults and parameter docs from the fields), a table of its dataset and
``from_file``, its cross-key rules as a scene file states them. It is registered once, below, in
:data:`SCENES`; the scene-file schema, the ``--set`` keys and the dispatch of ``workflows`` (run,
plot, table) come from there.

The public functions keep the names of the scenes, so ``dem.scenes.hot_pressing`` is the function;
the module is ``sys.modules["dem.scenes.hot_pressing"]`` (import from it with ``from
dem.scenes.hot_pressing import HotPressingParams``, or take the names re-exported here).
"""

from __future__ import annotations

from ..contact_laws import ELASTIC_MODELS
from ..time_scaling import inertia_number
from . import die as _die  # noqa: I001
from . import hot_pressing as _hot_pressing
from . import periodic as _periodic
from . import two_particle as _two_particle
from . import two_particle_sintering as _two_particle_sintering
from ._common import VERSION
from ._params import (
    DISTRIBUTIONS,
    MAX_PARTICLES,
    MAX_RECORDS,
    SCENES,
    Scene,
    SizeDistribution,
    param,
    register_plot,
)
from .die import DieParams, die
from .die_packing import DiePacking, DiePackingParams, _die_state, _die_walls, generate_die_packing  # noqa: F401
from .hot_pressing import HotPressingParams, hot_pressing
from .periodic import PeriodicPackingParams, PeriodicParams, periodic, periodic_packing
from .two_particle import TwoParticleParams, fig4_reference, two_particle
from .two_particle_sintering import TwoParticleSinteringParams, two_particle_sintering

# the registry: one line per scene
SCENES["two_particle"] = Scene(
    TwoParticleParams,
    _two_particle.run,
    "two_particle",
    from_file=_two_particle.from_file,
    table=_two_particle.table,
    table_default=True,
)
SCENES["die"] = Scene(
    DieParams, _die.run, "die", packing=DiePackingParams, from_file=_die.from_file, table=_die.table
)
SCENES["periodic"] = Scene(
    PeriodicParams,
    _periodic.run,
    "periodic",
    packing=PeriodicPackingParams,
    from_file=_periodic.from_file,
    table=_periodic.table,
)
SCENES["two_particle_sintering"] = Scene(
    TwoParticleSinteringParams,
    _two_particle_sintering.run,
    "two_particle_sintering",
    from_file=_two_particle_sintering.from_file,
    table=_two_particle_sintering.table,
    table_default=True,
)
SCENES["hot_pressing"] = Scene(
    HotPressingParams,
    _hot_pressing.run,
    "hot_pressing",
    packing=DiePackingParams,
    from_file=_hot_pressing.from_file,
    table=_hot_pressing.table,
    table_default=True,
    checkpoints=True,
)

__all__ = [
    "two_particle",
    "two_particle_sintering",
    "hot_pressing",
    "fig4_reference",
    "die",
    "generate_die_packing",
    "DiePacking",
    "periodic",
    "periodic_packing",
    "inertia_number",
    "ELASTIC_MODELS",
    "SCENES",
    "Scene",
    "param",
    "register_plot",
    "TwoParticleParams",
    "TwoParticleSinteringParams",
    "DieParams",
    "DiePackingParams",
    "HotPressingParams",
    "PeriodicParams",
    "PeriodicPackingParams",
    "SizeDistribution",
    "DISTRIBUTIONS",
    "MAX_PARTICLES",
    "MAX_RECORDS",
    "VERSION",
]
