"""Adaptive time scaling from a target inertia number (SPEC 4), written once for every driver.

A driver runs its process in chunks of simulated steps. Before a chunk it asks the controller for
the chunk's length and factor; after it, it measures a strain rate, forms the inertia number
``I = |eps_dot| d sqrt(rho_s / p)`` and asks for the next factor ``s_t``. The pieces:

Landing chunk (:func:`landing_chunk`)
    A chunk is ``chunk_steps`` steps at the factor ``s_t``, covering ``n s_t dt`` of physical
    time. When the next record (or stage end) is nearer, ``remaining <= n s_t dt``, the chunk is
    shortened to ``n = max(1, ceil(remaining / (s_t dt)))`` steps and run at the smaller factor
    ``s_c = remaining / (n dt)``, so that it ends exactly on the mark. ``s_c`` is used for that
    chunk only; the controller keeps ``s_t``.

Strain rate, per driver
    - ``two_particle_sintering``: the approach rate of the last chunk,
      ``|delta_b - delta_a| / (n dt) / (2R)`` (simulated), divided by the chunk's factor ``s_c``
      (physical); ``p = max(N + F_s, 1e-30) / (2R)^2``.
    - ``hot_pressing``: the least-squares slope of ``ln h`` against physical time over the chunk
      ends of the last ``rate_window`` steps of the current stage (:class:`LogRateWindow`; it
      starts afresh with every stage), plus the thermal rate ``alpha |dT/dt|`` of the schedule;
      ``I`` is taken at ``s_t`` times that rate, with ``p`` the target pressure at the chunk end
      floored at 5 % of the largest.
    - ``RVE.run``: the norm of the cell's logarithmic strain rate over the last chunk,
      ``|sym log(H_b H_a^-1)| / dt_chunk`` (simulated, so at the chunk's factor ``s_c``), with the
      reference stress ``p_ref``.

Update rule (:func:`clipped_factor`)
    The proposed factor is clipped to ``[s / f, s f]`` about a reference factor ``s``; without a
    measurable rate the factor grows by ``f``.

    - ``two_particle_sintering``: the factor at which the physical rate has the target inertia
      number, ``I_target / (t_I eps_dot)`` with ``t_I = 2R sqrt(rho_s / p)``
      (:func:`factor_for_rate`); ``s = s_t``, ``f = 2`` per chunk (``0.5x .. 2x``), so a shortened
      landing chunk does not pull the factor down.
    - ``hot_pressing``: ``s_t I_target / I`` (:func:`rescaled_factor`); ``s = s_t``,
      ``f = 2^(n / 200)``: at most 2x per 200 steps, whatever the chunk length. Before every chunk
      the factor is capped at ``duration / (min_steps_per_stage dt)`` of the current stage, so that
      every stage takes at least ``min_steps_per_stage`` steps.
    - ``RVE.run``: ``s_c I_target / I``; ``s = s_c`` (the chunk's own factor), ``f = 2`` per chunk.
      Only stress and mixed controls (or a zero strain rate) adapt; a pure strain-rate control
      keeps the exact factor ``rate_target / |D|`` and a run below the switch temperature keeps its
      fixed factor.

The controller's state (factor and rate window) is plain floats and lists, so a driver can write
it into a checkpoint and restore it bit for bit.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "inertia_number",
    "landing_chunk",
    "clipped_factor",
    "rescaled_factor",
    "factor_for_rate",
    "least_squares_slope",
    "LogRateWindow",
    "TimeScalingController",
]


def inertia_number(strain_rate, d, density, pressure):
    """Inertia number ``I = |eps_dot| d sqrt(rho / p)`` (SPEC 4).

    Parameters
    ----------
    strain_rate : float
        Strain rate ``eps_dot`` [1/s] (simulated time for the simulated ``I``).
    d : float
        Particle diameter [m].
    density : float
        Solid density ``rho`` [kg/m^3], with the mass scaling.
    pressure : float
        Confining pressure ``p`` [Pa], floored at 1e-30.

    Returns
    -------
    float
        ``I`` [1].
    """
    return abs(strain_rate) * d * math.sqrt(density / max(pressure, 1e-30))


def landing_chunk(remaining, factor, dt, n):
    """Length and factor of the next chunk, shortened to land exactly on a mark.

    Parameters
    ----------
    remaining : float
        Physical time to the next mark (record or stage end) [s].
    factor : float
        The controller's time-scaling factor ``s_t`` [1].
    dt : float
        The simulated time step [s].
    n : int
        The full chunk length [steps].

    Returns
    -------
    n : int
        ``n`` if the chunk ends before the mark (``remaining > n s_t dt``), else
        ``max(1, ceil(remaining / (s_t dt)))``.
    chunk_factor : float
        ``s_t``, or ``remaining / (n dt)`` for a shortened chunk (``<= s_t``).
    """
    chunk_factor = factor
    if remaining <= n * factor * dt:
        n = max(1, int(math.ceil(remaining / (factor * dt))))
        chunk_factor = remaining / (n * dt)
    return n, chunk_factor


def clipped_factor(proposed, reference, limit):
    """The proposed factor clipped to ``[reference / limit, reference limit]``.

    Parameters
    ----------
    proposed : float or None
        The factor the measured rate asks for [1]; ``None`` when no rate was measured: the factor
        then grows by ``limit``.
    reference : float
        The factor the limits are taken about [1].
    limit : float
        The largest change ``f >= 1`` of this update [1].

    Returns
    -------
    float
        The new factor [1].
    """
    if proposed is None:
        return reference * limit
    return float(np.clip(proposed, reference / limit, reference * limit))


def rescaled_factor(factor, inertia, inertia_target):
    """``s I_target / I``: the factor that brings the inertia number ``I``, measured at ``s``, to
    ``I_target``; ``None`` for ``I = 0`` (no rate to measure)."""
    return factor * inertia_target / inertia if inertia > 0 else None


def factor_for_rate(rate, inertial_time, inertia_target):
    """``I_target / (t_I eps_dot)``: the factor at which the physical strain rate ``rate``
    [1/s] has the inertia number ``I_target``, for the inertial time ``t_I = d sqrt(rho_s / p)``
    [s]."""
    return inertia_target / (inertial_time * rate)


def least_squares_slope(t, y):
    """Least-squares slope of ``y`` against ``t`` (two points or more; 0 if ``t`` does not
    advance)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    tc = t - t.mean()
    den = float(np.dot(tc, tc))
    return float(np.dot(tc, y - y.mean()) / den) if den > 0 else 0.0


