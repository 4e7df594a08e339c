"""Errors of the FE die model. Each names what failed, where and when."""

from __future__ import annotations

__all__ = ["FEMError", "MeshError", "MaterialError", "StepError", "LockingWarning"]


class FEMError(RuntimeError):
    """Base class. ``time``: model time [s] of the failure (None before the run starts);
    ``last_good_path``: where the last good state was written (None if nowhere)."""

    def __init__(
        self, message: str, *, time: float | None = None, last_good_path=None, elements=None
    ):
        self.time = time
        self.last_good_path = last_good_path
        self.elements = elements
        if last_good_path is not None:
            message = f"{message}; last good state written to {last_good_path}"
        super().__init__(message)


class MeshError(FEMError, ValueError):
    """Inverted/degenerate elements, bad mesh parameters."""


class MaterialError(FEMError, ValueError):
    """The material point returned or was asked for something non-physical."""


class StepError(FEMError):
    """A time step could not be completed (mesh inversion, step below dt_min, no convergence)."""


class LockingWarning(UserWarning):
    """A linear velocity element was chosen: it locks as the body approaches full density."""
