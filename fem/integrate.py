"""Embedded explicit Runge-Kutta pairs for the adaptive time stepping of the die model.

The die model is an ODE in the Lagrangian node positions (and, in the loading regime, the
stress at the quadrature points): ``dX/dt = v(t, X)`` where every right-hand side is one
quasi-static solve. The quasi-static constraint is satisfied at every stage, so an explicit
pair with error control is enough; the step also stops at every stage boundary of the schedule.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Tableau", "TABLEAUS"]


@dataclass(frozen=True)
class Tableau:
    name: str
    c: np.ndarray
    a: tuple  # rows of the lower-triangular matrix
    b: np.ndarray  # weights of the propagated (higher-order) solution
    b_err: np.ndarray  # b - b_hat (error estimate weights)
    order: int  # order of the propagated solution
    error_order: int  # order of the embedded one
    fsal: bool

    @property
    def stages(self) -> int:
        return len(self.c)


def _bs32():
    c = np.array([0.0, 0.5, 0.75, 1.0])
    a = ((), (0.5,), (0.0, 0.75), (2 / 9, 1 / 3, 4 / 9))
    b = np.array([2 / 9, 1 / 3, 4 / 9, 0.0])
    bh = np.array([7 / 24, 1 / 4, 1 / 3, 1 / 8])
    return Tableau("bs32", c, a, b, b - bh, 3, 2, True)


def _dp54():
    c = np.array([0, 1 / 5, 3 / 10, 4 / 5, 8 / 9, 1, 1])
    a = (
        (),
        (1 / 5,),
        (3 / 40, 9 / 40),
        (44 / 45, -56 / 15, 32 / 9),
        (19372 / 6561, -25360 / 2187, 64448 / 6561, -212 / 729),
        (9017 / 3168, -355 / 33, 46732 / 5247, 49 / 176, -5103 / 18656),
        (35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84),
    )
    b = np.array([35 / 384, 0, 500 / 1113, 125 / 192, -2187 / 6784, 11 / 84, 0])
    bh = np.array([5179 / 57600, 0, 7571 / 16695, 393 / 640, -92097 / 339200, 187 / 2100, 1 / 40])
    return Tableau("dp54", c, a, b, b - bh, 5, 4, True)


def _euler():
    # forward Euler with no error estimate (fixed steps only): rho <- rho exp(-e_dot dt)
    return Tableau("euler", np.array([0.0]), ((),), np.array([1.0]), np.array([0.0]), 1, 0, False)


TABLEAUS = {"bs32": _bs32(), "dp54": _dp54(), "euler": _euler()}
