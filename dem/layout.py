"""Slots of the packed float arrays the kernels read and write, by name.

The kernels take small contiguous float arrays for parameters and controller state (numba passes
them without boxing); every slot is named here, once. The contact history columns and the
sintering parameters are named in :mod:`dem.sintering` (``H_*``, ``S_*``), next to the law that
uses them.

Flags stored in these arrays hold exactly ``0.0`` (off) or ``1.0`` (on).
"""
from __future__ import annotations

# contact-law parameters ``prm`` (Simulation.prm, from ContactModel.params)
P_E_STAR = 0        # E* of two particles, Eq. 6 [Pa]
P_G_STAR = 1        # G* of two particles (Mindlin) [Pa]
P_E = 2             # Young's modulus E [Pa]
P_BETA = 3          # stiffness scaling beta of the linear model [-]
P_XI = 4            # damping ratio xi, Eq. 9 [-]
P_MU = 5            # friction coefficient mu [-]
P_E_STAR_WALL = 6   # E* of a particle on a rigid wall [Pa]
P_G_STAR_WALL = 7   # G* of a particle on a rigid wall [Pa]
N_PRM = 8

# pressure servo of a plane wall ``servo`` (Simulation.set_servo; see dem.kernels.advance)
SV_WALL = 0         # index of the controlled wall; < 0: servo off
SV_AREA = 1         # area the pressure acts on [m^2]
SV_P_START = 2      # target pressure at SV_T_START [Pa]
SV_P_END = 3        # target pressure at SV_T_END [Pa]
SV_T_START = 4      # start of the linear pressure ramp [s]
SV_T_END = 5        # end of the ramp [s]
SV_V_MAX = 6        # largest wall speed [m/s]
SV_BAND = 7         # pressure error that asks for the full speed [Pa]
SV_ALPHA = 8        # relaxation fraction of the wall velocity per step [-]
N_SERVO = 9

# temperature ``thermal``: T(t) = T_a + T_rate (t - t_a), radii r_0 (1 + alpha (T - T_0))
TH_ALPHA = 0        # linear thermal expansion coefficient alpha [1/K]
TH_T0 = 1           # reference temperature T_0 of the radii r_0 [K]
TH_TA = 2           # temperature T_a at the time t_a [K]
TH_TIME_A = 3       # time t_a [s]
TH_RATE = 4         # heating rate T_rate [K/s]
N_THERMAL = 5

# wall forces ``wforce[w]``: 0..2 the force on the wall [N], then:
WF_NORMAL = 3       # sum of the normal force magnitudes on the wall [N]
N_WFORCE = 4

# diagnostics ``diag``
D_EEL = 0      # elastic energy in contacts [J]
D_KE = 1       # translational kinetic energy (fluctuating velocities) [J]
# slot 2 is free (rotational kinetic energy is included in D_KE)
D_NC = 3       # number of particle-particle contacts
D_NW = 4       # number of particle-wall contacts
D_KM = 5       # max k_n / m_eff over contacts [1/s^2]
D_DMAX = 6     # max overlap / r_eff
D_SLIDE = 7    # number of sliding contacts
D_SERVO_P = 8  # measured servo pressure [Pa]
D_SERVO_T = 9  # target servo pressure [Pa]
N_DIAG = 10

# cell servo ``cservo`` (stress control of a periodic cell, dem.kernels.cell_servo_update)
CS_ACTIVE, CS_BAND, CS_RATE, CS_ALPHA, CS_TAUI = 0, 1, 2, 3, 4
CS_MASK = 5      # 9 entries: 1 where the component (a, b) is stress-controlled
CS_TARGET = 14   # 9 entries: target Cauchy stress [Pa] (tension positive)
CS_INT = 23      # 9 entries: time integral of the normalised error [s]
CS_FILT = 32     # 9 entries: filtered measured stress [Pa]
CS_RAW = 41      # 9 entries: stress of the last step [Pa]
CS_SUM = 50      # 9 entries: sum of the per-step stress since the caller last cleared it [Pa]
CS_NSUM = 59     # number of steps in that sum
N_CSERVO = 60
