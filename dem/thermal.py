"""Temperature, thermal expansion and the sintering stage of a DEM simulation (SPEC 3.2, 3.3).

:class:`Thermal` is a part of :class:`dem.simulation.Simulation`: the prescribed temperature
history (slots ``TH_*`` of ``thermal``), the switch to the contact state machine of
:mod:`dem.sintering` (its parameters ``sprm``) and the per-contact sintering state.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from . import layout
from . import sintering as SN
from .material import K_BOLTZMANN, R_GAS
from .state import SimState


class Thermal:
    """Temperature and sintering of :class:`dem.simulation.Simulation` (see the module
    docstring).

    Parameters
    ----------
    state : SimState
        Reads ``thermal``, ``t``, ``material``, ``contact``, ``radius0``, ``sprm``, ``pi``,
        ``hist`` and ``pos``; writes ``thermal`` and ``radius`` (in place), ``sprm``, ``hist``,
        ``friction_on`` and ``omega``.
    """

    def __init__(self, state: SimState):
        self.state = state

    def temperature(self, t=None):
        """The prescribed temperature, ``T_a + T_rate (t - t_a)`` (slots ``TH_*``).

        Parameters
        ----------
        t : float, optional
            Time [s]; default the simulation's current time.

        Returns
        -------
        float
            Temperature [K].
        """
        th = self.state.thermal
        return float(
            th[layout.TH_TA]
            + th[layout.TH_RATE] * ((self.state.t if t is None else t) - th[layout.TH_TIME_A])
        )

    def set_temperature(self, T, rate=0.0):
        """Prescribe a uniform temperature from now on; the radii follow at once (SPEC 3.2).

        Parameters
        ----------
        T : float
            Temperature now [K], below the melting point once sintering is enabled.
        rate : float
            Heating rate [K/s of simulated time].
        """
        if not np.isfinite(T) or T <= 0:
            raise ValueError(f"temperature must be > 0 K, got {T!r}")
        st = self.state
        if st.sprm is not None and T >= st.material.melting_point:
            raise ValueError(
                f"temperature {T} K is at or above the melting point {st.material.melting_point} K"
            )
        st.thermal[[layout.TH_TA, layout.TH_TIME_A, layout.TH_RATE]] = (T, st.t, rate)
        st.radius[:] = st.radius0 * (
            1.0 + st.thermal[layout.TH_ALPHA] * (T - st.thermal[layout.TH_T0])
        )

    def enable_sintering(
        self, *, time_scaling=1.0, law=None, cap=None, tensile_strength=0.0, c_neck=None, rstar=None
    ):
        """Switch on the contact state machine of SPEC 3.3 (Maxwell contact above 0.5 T_m).

        ``time_scaling`` s_t multiplies D_eff (SPEC 4); ``law`` the sintering law, one of
        ``dem.sintering.LAWS``: ``"coble_min"`` (default), ``"kratos"``, ``"paper"`` (Eqs. 17-20
        as printed), ``"paper_half"`` (the other reading of Eq. 18); ``cap`` what happens at the
        neck cap ``a_max``: ``"creep"`` (default), ``"stop"``, ``"none"`` (see
        :mod:`dem.sintering`);
        ``tensile_strength`` sigma_t [Pa] of bonds after sintering (0: unbreakable).
        ``c_neck``, ``rstar``: deprecated, mapped to a law (2 and "min": coble_min; 2 and "r_eff":
        paper)."""
        m = self.state.material
        law = sintering_law(law, c_neck, rstar)
        cap = SN.DEFAULT_CAP if cap is None else cap
        if cap not in SN.CAPS:
            raise ValueError(
                f"contact.neck_cap must be one of {', '.join(map(repr, SN.CAPS))}, got {cap!r}"
            )
        if not np.isfinite(time_scaling) or time_scaling <= 0:
            raise ValueError(f"numerics.time_scaling must be > 0, got {time_scaling!r}")
        if not np.isfinite(tensile_strength) or tensile_strength < 0:
            raise ValueError(f"contact.tensile_strength must be >= 0, got {tensile_strength!r}")
        half = 0.5 * m.dihedral_angle
        sprm = np.zeros(SN.N_SPRM)
        sprm[SN.S_GAMMA] = m.surface_energy
        sprm[SN.S_SIN_HALF], sprm[SN.S_COS_HALF] = math.sin(half), math.cos(half)
        sprm[SN.S_LAW], sprm[SN.S_CAP] = SN.LAWS[law], SN.CAPS[cap]
        sprm[SN.S_SIGMA_T] = tensile_strength
        sprm[SN.S_D0_GB] = m.D0_gb * m.gb_width * m.atomic_volume / K_BOLTZMANN
        sprm[SN.S_DH_R] = m.dH_gb / R_GAS
        sprm[SN.S_TIME_SCALING] = time_scaling
        sprm[SN.S_T_SWITCH] = m.T_switch
        st = self.state
        st.sprm = sprm
        hist = np.zeros((len(st.pi), SN.N_HIST))
        hist[:, SN.H_FT : SN.H_FT + 3] = st.hist[:, SN.H_FT : SN.H_FT + 3]
        st.hist = hist
        st.friction_on = st.contact.friction > 0
        if st.omega is None and st.contact.rotation:
            st.omega = np.zeros_like(st.pos)

    @property
    def time_scaling(self):
        return 1.0 if self.state.sprm is None else float(self.state.sprm[SN.S_TIME_SCALING])

    @property
    def sintering_law(self):
        """The name of the sintering law in use (None before :meth:`enable_sintering`)."""
        return (
            None
            if self.state.sprm is None
            else {v: k for k, v in SN.LAWS.items()}[int(self.state.sprm[SN.S_LAW])]
        )

    @property
    def neck_cap(self):
        """The neck-cap behaviour in use (None before :meth:`enable_sintering`)."""
        return (
            None
            if self.state.sprm is None
            else {v: k for k, v in SN.CAPS.items()}[int(self.state.sprm[SN.S_CAP])]
        )

    @time_scaling.setter
    def time_scaling(self, s):
        if self.state.sprm is None:
            raise ValueError("time scaling applies to sintering: call enable_sintering() first")
        if not np.isfinite(s) or s <= 0:
            raise ValueError(f"numerics.time_scaling must be > 0, got {s!r}")
        self.state.sprm[SN.S_TIME_SCALING] = float(s)

    @property
    def sintering_active(self):
        return self.state.sprm is not None and self.temperature() >= self.state.sprm[SN.S_T_SWITCH]

    def contact_state(self):
        """Per listed pair: state (0 KV, 1 sintering, 2 bonded, 3 at the neck cap with cap "stop"),
        N_M, delta_v, neck radius a."""
        if self.state.sprm is None:
            z = np.zeros(len(self.state.pi))
            return z, z, z, z
        h = self.state.hist
        return (
            h[:, SN.H_STATE].copy(),
            h[:, SN.H_NM].copy(),
            h[:, SN.H_DV].copy(),
            np.sqrt(h[:, SN.H_A2]),
        )


def sintering_law(law=None, c_neck=None, rstar=None) -> str:
    """The name of a sintering law (``dem.sintering.LAWS``), from ``law`` or from the deprecated
    options ``c_neck`` / ``rstar`` (``c_neck = 2`` with ``rstar = "min"``: ``"coble_min"``, with
    ``"r_eff"``: ``"paper"``); ``None`` everywhere gives the default
    ``dem.sintering.DEFAULT_LAW``."""
    if c_neck is not None or rstar is not None:
        c = 2.0 if c_neck is None else float(c_neck)
        r = "min" if rstar is None else rstar
        if r not in ("min", "r_eff"):
            raise ValueError(f"contact.sintering_radius must be 'min' or 'r_eff', got {rstar!r}")
        if c != 2.0:
            raise ValueError(
                f"contact.neck_coefficient = {c_neck!r} (a^2 = c R* delta) is no longer offered: "
                "c = 1 is neither the printed law nor the authors' code; use contact.sintering_law "
                "'paper', 'paper_half', 'kratos' or 'coble_min'"
            )
        mapped = "coble_min" if r == "min" else "paper"
        if law is not None and law != mapped:
            raise ValueError(
                f"contact.sintering_law = {law!r} contradicts the deprecated c_neck = {c_neck!r}, "
                f"rstar = {rstar!r} (= {mapped!r}); give the law only"
            )
        warnings.warn(
            f"c_neck / rstar are deprecated: use law={mapped!r}", DeprecationWarning, stacklevel=3
        )
        return mapped
    law = SN.DEFAULT_LAW if law is None else law
    if law not in SN.LAWS:
        raise ValueError(
            f"contact.sintering_law must be one of {', '.join(map(repr, SN.LAWS))}, got {law!r}"
        )
    return law
