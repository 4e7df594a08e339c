"""multisinter.dem: the numba discrete element microscale (particles, contacts, walls,
periodic cell, integrator, scenes). Imports nothing else of the project."""
from .material import Material, get_material, PRESETS
from .schedule import ProcessSchedule, Stage

__all__ = ["Material", "get_material", "PRESETS", "ProcessSchedule", "Stage"]
