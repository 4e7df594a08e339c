"""multisinter.fem: the scikit-fem axisymmetric die model of the specimen (SPEC 9).

It sees the material only through ``homogenization.material_point`` (any MaterialPoint
backing) and the schedule through temperature(t)/pressure(t)/stage_name(t)/boundaries.

    from multisinter.homogenization.material_point import ProcessSchedule
    from multisinter.homogenization.olevsky import OlevskyMaterial
    from multisinter.fem import DieConfig, run_die
    ds = run_die(OlevskyMaterial(), ProcessSchedule.hot_pressing(30e6),
    DieConfig(wall_friction=0.3))
"""

if __name__ != "multisinter.fem":  # imported as a top-level "fem" from a source tree
    raise ImportError(
        "this package is multisinter.fem: import multisinter.fem "
        "(pip install -e . installs the namespace)"
    )

from .die import DieConfig, DieModel, run_die
from .errors import FEMError, LockingWarning, MaterialError, MeshError, StepError
from .mesh import check_mesh, die_mesh, graded_points
from .output import plot_density, to_dataset, write_netcdf, write_vtu_series, write_xdmf

__all__ = [
    "DieConfig",
    "DieModel",
    "run_die",
    "FEMError",
    "LockingWarning",
    "MaterialError",
    "MeshError",
    "StepError",
    "check_mesh",
    "die_mesh",
    "graded_points",
    "plot_density",
    "to_dataset",
    "write_netcdf",
    "write_vtu_series",
    "write_xdmf",
]