class LogRateWindow:
    """The logarithmic rate ``d ln h / dt`` over the last ``steps`` steps of one stage.

    Holds the chunk ends of the current stage: physical time ``t`` [s], ``ln h`` and the step
    number ``k``; a point leaves once the next one is ``steps`` or more steps old (two points
    stay). A new stage starts it afresh.

    Parameters
    ----------
    steps : int
        Window length [steps].
    """

    def __init__(self, steps):
        self.steps = int(steps)
        self.stage = -1
        self.t, self.lnh, self.k = [], [], []

    def start(self, stage, t, h, step):
        """A new stage ``stage`` from time ``t`` [s], height ``h`` [m] and step ``step``."""
        self.stage, self.t, self.k = stage, [t], [step]
        self.lnh = [math.log(h)]

    def add(self, t, h, step):
        """The state at a chunk end: time ``t`` [s], height ``h`` [m], step ``step``."""
        self.t.append(t)
        self.lnh.append(math.log(h))
        self.k.append(step)
        while len(self.k) > 2 and self.k[1] <= step - self.steps:
            del self.t[0], self.lnh[0], self.k[0]

    def rate(self):
        """``|d ln h / dt|`` [1/s]: the least-squares slope over the window."""
        return abs(least_squares_slope(self.t, self.lnh))

    def state(self):
        """The window as checkpoint entries (``win_stage``, ``win_t``, ``win_lnh``, ``win_k``)."""
        return {
            "win_stage": self.stage,
            "win_t": np.asarray(self.t, dtype=float),
            "win_lnh": np.asarray(self.lnh, dtype=float),
            "win_k": np.asarray(self.k, dtype=np.int64),
        }

    def restore(self, extra):
        """Restore from the entries of :meth:`state`."""
        self.stage = int(extra["win_stage"])
        self.t, self.lnh = (
            np.atleast_1d(extra["win_t"]).tolist(),
            np.atleast_1d(extra["win_lnh"]).tolist(),
        )
        self.k = [int(x) for x in np.atleast_1d(extra["win_k"])]


