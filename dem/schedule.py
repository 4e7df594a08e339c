"""Process schedule: temperature and pressure against time, with named stages.

One small immutable object read by the DEM scenes and by the FE die model (SPEC 6).
Each stage interpolates temperature and pressure linearly between its start and end values.

Paper values (Nosewicz et al. 2017): sintering temperature 1400 degC, pressure 5 or 30 MPa,
hold 30 min. **[decision]** The paper does not give the other durations; the documented
defaults are loading 60 s, heating 20 K/min, cooling 20 K/min, unloading 60 s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .material import T_ROOM, T_SINTER  # noqa: F401 (T_ROOM re-exported: the reference temperature T_0)

STAGE_NAMES = ("loading", "heating", "sintering", "cooling", "unloading")
# the documented defaults of the hot-pressing protocol (module docstring)
DEFAULT_PRESSURE = 30e6  # Pa, the paper's higher punch pressure
DEFAULT_HOLD = 1800.0  # s, the paper's 30 min hold
DEFAULT_RAMP_TIME = 60.0  # s, the loading and the unloading ramp
DEFAULT_RATE_K_PER_MIN = 20.0  # K/min, heating and cooling


@dataclass(frozen=True)
class Stage:
    """One stage: linear ramps of temperature [K] and pressure [Pa] over ``duration`` [s]."""

    name: str
    duration: float
    T_start: float
    T_end: float
    p_start: float
    p_end: float

    def __post_init__(self):
        if not np.isfinite(self.duration) or self.duration <= 0.0:
            raise ValueError(f"stage {self.name!r}: duration must be > 0 s, got {self.duration!r}")
        for key in ("T_start", "T_end"):
            v = getattr(self, key)
            if not np.isfinite(v) or v <= 0.0:
                raise ValueError(
                    f"stage {self.name!r}: {key} must be a positive temperature in K, got {v!r}"
                )
        for key in ("p_start", "p_end"):
            v = getattr(self, key)
            if not np.isfinite(v) or v < 0.0:
                raise ValueError(f"stage {self.name!r}: {key} must be >= 0 Pa, got {v!r}")


@dataclass(frozen=True)
class ProcessSchedule:
    """Piecewise-linear temperature and pressure history made of consecutive stages.

    ``temperature(t)``, ``pressure(t)`` accept scalars or arrays of time [s];
    ``stage_index(t)`` / ``stage_name(t)`` tell which stage a time lies in (a stage owns its
    start time; the end of the last stage belongs to the last stage).
    """

    stages: tuple[Stage, ...] = field(default_factory=tuple)

    def __post_init__(self):
        if len(self.stages) == 0:
            raise ValueError("a ProcessSchedule needs at least one stage")
        object.__setattr__(self, "stages", tuple(self.stages))

    # -- construction -------------------------------------------------------------------------
    @classmethod
    def hot_pressing(
        cls,
        pressure: float = DEFAULT_PRESSURE,
        T_sinter: float = T_SINTER,
        hold: float = DEFAULT_HOLD,
        loading_time: float = DEFAULT_RAMP_TIME,
        heating_rate: float = DEFAULT_RATE_K_PER_MIN / 60.0,
        cooling_rate: float = DEFAULT_RATE_K_PER_MIN / 60.0,
        unloading_time: float = DEFAULT_RAMP_TIME,
        T_room: float = T_ROOM,
    ) -> "ProcessSchedule":
        """The five-stage hot-pressing protocol of SPEC 6 (rates in K/s, times in s)."""
        if T_sinter <= T_room:
            raise ValueError(f"T_sinter must exceed T_room ({T_room} K), got {T_sinter!r}")
        for key, v in (("heating_rate", heating_rate), ("cooling_rate", cooling_rate)):
            if not np.isfinite(v) or v <= 0:
                raise ValueError(f"{key} must be > 0 K/s, got {v!r}")
        dT = T_sinter - T_room
        return cls(
            (
                Stage("loading", loading_time, T_room, T_room, 0.0, pressure),
                Stage("heating", dT / heating_rate, T_room, T_sinter, pressure, pressure),
                Stage("sintering", hold, T_sinter, T_sinter, pressure, pressure),
                Stage("cooling", dT / cooling_rate, T_sinter, T_room, pressure, pressure),
                Stage("unloading", unloading_time, T_room, T_room, pressure, 0.0),
            )
        )

    @classmethod
    def loading_only(
        cls, pressure: float, duration: float = 60.0, T: float = T_ROOM
    ) -> "ProcessSchedule":
        """Room-temperature compaction: pressure ramps linearly 0 -> ``pressure``."""
        return cls((Stage("loading", duration, T, T, 0.0, pressure),))

    # -- queries ------------------------------------------------------------------------------
    @property
    def boundaries(self) -> np.ndarray:
        """Stage start times and the final end time, shape (n_stages + 1,)."""
        return np.concatenate([[0.0], np.cumsum([s.duration for s in self.stages])])

    @property
    def duration(self) -> float:
        return float(self.boundaries[-1])

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(s.name for s in self.stages)

    def stage_index(self, t):
        t = np.asarray(t, dtype=float)
        idx = np.searchsorted(self.boundaries, t, side="right") - 1
        return np.clip(idx, 0, len(self.stages) - 1)

    def stage_name(self, t) -> str:
        return self.stages[int(self.stage_index(float(t)))].name

    def _interp(self, t, a: str, b: str):
        t = np.asarray(t, dtype=float)
        idx = self.stage_index(t)
        t0 = self.boundaries[idx]
        dur = np.array([s.duration for s in self.stages])[idx]
        xa = np.array([getattr(s, a) for s in self.stages])[idx]
        xb = np.array([getattr(s, b) for s in self.stages])[idx]
        w = np.clip((t - t0) / dur, 0.0, 1.0)
        out = xa + w * (xb - xa)
        return float(out) if out.ndim == 0 else out

    def temperature(self, t):
        """Prescribed uniform temperature [K] at time ``t`` [s]."""
        return self._interp(t, "T_start", "T_end")

    def pressure(self, t):
        """Prescribed punch pressure [Pa] at time ``t`` [s]."""
        return self._interp(t, "p_start", "p_end")

    def first_time_at_temperature(self, T: float) -> float | None:
        """Earliest time at which the temperature reaches ``T`` (None if never)."""
        b = self.boundaries
        for k, s in enumerate(self.stages):
            lo, hi = min(s.T_start, s.T_end), max(s.T_start, s.T_end)
            if s.T_start >= T:
                return float(b[k])
            if lo <= T <= hi and s.T_end != s.T_start:
                return float(b[k] + s.duration * (T - s.T_start) / (s.T_end - s.T_start))
        return None

    def window_at_or_above(self, T: float) -> tuple[float, float] | None:
        """``(t_on, t_off)``: the first and the last time [s] at which the temperature is at or
        above ``T`` [K] (``None`` if never), checked to be one window (the temperature does not
        fall below ``T`` between them; ``ValueError`` otherwise)."""
        t_on = self.first_time_at_temperature(T)
        if t_on is None:
            return None
        b = self.boundaries
        t_off = float(b[-1])
        for k in range(len(self.stages) - 1, -1, -1):
            s = self.stages[k]
            if max(s.T_start, s.T_end) < T:
                t_off = float(b[k])
                continue
            if s.T_end < T:  # falls through T in this stage
                t_off = float(b[k] + s.duration * (T - s.T_start) / (s.T_end - s.T_start))
            break
        ts = np.concatenate([b[(b > t_on) & (b < t_off)], [0.5 * (t_on + t_off)]])
        if np.any(self.temperature(ts) < T - 1e-9 * max(abs(T), 1.0)):
            raise ValueError(
                f"the schedule's temperature falls below {T:.2f} K between {t_on:g} and {t_off:g} "
                "s: "
                "more than one window at or above it"
            )
        return float(t_on), float(t_off)

    def scaled(self, time_scaling: float) -> "ProcessSchedule":
        """The same schedule with every duration divided by ``time_scaling`` (SPEC 4)."""
        if not np.isfinite(time_scaling) or time_scaling <= 0:
            raise ValueError(f"time_scaling must be > 0, got {time_scaling!r}")
        return ProcessSchedule(
            tuple(
                Stage(s.name, s.duration / time_scaling, s.T_start, s.T_end, s.p_start, s.p_end)
                for s in self.stages
            )
        )

    def sample(self, n_per_stage: int = 50):
        """Times, temperatures, pressures and stage names on a grid, for plots and tables."""
        ts = []
        b = self.boundaries
        for k in range(len(self.stages)):
            ts.append(
                np.linspace(b[k], b[k + 1], n_per_stage, endpoint=(k == len(self.stages) - 1))
            )
        t = np.concatenate(ts)
        return (
            t,
            self.temperature(t),
            self.pressure(t),
            [self.stages[i].name for i in self.stage_index(t)],
        )