SERVO_CUT = 8.0  # largest cut of the factor per update when a pressure servo is saturated


class TimeScalingController:
    """The time-scaling factor ``s_t`` of a chunked driver, steered to a target inertia number.

    Parameters
    ----------
    factor : float
        The initial factor ``s_t`` [1].
    inertia_target : float
        The target inertia number ``I_target`` [1].
    chunk_steps : int
        The full chunk length [steps].
    max_change : float
        The largest change of the factor per update (per chunk), or per ``change_steps`` steps [1].
    change_steps : float or None
        With a value, the limit of an ``n``-step chunk is ``max_change^(n / change_steps)``.
    about_chunk : bool
        Clip about the factor of the last chunk (a shortened landing chunk then lowers the
        limits) instead of the controller's factor.
    window : LogRateWindow or None
        The rate window of a driver that filters its rate over several chunks.

    Attributes
    ----------
    factor : float
        ``s_t``, the factor of the next full chunk.
    chunk_factor : float
        The factor of the last planned chunk.
    n : int
        The length of the last planned chunk [steps].
    """

    def __init__(
        self,
        factor,
        inertia_target,
        chunk_steps,
        *,
        max_change=2.0,
        change_steps=None,
        about_chunk=False,
        window: LogRateWindow | None = None,
    ):
        self.factor = factor
        self.inertia_target = inertia_target
        self.chunk_steps = chunk_steps
        self.max_change = max_change
        self.change_steps = change_steps
        self.about_chunk = about_chunk
        self.window = window
        self.chunk_factor = factor
        self.n = chunk_steps

    def cap(self, factor_max):
        """Cap the factor at ``factor_max`` (e.g. the one that leaves a stage enough steps)."""
        self.factor = min(self.factor, factor_max)

    def plan(self, remaining, dt):
        """The next chunk: ``(n, s_c)`` of :func:`landing_chunk` for ``remaining`` [s] of physical
        time to the next mark (``None``: no mark, a full chunk) and the step ``dt`` [s]."""
        if remaining is None:
            self.n, self.chunk_factor = self.chunk_steps, self.factor
        else:
            self.n, self.chunk_factor = landing_chunk(remaining, self.factor, dt, self.chunk_steps)
        return self.n, self.chunk_factor

    def limit(self):
        """The largest change ``f`` of the factor after the last chunk."""
        if self.change_steps is None:
            return self.max_change
        return self.max_change ** (self.n / self.change_steps)

    @property
    def reference(self):
        """The factor the limits are taken about."""
        return self.chunk_factor if self.about_chunk else self.factor

    def update(self, proposed):
        """Set the factor to ``proposed`` clipped by :func:`clipped_factor` (``None``: grow)."""
        self.factor = clipped_factor(proposed, self.reference, self.limit())
        return self.factor

    def update_from_inertia(self, inertia, load_ratio=None):
        """Set the factor from the inertia number ``I`` measured at the reference factor:
        ``s I_target / I`` (:func:`rescaled_factor`), clipped.

        Parameters
        ----------
        inertia : float
            The inertia number ``I`` [1] measured at the reference factor.
        load_ratio : float or None
            For a driver with a pressure servo: the measured load over its target [1], given only
            when the servo is saturated (short of its target by more than its proportional band,
            the punch at its speed limit). The measured rate is then the servo's speed limit, not
            the material's, so ``I`` says nothing about the time scaling; the factor is cut to
            ``s min(1/2, max(load_ratio, 1 / SERVO_CUT))`` (at least halved, at most cut
            ``SERVO_CUT``
            x per update, past the usual limit), so that the load comes back within a few chunks.

        Returns
        -------
        float
            The new factor ``s_t``.
        """
        if load_ratio is not None:
            self.factor = self.reference * min(0.5, max(float(load_ratio), 1.0 / SERVO_CUT))
            return self.factor
        return self.update(rescaled_factor(self.reference, inertia, self.inertia_target))

    def state(self):
        """The controller as checkpoint entries: ``s_t`` and the window's
        (:meth:`LogRateWindow.state`)."""
        out = {"s_t": self.factor}
        if self.window is not None:
            out.update(self.window.state())
        return out

    def restore(self, extra):
        """Restore from the entries of :meth:`state`."""
        self.factor = float(extra["s_t"])
        if self.window is not None:
            self.window.restore(extra)
