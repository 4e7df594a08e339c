"""LAMMPS reference runs for the multisinter DEM throughput benchmark.

This module drives the stock LAMMPS binary (Debian package ``lammps``, binary
``lmp``) on exactly the scene our numba engine runs, so both codes can be timed
on the same packing, the same time step and the same machine in the same
benchmark run.  Nothing here imports the ``dem`` package.

Public API
----------
``lammps_available()``
    path of the ``lmp`` binary, or ``None``.
``lammps_info()``
    version string, installed packages, parallel back-ends.
``run_lammps(positions, radii, box, *, dt, nsteps, ...)``
    timed LAMMPS run of a periodic sphere packing from rest; returns a dict.
``lammps_dense_packing(n, r_min, r_max, solid_fraction=0.64, seed=0)``
    dense periodic packing made by LAMMPS itself (random sequential insertion
    at low density with numpy, then ``fix deform`` compression in LAMMPS).
``critical_timestep(positions, radii, box, ...)``
    Hertz critical step of the stiffest contact of a packing.

Command line: ``python benchmarks/lammps_reference.py --help``.

Contact law: what matches and what differs
------------------------------------------
Ours (multisinter DEM), for a contact with overlap delta, effective radius
r_eff = r_i r_j / (r_i + r_j) and effective mass m_eff = m_i m_j / (m_i + m_j):

* normal elastic  F_ne = 4/3 E* sqrt(r_eff) delta^1.5,   1/E* = 2 (1 - nu^2) / E
* tangent stiffness k_n = dF_ne/d delta = 2 E* sqrt(r_eff delta) = 2 E* a,
  with a = sqrt(r_eff delta) the Hertz contact radius
* normal damping  F_nd = c_n delta_dot,  c_n = 2 xi sqrt(m_eff k_n)
* tangential      incremental spring, dF_t = -k_t v_t dt,
  k_t = 8 G* a with the Mindlin 1/G* = 2 * 2 (2 - nu)(1 + nu) / E,
  Coulomb cap |F_t| <= mu N.

LAMMPS 29Sep2021 ``pair_style granular`` (read from src/GRANULAR/pair_granular.cpp
of that release line and checked with :func:`contact_law_check`):

* ``hertz/material E eta nu``: F_ne = 4/3 E_eff a delta with
  1/E_eff = (1-nu_i^2)/E_i + (1-nu_j^2)/E_j  -> identical to ours.
* ``damping tsuji``: F_nd = alpha(e) sqrt(m_eff * 4/3 E_eff a) * v_n, where the
  ``eta`` argument e is turned into
  alpha(e) = 1.2728 - 4.2783 e + 11.087 e^2 - 22.348 e^3 + 27.467 e^4
             - 18.022 e^5 + 4.8218 e^6.
  LAMMPS uses the *secant* stiffness 4/3 E* a where we use the tangent
  stiffness 2 E* a, so the two laws coincide exactly (same sqrt(m_eff a)
  scaling, same prefactor, at every overlap) when
  alpha = 2 xi sqrt(2 / (4/3)) = 2 xi sqrt(3/2)   (= 2.2045 for xi = 0.9).
  alpha(e) is monotonic on [-1, 1] but only reaches 1.2728 at e = 0, so for
  xi > 0.52 the required "coefficient of restitution" e is slightly negative
  (e = -0.1447 for xi = 0.9).  It is only the parameter of the polynomial:
  LAMMPS 2021 does not range-check it (newer releases may).
  :func:`contact_law_check` (head-on collision of two 10 um spheres at
  1 m/s, LAMMPS at dt_c/200 vs our law integrated with RK4) agrees to 0.5 %:
  xi = 0.9 with limit_damping: restitution 0.1373 vs 0.1379, max overlap
  8.645 vs 8.686 nm; xi = 0.3: 0.4227 vs 0.4231 (without clipping: both
  restitutions ~0 at xi = 0.9, 0.3347 vs 0.3352 at xi = 0.3).  The other LAMMPS
  damping models do not fit: ``viscoelastic`` (default) is eta a m_eff
  (linear in a, not sqrt(a)), ``mass_velocity`` / ``velocity`` are constant.
* ``tangential mindlin/force NULL 0.0 mu`` (default here, arguments
  ``tangential_model``, ``tangential_damping``): history holds the elastic tangential force and is
  updated incrementally, dF = -k_t v_t dt with k_t = 8 G_eff a,
  1/G_eff = 2(2-nu_i)(1+nu_i)/E_i + 2(2-nu_j)(1+nu_j)/E_j -> our k_t and our
  incremental update.  Plain ``mindlin`` (the brief's first suggestion)
  stores the tangential *displacement* and computes F_t = -k_t(a) * xi_t,
  i.e. it is not incremental in force; it costs the same.  Pass
  ``tangential_model="mindlin"`` to use it.
* ``limit_damping`` (default here, accepted by 29Sep2021): the total normal
  force is clipped at zero, as our N = max(N_e + c_n delta_dot, 0); the
  Coulomb limit is then mu * that clipped N, as ours.
* Tangential dashpot: LAMMPS adds -x_gamma_t * eta_n * v_t; our engine
  (dem/contact_laws.py, mindlin_tangential_update) has none, so the default
  x_gamma_t is 0.0 (the brief's example line had 1.0: pass
  ``tangential_damping=1.0``).  With x_gamma_t = 0, LAMMPS' slip rule (reset
  history to the capped force) is our cap.
* Differences that remain:
  - Ours re-projects the stored tangential force onto the current tangent
    plane (magnitude preserved) every step; LAMMPS does the same projection
    only when the history has a normal component; the test guarding
    this is ``|xi.n| > 1e-10 F_scrit`` in current sources, an older form used
    ``<`` (projection effectively skipped) -- which one the Debian 29Sep2021
    binary has was not checked.  Rolling and twisting resistance are off
    (LAMMPS default ``none``).
  - Time integration: LAMMPS ``fix nve/sphere`` is velocity Verlet with
    rotation (I = 2/5 m r^2); forces are evaluated with the half-step
    velocity.  Neighbour search: half lists (``newton on``), size-aware
    binning, rebuilt when an atom moved more than skin/2 (``check yes``).
  - Per contact LAMMPS evaluates: distance and one sqrt, Hertz a = sqrt(R delta),
    sqrt(m_eff k) for tsuji, the tangential relative velocity including
    rotation, the history projection/update, the Coulomb test (one more sqrt),
    forces and torques on both spheres, and the virial tally.

Critical time step
------------------
For each contact (and, as a floor against unjammed packings, one fictitious
contact of the two smallest spheres at overlap ``min_overlap_frac`` * r_eff):

    k_n  = 2 E* sqrt(r_eff * delta)          (Hertz tangent stiffness)
    dt_c = 2 sqrt(m_eff / k_n)               (undamped linearised oscillator,
                                              central-difference limit omega dt = 2)

and the packing's critical step is the minimum over contacts (the stiffest
contact: for a monodisperse packing the one with the largest overlap).  The
benchmark step is ``dt = 0.2 * dt_c``.

Stability margin (measured, 500 monodisperse spheres, phi = 0.64, jammed at
21 MPa, coordination 6.4, overlaps ~2 % of r, xi = 0.9, 3000 steps from rest):
dt_c is a single-contact bound, and a jammed packing is stiffer than one
contact.  With the default law (limit_damping, no tangential dashpot) 0.2 dt_c
is stable -- the force-balanced packing stays put (KE 1e-27 J at the end,
pressure unchanged) -- while at 0.25 and 0.3 dt_c round-off grows until the
packing rearranges (pressure falls to 12 and 10 MPa; limit_damping makes it
saturate).  Without limit_damping and with x_gamma_t = 1, 0.2 dt_c already
rearranges (21 -> 11.5 MPa) and 0.3 dt_c blows up ("Lost atoms").  Expect a
similar margin for any explicit scheme with this contact law: keep 0.2.

Pressure
--------
``thermo_style custom step ke press``: in ``units si`` ``press`` is in Pa,
positive in compression, P = (2 KE_trans / 3 + sum_contacts r_ij . f_ij / 3) / V
(kinetic part uses the thermo temperature with 3N-3 degrees of freedom).
The value reported is the one printed at the last step.

Measured (dev box: 2 cores, shared; LAMMPS 29Sep2021 Debian; default law;
phi = 0.64; dt = 0.2 dt_c; from rest; particle-steps/s from the Loop time)
-----------------------------------------------------------------------------
scene (packings from lammps_dense_packing, 20000 = 2x2x2 tiles of 2500)
                        Z     dt [s]    steps   1 proc     2 MPI ranks
mono 10 um,   N=2000   6.60  2.80e-9   5000    2.65e6     3.45e6 (4.45e6 *)
poly 5-15 um, N=2000   2.69  6.98e-9   5000    8.01e6     1.05e7
mono 10 um,   N=20000  6.48  3.01e-9   1000    2.46e6     4.91e6 (500 steps)
poly 5-15 um, N=20000  4.31  5.44e-9   1000    3.36e6     6.05e6 (300 steps)
(*) with x_gamma_t = 1 and no limit_damping, on an idle host; the 3.45e6 run
had 0.8 CPU-s of other load.  Pair is 90-94 % of the serial loop time.  The
poly packings are below jamming at 0.64 (few, tiny overlaps; dt_c of N=2000
hit the floor), so they are cheaper per particle; the mono ones are jammed
(P = 24-32 MPa) and static from rest, hence 0-3 neighbour rebuilds.
Reproduce: ``python benchmarks/lammps_reference.py --n 2000 20000 --poly``.

Parallel runs
-------------
The Debian 2021 build has no OPENMP package (and no ``granular/omp`` pair
style exists in any LAMMPS version we know of, so ``-sf omp`` would thread only
``fix nve/sphere``).  ``threads > 1`` therefore uses, in order: the OPENMP
suffix if the binary has OPENMP *and* a ``granular/omp`` pair style; MPI via
``mpirun -np threads`` (spatial domain decomposition) if ``mpirun`` exists;
OPENMP suffix without a threaded pair style; otherwise
:class:`LammpsUnavailableError`.  Force one with ``parallel="omp"|"mpi"``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import re
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

__all__ = [
    "LammpsError",
    "LammpsUnavailableError",
    "lammps_available",
    "lammps_info",
    "run_lammps",
    "lammps_dense_packing",
    "critical_timestep",
    "contact_pairs",
    "tsuji_alpha",
    "tsuji_cor_for_damping_ratio",
    "pair_coeff_line",
    "contact_law_check",
]

# NiAl defaults (SI), shared by every entry point
DENSITY = 5910.0
YOUNG = 183e9
POISSON = 0.318
FRICTION = 0.02
DAMPING_RATIO = 0.9

_TSUJI = (1.2728, -4.2783, 11.087, -22.348, 27.467, -18.022, 4.8218)


class LammpsError(RuntimeError):
    """LAMMPS ran but failed; the message carries the tail of its log."""


class LammpsUnavailableError(RuntimeError):
    """No LAMMPS binary, or the requested parallel mode is not available."""


# --------------------------------------------------------------------------
# binary discovery
# --------------------------------------------------------------------------
def lammps_available() -> str | None:
    """Path of the LAMMPS binary (``$LAMMPS_BINARY``, ``lmp``, ``lmp_serial``,
    ``lmp_mpi``), or ``None``."""
    env = os.environ.get("LAMMPS_BINARY")
    if env:
        p = shutil.which(env) or (env if os.access(env, os.X_OK) else None)
        if p:
            return p
    for name in ("lmp", "lmp_serial", "lmp_mpi", "lammps"):
        p = shutil.which(name)
        if p:
            return p
    return None


@functools.lru_cache(maxsize=4)
def lammps_info(binary: str | None = None) -> dict:
    """Parse ``lmp -h``: version, installed packages, styles, parallel modes."""
    binary = binary or lammps_available()
    if binary is None:
        raise LammpsUnavailableError("no LAMMPS binary found (apt-get install lammps)")
    out = subprocess.run(
        [binary, "-h"],
        capture_output=True,
        text=True,
        timeout=60,
        stdin=subprocess.DEVNULL,
        env=_lmp_env(1),
    ).stdout
    version = None
    m = re.search(r"Large-scale Atomic/Molecular Massively Parallel Simulator - (.+)", out)
    if m:
        version = m.group(1).strip()
    packages: list[str] = []
    m = re.search(r"Installed packages:\s*\n(.*?)\n\s*\n", out, re.S)
    if m:
        packages = m.group(1).split()

    def styles(title: str) -> list[str]:
        mm = re.search(r"\* " + re.escape(title) + r":\s*\n(.*?)(?:\n\* |\Z)", out, re.S)
        return mm.group(1).split() if mm else []

    pair_styles = styles("Pair styles")
    mpirun = shutil.which("mpirun") or shutil.which("mpiexec")
    return {
        "binary": binary,
        "version": version,
        "packages": packages,
        "granular": "GRANULAR" in packages and "granular" in pair_styles,
        "openmp": "OPENMP" in packages or "USER-OMP" in packages,
        "granular_omp": "granular/omp" in pair_styles,
        "mpirun": mpirun,
        "mpi_line": next((ln.strip() for ln in out.splitlines() if ln.startswith("MPI")), None),
    }


def _lmp_env(omp_threads: int) -> dict:
    env = dict(os.environ)
    env["OMP_NUM_THREADS"] = str(omp_threads)
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT", "1")
        env.setdefault("OMPI_ALLOW_RUN_AS_ROOT_CONFIRM", "1")
    return env


def _launch_command(
    info: dict, threads: int, parallel: str
) -> tuple[list[str], list[str], str, dict]:
    """(prefix, lmp suffix args, mode, env) for the requested thread count."""
    lmp = info["binary"]
    if threads < 1:
        raise ValueError("threads must be >= 1")
    if threads == 1 and parallel in ("auto", "serial"):
        return [lmp], [], "serial", _lmp_env(1)
    want = parallel
    if want == "auto":
        if info["openmp"] and info["granular_omp"]:
            want = "omp"
        elif info["mpirun"]:
            want = "mpi"
        elif info["openmp"]:
            want = "omp"
        else:
            raise LammpsUnavailableError(
                f"threads={threads} requested but this LAMMPS has neither the OPENMP "
                "package nor an mpirun to run it with"
            )
    if want == "omp":
        if not info["openmp"]:
            raise LammpsUnavailableError("LAMMPS was built without the OPENMP package")
        return [lmp], ["-sf", "omp", "-pk", "omp", str(threads)], "openmp", _lmp_env(threads)
    if want == "mpi":
        if not info["mpirun"]:
            raise LammpsUnavailableError("mpirun/mpiexec not found")
        prefix = [info["mpirun"], "-np", str(threads)]
        if "mpirun" in os.path.basename(info["mpirun"]):
            # Open MPI: allow root, never fail on slot counting, don't pin
            prefix += ["--oversubscribe", "--bind-to", "none"]
            if hasattr(os, "geteuid") and os.geteuid() == 0:
                prefix.append("--allow-run-as-root")
        return prefix + [lmp], [], "mpi", _lmp_env(1)
    raise ValueError(f"unknown parallel mode {parallel!r}")


# --------------------------------------------------------------------------
# contact law helpers
# --------------------------------------------------------------------------
def effective_modulus(E: float, nu: float) -> float:
    """E* for two identical spheres: 1/E* = 2 (1 - nu^2) / E."""
    return E / (2.0 * (1.0 - nu * nu))


def mindlin_shear_modulus(E: float, nu: float) -> float:
    """Mindlin G* for two identical spheres: 1/G* = 2 * 2 (2-nu)(1+nu) / E."""
    return E / (4.0 * (2.0 - nu) * (1.0 + nu))


def tsuji_alpha(e: float) -> float:
    """LAMMPS' ``damping tsuji`` polynomial alpha(e)."""
    return float(sum(c * e**k for k, c in enumerate(_TSUJI)))


def tsuji_cor_for_damping_ratio(damping_ratio: float) -> float:
    """The ``damping tsuji`` argument e making LAMMPS' normal dashpot equal ours.

    LAMMPS: alpha(e) sqrt(m_eff * 4/3 E* a); ours: 2 xi sqrt(m_eff * 2 E* a)
    -> alpha = 2 xi sqrt(3/2).  alpha(e) decreases monotonically on [-1, 1]
    from 89.3 to 3e-4; solved by bisection.
    """
    target = 2.0 * damping_ratio * math.sqrt(1.5)
    lo, hi = -1.0, 1.0
    if not tsuji_alpha(hi) <= target <= tsuji_alpha(lo):
        raise ValueError(f"damping_ratio={damping_ratio} outside what damping tsuji can express")
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if tsuji_alpha(mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def pair_coeff_line(
    *,
    E=YOUNG,
    nu=POISSON,
    mu=FRICTION,
    damping_ratio=DAMPING_RATIO,
    tangential_model="mindlin/force",
    tangential_damping=0.0,
    limit_damping=True,
) -> str:
    """The exact ``pair_coeff`` line used for our contact law."""
    e = tsuji_cor_for_damping_ratio(damping_ratio)
    return (
        f"pair_coeff * * hertz/material {E:.10g} {e:.10g} {nu:.10g} damping tsuji "
        f"tangential {tangential_model} NULL {tangential_damping:.10g} {mu:.10g}"
        + (" limit_damping" if limit_damping else "")
    )


# --------------------------------------------------------------------------
# geometry helpers
# --------------------------------------------------------------------------
def _check_scene(positions, radii, box):
    pos = np.asarray(positions, dtype=float)
    rad = np.asarray(radii, dtype=float)
    box = np.asarray(box, dtype=float).reshape(-1)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise ValueError("positions must have shape (N, 3)")
    if rad.shape != (pos.shape[0],):
        raise ValueError("radii must have shape (N,)")
    if box.shape != (3,) or np.any(box <= 0):
        raise ValueError("box must be (Lx, Ly, Lz) > 0")
    if np.any(rad <= 0) or not np.all(np.isfinite(pos)):
        raise ValueError("radii must be > 0 and positions finite")
    return pos, rad, box


def contact_pairs(positions, radii, box):
    """Overlapping pairs of a periodic packing: (i, j, overlap), i < j."""
    pos, rad, box = _check_scene(positions, radii, box)
    pos = np.mod(pos, box)
    cut = 2.0 * rad.max()
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # pragma: no cover - scipy is a project dependency
        cKDTree = None
    if cKDTree is not None and np.all(box > 2.0 * cut):
        tree = cKDTree(pos, boxsize=box * (1.0 + 1e-12))
        pairs = tree.query_pairs(cut, output_type="ndarray")
        i, j = pairs[:, 0], pairs[:, 1]
        d = pos[i] - pos[j]
        d -= box * np.round(d / box)
        dist = np.sqrt((d * d).sum(1))
    else:
        ii, jj, dd = [], [], []
        n = len(pos)
        for s in range(0, n, 512):
            d = pos[s : s + 512, None, :] - pos[None, :, :]
            d -= box * np.round(d / box)
            r = np.sqrt((d * d).sum(-1))
            a, b = np.nonzero(r < cut)
            a = a + s
            keep = a < b
            ii.append(a[keep])
            jj.append(b[keep])
            dd.append(r[a[keep] - s, b[keep]])
        i, j, dist = np.concatenate(ii), np.concatenate(jj), np.concatenate(dd)
    overlap = rad[i] + rad[j] - dist
    keep = overlap > 0
    return i[keep], j[keep], overlap[keep]


def critical_timestep(
    positions, radii, box, *, density=DENSITY, E=YOUNG, nu=POISSON, min_overlap_frac=1e-4
) -> dict:
    """Hertz critical step of the stiffest contact (see module docstring).

    Returns dt_c, the overlap and r_eff of the limiting contact, the maximum
    overlap, the number of contacts and the mean coordination number.
    """
    pos, rad, box = _check_scene(positions, radii, box)
    Es = effective_modulus(E, nu)
    mass = density * 4.0 / 3.0 * math.pi * rad**3
    i, j, ov = contact_pairs(pos, rad, box)
    # floor candidate: two smallest spheres at a tiny overlap
    rmin = rad.min()
    mmin = density * 4.0 / 3.0 * math.pi * rmin**3
    reff = np.concatenate([rad[i] * rad[j] / (rad[i] + rad[j]), [0.5 * rmin]])
    meff = np.concatenate([mass[i] * mass[j] / (mass[i] + mass[j]), [0.5 * mmin]])
    delta = np.concatenate([ov, [min_overlap_frac * 0.5 * rmin]])
    delta = np.maximum(delta, min_overlap_frac * reff)
    kn = 2.0 * Es * np.sqrt(reff * delta)
    dtc = 2.0 * np.sqrt(meff / kn)
    k = int(np.argmin(dtc))
    return {
        "dt_c": float(dtc[k]),
        "limiting_overlap": float(delta[k]),
        "limiting_r_eff": float(reff[k]),
        "limited_by_floor": bool(k == len(ov)),
        "max_overlap": float(ov.max()) if len(ov) else 0.0,
        "max_overlap_over_r": float((ov / np.minimum(rad[i], rad[j])).max()) if len(ov) else 0.0,
        "mean_overlap_over_reff": float((ov / reff[:-1]).mean()) if len(ov) else 0.0,
        "n_contacts": int(len(ov)),
        "coordination": float(2.0 * len(ov) / len(rad)),
        "solid_fraction": float((4.0 / 3.0 * math.pi * rad**3).sum() / box.prod()),
    }


# --------------------------------------------------------------------------
# LAMMPS files
# --------------------------------------------------------------------------
def _write_data(path: Path, pos, rad, box, density, title="multisinter benchmark scene"):
    n = len(rad)
    pos = np.mod(pos, box)
    pos = np.where(pos >= box, 0.0, pos)  # np.mod can round up to exactly L
    with open(path, "w") as f:
        f.write(f"LAMMPS data file: {title}\n\n{n} atoms\n1 atom types\n\n")
        f.write(f"0 {box[0]:.17g} xlo xhi\n0 {box[1]:.17g} ylo yhi\n0 {box[2]:.17g} zlo zhi\n\n")
        f.write("Atoms # sphere\n\n")
        table = np.column_stack(
            [np.arange(1, n + 1), np.ones(n), 2.0 * rad, np.full(n, float(density)), pos]
        )
        np.savetxt(f, table, fmt=["%d", "%d", "%.17g", "%.17g", "%.17g", "%.17g", "%.17g"])


def _read_data(path: Path):
    """positions, radii, box of a ``write_data`` file (atom_style sphere)."""
    text = Path(path).read_text().splitlines()
    box = np.zeros(3)
    lo = np.zeros(3)
    natoms = None
    for ln in text[:40]:
        for k, key in enumerate(("xlo xhi", "ylo yhi", "zlo zhi")):
            if ln.strip().endswith(key):
                a, b = map(float, ln.split()[:2])
                lo[k], box[k] = a, b - a
        if ln.strip().endswith(" atoms"):
            natoms = int(ln.split()[0])
    start = next(k for k, ln in enumerate(text) if ln.startswith("Atoms"))
    rows = []
    for ln in text[start + 1 :]:
        s = ln.split()
        if not s:
            if rows:
                break
            continue
        rows.append([float(x) for x in s[:7]])
    a = np.array(rows)
    a = a[np.argsort(a[:, 0])]
    if natoms is not None and len(a) != natoms:
        raise LammpsError(f"{path}: read {len(a)} atoms, header says {natoms}")
    pos = np.mod(a[:, 4:7] - lo, box)
    pos = np.where(pos >= box, 0.0, pos)
    return pos, 0.5 * a[:, 2], box


def _header(
    E, nu, mu, damping_ratio, skin, tangential_model, tangential_damping, limit_damping=True
):
    return (
        "\n".join(
            [
                "units si",
                "atom_style sphere",
                "boundary p p p",
                "newton on",
                "comm_modify vel yes",
                "read_data data.in",
                "pair_style granular",
                pair_coeff_line(
                    E=E,
                    nu=nu,
                    mu=mu,
                    damping_ratio=damping_ratio,
                    tangential_model=tangential_model,
                    tangential_damping=tangential_damping,
                    limit_damping=limit_damping,
                ),
                f"neighbor {skin:.10g} bin",
                "neigh_modify delay 0 every 1 check yes",
                "velocity all set 0.0 0.0 0.0",
                "fix integ all nve/sphere",
            ]
        )
        + "\n"
    )


_LOOP_RE = re.compile(
    r"Loop time of ([0-9.eE+-]+) on (\d+) procs.*? for (\d+) steps with (\d+) atoms"
)


def _tail(text: str, n=40) -> str:
    return "\n".join(text.splitlines()[-n:])


def _host_cpu():
    """(busy, total) CPU seconds of the whole host from /proc/stat, or None."""
    try:
        with open("/proc/stat") as f:
            v = [float(x) for x in f.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    hz = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    idle = v[3] + (v[4] if len(v) > 4 else 0.0)
    return (sum(v[:8]) - idle) / hz, sum(v[:8]) / hz


def host_busy_fraction(interval=1.0) -> float | None:
    """Fraction of all cores busy over ``interval`` seconds (None if unknown)."""
    a = _host_cpu()
    time.sleep(interval)
    b = _host_cpu()
    if a is None or b is None or b[1] <= a[1]:
        return None
    return (b[0] - a[0]) / (b[1] - a[1])


def wait_for_idle(max_wait=120.0, threshold=0.15, interval=2.0) -> float | None:
    """Wait (at most ``max_wait`` s) until the host is idle; returns last busy fraction."""
    t0 = time.perf_counter()
    f = host_busy_fraction(interval)
    while f is not None and f > threshold and time.perf_counter() - t0 < max_wait:
        f = host_busy_fraction(interval)
    return f


def _run_lmp(workdir: Path, script: str, threads: int, parallel: str, timeout: float | None):
    info = lammps_info(lammps_available())
    if not info["granular"]:
        raise LammpsUnavailableError(
            f"{info['binary']} lacks the GRANULAR package / pair_style granular"
        )
    prefix, suffix, mode, env = _launch_command(info, threads, parallel)
    (workdir / "in.lmp").write_text(script)
    cmd = prefix + ["-in", "in.lmp", "-log", "log.lammps", "-nocite", "-echo", "log"] + suffix
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    st0 = _host_cpu()
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(
            cmd,
            cwd=workdir,
            capture_output=True,
            text=True,
            env=env,
            timeout=timeout,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired as exc:
        log = (
            (workdir / "log.lammps").read_text(errors="replace")
            if (workdir / "log.lammps").exists()
            else ""
        )
        raise LammpsError(
            f"LAMMPS timed out after {timeout} s: {' '.join(cmd)}\n--- log tail ---\n{_tail(log)}"
        ) from exc
    wall = time.perf_counter() - t0
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    st1 = _host_cpu()
    cpu = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    usage = {"cpu_time_s": cpu}
    if st0 is not None and st1 is not None:
        busy = st1[0] - st0[0]
        usage.update(
            {
                "host_busy_cpu_s": busy,
                "other_cpu_s": max(0.0, busy - cpu),
                "host_cores": os.cpu_count(),
            }
        )
    logp = workdir / "log.lammps"
    log = logp.read_text(errors="replace") if logp.exists() else ""
    if proc.returncode != 0 or "ERROR" in log or "Total wall time" not in log:
        raise LammpsError(
            f"LAMMPS failed (exit {proc.returncode}) in {workdir}: {' '.join(cmd)}\n"
            f"--- log tail ---\n{_tail(log)}\n--- stdout tail ---\n{_tail(proc.stdout, 20)}\n"
            f"--- stderr tail ---\n{_tail(proc.stderr, 20)}"
        )
    return log, wall, cmd, mode, info, usage


def _parse_last_run(log: str) -> dict:
    """Thermo table, loop time, neighbour stats and timing of the last ``run``."""
    loops = list(_LOOP_RE.finditer(log))
    if not loops:
        raise LammpsError("no 'Loop time' line in the LAMMPS log\n" + _tail(log))
    m = loops[-1]
    out = {
        "loop_time_s": float(m.group(1)),
        "nprocs": int(m.group(2)),
        "loop_steps": int(m.group(3)),
        "natoms": int(m.group(4)),
    }
    before = log[: m.start()]
    # thermo block: the last header line starting with "Step"
    hdr = before.rfind("\n   Step") if "\n   Step" in before else -1
    hdr = max(hdr, before.rfind("\nStep"))
    if hdr >= 0:
        lines = before[hdr + 1 :].splitlines()
        names = lines[0].split()
        rows = []
        for ln in lines[1:]:
            s = ln.split()
            if len(s) != len(names):
                continue
            try:
                rows.append([float(x) for x in s])
            except ValueError:
                continue
        if rows:
            out["thermo"] = {k: v for k, v in zip(names, rows[-1])}
            out["thermo_table"] = (names, np.array(rows))
            out["thermo_first"] = {k: v for k, v in zip(names, rows[0])}
    after = log[m.end() :]
    after = after.split("Loop time of")[0]
    for key, pat, typ in (
        ("neighbors_total", r"Total # of neighbors\s*=\s*([0-9.eE+-]+)", float),
        ("neighbors_per_atom", r"Ave neighs/atom\s*=\s*([0-9.eE+-]+)", float),
        ("neighbor_builds", r"Neighbor list builds\s*=\s*(\d+)", int),
        ("dangerous_builds", r"Dangerous builds\s*=\s*(\d+)", int),
        ("performance_line", r"(Performance:.*)", str),
        ("cpu_use_line", r"(\S+% CPU use .*)", str),
    ):
        mm = re.search(pat, after)
        if mm:
            out[key] = typ(mm.group(1))
    timing = {}
    for mm in re.finditer(r"^(Pair|Neigh|Comm|Output|Modify|Other)\s*\|(.*)$", after, re.M):
        vals = [v.strip() for v in mm.group(2).split("|")]
        try:
            if mm.group(1) == "Other":
                timing["Other"] = {"avg_s": float(vals[1]), "percent": float(vals[-1])}
            else:
                timing[mm.group(1)] = {"avg_s": float(vals[1]), "percent": float(vals[-1])}
        except (ValueError, IndexError):
            pass
    if timing:
        out["timing"] = timing
    return out


# --------------------------------------------------------------------------
# timed benchmark
# --------------------------------------------------------------------------
def run_lammps(
    positions,
    radii,
    box,
    *,
    density=DENSITY,
    E=YOUNG,
    nu=POISSON,
    mu=FRICTION,
    damping_ratio=DAMPING_RATIO,
    dt,
    nsteps,
    threads=1,
    workdir=None,
    skin=None,
    tangential_model="mindlin/force",
    tangential_damping=0.0,
    limit_damping=True,
    parallel="auto",
    thermo_every=None,
    timeout=None,
    keep_files=False,
) -> dict:
    """Time ``nsteps`` LAMMPS steps of the periodic packing, starting from rest.

    positions (N, 3) [m], radii (N,) [m], box (Lx, Ly, Lz) [m] of an orthogonal
    periodic box with origin 0.  ``skin`` defaults to 0.1 * max diameter.
    Returns a dict (see keys below); raises :class:`LammpsError` with the log
    tail if LAMMPS fails, :class:`LammpsUnavailableError` if it cannot run.
    """
    pos, rad, box = _check_scene(positions, radii, box)
    nsteps = int(nsteps)
    if nsteps < 1 or not dt > 0:
        raise ValueError("need nsteps >= 1 and dt > 0")
    if skin is None:
        skin = 0.1 * 2.0 * rad.max()
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="lammps_bench_")
        wd = Path(tmp.name)
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
    try:
        _write_data(wd / "data.in", pos, rad, box, density)
        script = _header(
            E, nu, mu, damping_ratio, skin, tangential_model, tangential_damping, limit_damping
        )
        script += (
            "\n".join(
                [
                    "thermo_style custom step ke press",
                    "thermo_modify format float %.12g",
                    f"thermo {int(thermo_every or nsteps)}",
                    f"timestep {dt:.12g}",
                    f"run {nsteps}",
                ]
            )
            + "\n"
        )
        log, wall, cmd, mode, info, usage = _run_lmp(wd, script, threads, parallel, timeout)
        res = _parse_last_run(log)
        if res["loop_steps"] != nsteps:
            raise LammpsError(f"log reports {res['loop_steps']} steps, asked for {nsteps}")
        thermo = res.pop("thermo", {})
        thermo0 = res.pop("thermo_first", {})
        res.pop("thermo_table", None)
        loop = res["loop_time_s"]
        out = {
            "loop_time_s": loop,
            "wall_time_s": wall,
            "steps_per_s": nsteps / loop if loop > 0 else float("inf"),
            "particle_steps_per_s": res["natoms"] * nsteps / loop if loop > 0 else float("inf"),
            "natoms": res["natoms"],
            "nsteps": nsteps,
            "threads": int(threads),
            "nprocs": res["nprocs"],
            "parallel_mode": mode,
            "lammps_version": info["version"],
            "pressure_Pa": thermo.get("Press"),
            "pressure_initial_Pa": thermo0.get("Press"),
            "kinetic_energy_J": thermo.get("KinEng"),
            "dt": float(dt),
            "skin": float(skin),
            "pair_coeff": pair_coeff_line(
                E=E,
                nu=nu,
                mu=mu,
                damping_ratio=damping_ratio,
                tangential_model=tangential_model,
                tangential_damping=tangential_damping,
                limit_damping=limit_damping,
            ),
            "command": " ".join(cmd),
        }
        # cpu_time_s: user+sys of LAMMPS (all ranks, incl. startup);
        # other_cpu_s: CPU the rest of the host burnt meanwhile (contention)
        out.update(usage)
        for k in (
            "neighbors_total",
            "neighbors_per_atom",
            "neighbor_builds",
            "dangerous_builds",
            "timing",
            "performance_line",
            "cpu_use_line",
        ):
            if k in res:
                out[k] = res[k]
        if workdir is not None or keep_files:
            out["workdir"] = str(wd)
        return out
    finally:
        if tmp is not None and not keep_files:
            tmp.cleanup()


# --------------------------------------------------------------------------
# dense packing made by LAMMPS
# --------------------------------------------------------------------------
def _random_nonoverlapping(radii, L, rng, max_rounds=1500):
    """Random non-overlapping spheres in a periodic cube of side L.

    All spheres are drawn uniformly; every round, one sphere of each
    overlapping pair (the smaller index-wise later one) is drawn again, until
    no pair overlaps.  Uses scipy's periodic cKDTree; without scipy falls back
    to a (slow) random sequential insertion on a cell grid.
    """
    n = len(radii)
    try:
        from scipy.spatial import cKDTree
    except ImportError:  # pragma: no cover
        return _rsa_grid(radii, L, rng)
    if L <= 4.0 * radii.max():
        return _rsa_grid(radii, L, rng)
    pos = rng.random((n, 3)) * L
    fresh = np.ones(n, dtype=bool)
    rmax = radii.max()
    for _ in range(max_rounds):
        tree = cKDTree(pos, boxsize=L)
        idx = np.flatnonzero(fresh)
        # pairs (fresh i, any j) closer than r_i + r_max
        hits = tree.query_ball_point(pos[idx], radii[idx] + rmax, return_sorted=False)
        cnt = np.fromiter((len(h) for h in hits), dtype=np.int64, count=len(hits))
        a = np.repeat(idx, cnt)
        b = np.fromiter((j for h in hits for j in h), dtype=np.int64, count=int(cnt.sum()))
        keep = a != b
        a, b = a[keep], b[keep]
        d = pos[a] - pos[b]
        d -= L * np.round(d / L)
        bad = (d * d).sum(1) < (radii[a] + radii[b]) ** 2
        a, b = a[bad], b[bad]
        if len(a) == 0:
            return pos
        # a is fresh; move it if b is settled; if both fresh, move the smaller
        # sphere (ties: the larger index), so each conflict moves exactly one
        both = fresh[b]
        move = np.where(
            ~both, a, np.where((radii[a] < radii[b]) | ((radii[a] == radii[b]) & (a > b)), a, b)
        )
        redo = np.unique(move)
        fresh[:] = False
        fresh[redo] = True
        pos[redo] = rng.random((len(redo), 3)) * L
    raise RuntimeError("random insertion did not converge: lower phi_start")


def _rsa_grid(radii, L, rng, max_tries=20000):
    """Random sequential insertion (largest first) with a cell grid (no scipy)."""
    n = len(radii)
    nc = max(1, int(L // (2.0 * radii.max())))
    cs = L / nc
    pos = np.empty((n, 3))
    grid: dict[tuple, list] = {}
    offs = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1)]
    for idx in np.argsort(-radii, kind="stable"):
        r = radii[idx]
        for _ in range(max_tries):
            p = rng.random(3) * L
            c = (p // cs).astype(int) % nc
            keys = {((c[0] + a) % nc, (c[1] + b) % nc, (c[2] + d) % nc) for a, b, d in offs}
            cand = [k for key in keys for k in grid.get(key, ())]
            if cand:
                d = pos[cand] - p
                d -= L * np.round(d / L)
                if np.any((d * d).sum(1) < (radii[cand] + r) ** 2):
                    continue
            pos[idx] = p
            grid.setdefault(tuple(c), []).append(idx)
            break
        else:
            raise RuntimeError("random insertion failed: lower phi_start")
    return pos


def lammps_dense_packing(
    n,
    r_min,
    r_max,
    solid_fraction=0.64,
    seed=0,
    *,
    density=DENSITY,
    E=YOUNG,
    nu=POISSON,
    mu=FRICTION,
    damping_ratio=DAMPING_RATIO,
    phi_start=0.25,
    compress_steps=None,
    relax_steps=None,
    replicate=1,
    setup_dt_factor=0.15,
    setup_damping_ratio=None,
    wall_speed=2.0,
    threads=1,
    workdir=None,
    timeout=None,
    return_info=False,
):
    """Dense periodic sphere packing made with LAMMPS.

    1. radii uniform in [r_min, r_max] (monodisperse if equal), random
       non-overlapping placement with numpy in a cube at ``phi_start``;
    2. LAMMPS setup run with our contact law (E, nu, mu as given) but damping
       ratio ``setup_damping_ratio`` (default min(damping_ratio, 0.3): xi = 0.9
       is only marginally stable at the setup step once compression overlaps
       grow): ``fix deform`` shrinks the cube affinely (``remap x``) to
       ``solid_fraction`` over ``compress_steps`` (default: wall speed
       ``wall_speed`` m/s, 3000..20000 steps), with a ``fix viscous`` drag
       (decay time 1000 steps) on the non-affine velocities, then
       ``relax_steps`` at fixed box; ``write_data``.  The step is
       ``setup_dt_factor`` * Hertz critical step of the two smallest spheres
       at 5 % overlap.  Monodisperse spheres at 0.64 come out jammed
       (coordination ~6.5, overlaps ~2 % of r, pressure 20-30 MPa); uniform
       5-15 um radii jam only above ~0.66, so at 0.64 that packing is loose
       (coordination 2.7-4.3, pressure < 10 kPa).
    ``replicate=k`` builds n / k^3 spheres and tiles the relaxed cell k x k x k
    (cheap large scenes; the result is periodic with period L/k; done in numpy
    because LAMMPS' ``replicate`` refuses while fix neigh/history exists).  Returns (positions
    (N,3), radii (N,), box (3,)), positions in
    [0, L); with ``return_info`` also a dict about the run.
    """
    rng = np.random.default_rng(seed)
    k = int(replicate)
    if k < 1 or n % (k**3):
        raise ValueError("n must be divisible by replicate**3")
    nb = n // k**3
    if r_max < r_min or r_min <= 0:
        raise ValueError("need 0 < r_min <= r_max")
    rad = np.full(nb, float(r_min)) if r_max == r_min else rng.uniform(r_min, r_max, nb)
    vs = (4.0 / 3.0 * math.pi * rad**3).sum()
    L0 = (vs / phi_start) ** (1.0 / 3.0)
    Lf = (vs / solid_fraction) ** (1.0 / 3.0)
    while True:
        try:
            pos = _random_nonoverlapping(rad, L0, rng)
            break
        except RuntimeError:
            if phi_start <= 0.1:
                raise
            phi_start = max(0.1, phi_start - 0.05)
            L0 = (vs / phi_start) ** (1.0 / 3.0)

    # setup step: 0.15 of the critical step of two smallest spheres at 5 % overlap
    # (compression overlaps stay below ~3 %); lower damping than the benchmark
    # law because xi = 0.9 with this step is only marginally stable once the
    # overlaps grow during a fast compression (see the module docstring)
    Es = effective_modulus(E, nu)
    reff = 0.5 * rad.min()
    meff = 0.5 * density * 4.0 / 3.0 * math.pi * rad.min() ** 3
    dt = setup_dt_factor * 2.0 * math.sqrt(meff / (2.0 * Es * math.sqrt(reff * 0.05 * reff)))
    xi_setup = min(damping_ratio, 0.3) if setup_damping_ratio is None else setup_damping_ratio
    if compress_steps is None:
        # shrink the box at a wall speed (L0 - Lf) / T of ``wall_speed`` m/s
        compress_steps = int(max(3000, min(20000, (L0 - Lf) / wall_speed / dt)))
    if relax_steps is None:
        relax_steps = max(1000, compress_steps // 3)
    mmean = density * 4.0 / 3.0 * math.pi * np.mean(rad**3)
    gamma = mmean / (1000.0 * dt)  # velocity decay time 1000 steps
    skin = 0.1 * 2.0 * rad.max()

    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="lammps_pack_")
        wd = Path(tmp.name)
    else:
        wd = Path(workdir)
        wd.mkdir(parents=True, exist_ok=True)
    try:
        _write_data(wd / "data.in", pos, rad, np.full(3, L0), density, title="insertion")
        script = _header(E, nu, mu, xi_setup, skin, "mindlin/force", 0.0)
        script += (
            "\n".join(
                [
                    f"fix drag all viscous {gamma:.10g}",
                    f"fix comp all deform 1 x final 0 {Lf:.17g} y final 0 {Lf:.17g} "
                    f"z final 0 {Lf:.17g} remap x",
                    "thermo_style custom step ke press vol",
                    "thermo_modify format float %.10g",
                    f"thermo {max(1, compress_steps // 10)}",
                    f"timestep {dt:.12g}",
                    f"run {compress_steps}",
                    "unfix comp",
                    f"run {relax_steps}",
                    "write_data packing.data nocoeff",
                ]
            )
            + "\n"
        )
        log, wall, cmd, mode, info, usage = _run_lmp(wd, script, threads, "auto", timeout)
        pos_out, rad_out, box_out = _read_data(wd / "packing.data")
        if k > 1:
            # LAMMPS' replicate refuses to run with fix neigh/history defined
            shifts = (
                np.array(
                    [(a, b, c) for a in range(k) for b in range(k) for c in range(k)], dtype=float
                )
                * box_out
            )
            pos_out = (pos_out[None, :, :] + shifts[:, None, :]).reshape(-1, 3)
            rad_out = np.tile(rad_out, k**3)
            box_out = box_out * k
        last = _parse_last_run(log)
        run_info = {
            "wall_time_s": wall,
            "phi_start": phi_start,
            "dt_setup": dt,
            "setup_damping_ratio": xi_setup,
            "compress_steps": compress_steps,
            "relax_steps": relax_steps,
            "L_start": L0,
            "L_final_cell": Lf,
            "final_thermo": last.get("thermo"),
            "natoms": len(rad_out),
            **usage,
        }
    finally:
        if tmp is not None:
            tmp.cleanup()
    if len(rad_out) != n:
        raise LammpsError(f"packing has {len(rad_out)} atoms, expected {n}")
    if return_info:
        return pos_out, rad_out, box_out, run_info
    return pos_out, rad_out, box_out


# --------------------------------------------------------------------------
# contact-law check: head-on collision, LAMMPS vs our law integrated in numpy
# --------------------------------------------------------------------------
def _our_restitution(r, v_rel, density, E, nu, damping_ratio, steps_per_tc=2000, clip=True):
    """Head-on restitution of our normal law (RK4 on the overlap; ``clip``: N >= 0)."""
    Es = effective_modulus(E, nu)
    m = density * 4.0 / 3.0 * math.pi * r**3
    meff, reff = 0.5 * m, 0.5 * r
    dmax = (15.0 / 16.0 * meff * v_rel**2 / (Es * math.sqrt(reff))) ** 0.4
    h = 2.0 * math.sqrt(meff / (2.0 * Es * math.sqrt(reff * dmax))) / steps_per_tc

    def acc(d, dd):
        if d <= 0:
            return 0.0
        a = math.sqrt(reff * d)
        kn = 2.0 * Es * a  # tangent stiffness
        N = 4.0 / 3.0 * Es * a * d + 2.0 * damping_ratio * math.sqrt(meff * kn) * dd
        return -(max(N, 0.0) if clip else N) / meff

    d, dd, dmax_num = 0.0, v_rel, 0.0
    for _ in range(200 * steps_per_tc):
        k1 = (dd, acc(d, dd))
        k2 = (dd + 0.5 * h * k1[1], acc(d + 0.5 * h * k1[0], dd + 0.5 * h * k1[1]))
        k3 = (dd + 0.5 * h * k2[1], acc(d + 0.5 * h * k2[0], dd + 0.5 * h * k2[1]))
        k4 = (dd + h * k3[1], acc(d + h * k3[0], dd + h * k3[1]))
        d += h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
        dd += h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        dmax_num = max(dmax_num, d)
        if d < 0:
            break
    return -dd / v_rel, dmax_num


def contact_law_check(
    r=10e-6,
    v_rel=1.0,
    *,
    density=DENSITY,
    E=YOUNG,
    nu=POISSON,
    damping_ratio=DAMPING_RATIO,
    limit_damping=True,
) -> dict:
    """Coefficient of restitution of a head-on collision: LAMMPS vs our law."""
    Es = effective_modulus(E, nu)
    m = density * 4.0 / 3.0 * math.pi * r**3
    meff, reff = 0.5 * m, 0.5 * r
    dmax = (15.0 / 16.0 * meff * v_rel**2 / (Es * math.sqrt(reff))) ** 0.4
    dtc = 2.0 * math.sqrt(meff / (2.0 * Es * math.sqrt(reff * dmax)))
    dt = dtc / 200.0
    L = 20 * r
    gap = 0.05 * r
    pos = np.array([[L / 2 - r - gap / 2, L / 2, L / 2], [L / 2 + r + gap / 2, L / 2, L / 2]])
    nsteps = int((gap / v_rel + 20 * dtc) / dt)
    with tempfile.TemporaryDirectory(prefix="lammps_check_") as td:
        wd = Path(td)
        _write_data(wd / "data.in", pos, np.full(2, r), np.full(3, L), density)
        script = _header(E, nu, 0.0, damping_ratio, 0.1 * r, "mindlin/force", 0.0, limit_damping)
        script = script.replace(
            "velocity all set 0.0 0.0 0.0",
            f"velocity all set 0.0 0.0 0.0\n"
            f"group a id 1\ngroup b id 2\n"
            f"velocity a set {v_rel / 2:.12g} 0 0\n"
            f"velocity b set {-v_rel / 2:.12g} 0 0",
        )
        script += (
            "\n".join(
                [
                    "variable vr equal vcm(b,x)-vcm(a,x)",
                    f"variable ov equal {2 * r:.17g}-(xcm(b,x)-xcm(a,x))",
                    "thermo_style custom step v_vr v_ov",
                    "thermo_modify format float %.12g",
                    "thermo 1",
                    f"timestep {dt:.12g}",
                    f"run {nsteps}",
                ]
            )
            + "\n"
        )
        log, *_ = _run_lmp(wd, script, 1, "auto", 120)
    names, tab = _parse_last_run(log)["thermo_table"]
    e_lmp = tab[-1, names.index("v_vr")] / v_rel
    dmax_lmp = tab[:, names.index("v_ov")].max()
    e_ours, dmax_ours = _our_restitution(
        r, v_rel, density, E, nu, damping_ratio, clip=limit_damping
    )
    return {
        "e_lammps": float(e_lmp),
        "e_ours": e_ours,
        "max_overlap_lammps": float(dmax_lmp),
        "max_overlap_ours": dmax_ours,
        "max_overlap_rel_diff": float(abs(dmax_lmp - dmax_ours) / dmax_ours),
        "tsuji_e": tsuji_cor_for_damping_ratio(damping_ratio),
    }


# --------------------------------------------------------------------------
# self-test / benchmark driver
# --------------------------------------------------------------------------
def _scene(n, r_min, r_max, seed, replicate, cache: Path | None, mu, damping_ratio, phi=0.64):
    name = f"pack_n{n}_r{r_min:.3g}-{r_max:.3g}_phi{phi:g}_mu{mu:g}_s{seed}_k{replicate}.npz"
    if cache is not None and (cache / name).exists():
        z = np.load(cache / name)
        return z["positions"], z["radii"], z["box"], {"cached": str(cache / name)}
    t0 = time.perf_counter()
    pos, rad, box, info = lammps_dense_packing(
        n,
        r_min,
        r_max,
        phi,
        seed,
        mu=mu,
        damping_ratio=damping_ratio,
        replicate=replicate,
        return_info=True,
    )
    info["elapsed_s"] = time.perf_counter() - t0
    if cache is not None:
        cache.mkdir(parents=True, exist_ok=True)
        np.savez(cache / name, positions=pos, radii=rad, box=box)
    return pos, rad, box, info


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        description="LAMMPS reference throughput on dense periodic NiAl packings "
        "(packings are made by LAMMPS and cached as .npz)."
    )
    ap.add_argument("--n", type=int, nargs="+", default=[2000])
    ap.add_argument("--poly", action="store_true", help="also polydisperse radii U(5, 15) um")
    ap.add_argument("--poly-only", action="store_true")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--steps", type=int, default=None, help="steps per timed run (default: max(1000, 1e7 / N))"
    )
    ap.add_argument("--dt-factor", type=float, default=0.2, help="dt = factor * dt_c")
    ap.add_argument("--repeat", type=int, default=1, help="timed runs per case (best is kept)")
    ap.add_argument(
        "--replicate-above",
        type=int,
        default=10000,
        help="packings with more spheres are built as 2x2x2 copies of N/8",
    )
    ap.add_argument("--phi", type=float, default=0.64, help="solid fraction of the packings")
    ap.add_argument("--mu", type=float, default=FRICTION)
    ap.add_argument("--damping-ratio", type=float, default=DAMPING_RATIO)
    ap.add_argument(
        "--wait-idle",
        type=float,
        default=60.0,
        help="wait up to this many s for an idle host before each timed run",
    )
    ap.add_argument(
        "--cache", type=Path, default=Path(__file__).resolve().parent / "out" / "lammps"
    )
    ap.add_argument(
        "--check-contact", action="store_true", help="head-on collision: LAMMPS vs our normal law"
    )
    ap.add_argument("--json", type=Path, default=None, help="write all results here")
    args = ap.parse_args(argv)

    lmp = lammps_available()
    if lmp is None:
        print("LAMMPS not available (apt-get install -y lammps)")
        return 1
    info = lammps_info(lmp)
    print(f"LAMMPS {info['version']} at {lmp}; {info['mpi_line']}")
    print(f"packages: {' '.join(info['packages'])}")
    print(
        f"GRANULAR: {info['granular']}  OPENMP: {info['openmp']}  granular/omp: "
        f"{info['granular_omp']}  mpirun: {info['mpirun']}"
    )
    print(pair_coeff_line(mu=args.mu, damping_ratio=args.damping_ratio))
    results = {"lammps": info, "args": vars(args), "runs": [], "packings": {}}
    if args.check_contact:
        chk = contact_law_check(damping_ratio=args.damping_ratio)
        print(
            f"head-on collision, xi={args.damping_ratio}: restitution LAMMPS {chk['e_lammps']:.6g}"
            f" ours {chk['e_ours']:.6g}; max overlap LAMMPS {chk['max_overlap_lammps']:.6g} m"
            f" ours {chk['max_overlap_ours']:.6g} m (rel diff {chk['max_overlap_rel_diff']:.2e})"
        )
        results["contact_check"] = chk

    kinds = [] if args.poly_only else [("mono", 10e-6, 10e-6)]
    if args.poly or args.poly_only:
        kinds.append(("poly", 5e-6, 15e-6))
    rc = 0
    for n in args.n:
        for kind, rmin, rmax in kinds:
            rep = 2 if n > args.replicate_above and n % 8 == 0 else 1
            pos, rad, box, pinfo = _scene(
                n, rmin, rmax, 0, rep, args.cache, args.mu, args.damping_ratio, args.phi
            )
            crit = critical_timestep(pos, rad, box)
            dt = args.dt_factor * crit["dt_c"]
            nsteps = args.steps or max(1000, int(1e7 / n))
            key = f"{kind}{n}" + (f"_phi{args.phi:g}" if args.phi != 0.64 else "")
            results["packings"][key] = {"packing": pinfo, "critical": crit, "replicate": rep}
            print(
                f"[{key}] N={len(rad)} phi={crit['solid_fraction']:.4f} "
                f"Z={crit['coordination']:.2f}"
                f" max overlap/r={crit['max_overlap_over_r']:.2e} dt_c={crit['dt_c']:.4e} s"
                f"{' (floor)' if crit['limited_by_floor'] else ''} dt={dt:.4e} s steps={nsteps}"
                f"{' (2x2x2 replicated)' if rep > 1 else ''}"
            )
            for thr in args.threads:
                best = None
                for _ in range(max(1, args.repeat)):
                    busy = wait_for_idle(args.wait_idle) if args.wait_idle > 0 else None
                    try:
                        r = run_lammps(
                            pos,
                            rad,
                            box,
                            mu=args.mu,
                            damping_ratio=args.damping_ratio,
                            dt=dt,
                            nsteps=nsteps,
                            threads=thr,
                        )
                    except (LammpsError, LammpsUnavailableError) as exc:
                        print(f"[{key}] threads={thr}: FAILED: {str(exc).splitlines()[0]}")
                        rc = 2
                        break
                    r["host_busy_before"] = busy
                    if best is None or r["loop_time_s"] < best["loop_time_s"]:
                        best = r
                if best is None:
                    continue
                r = best
                r.update({"scene": kind, "replicate": rep, "critical": crit})
                results["runs"].append(r)
                tm = r.get("timing", {})
                print(
                    f"[{key}] threads={thr} ({r['parallel_mode']}, {r['nprocs']} procs): "
                    f"loop {r['loop_time_s']:.3f} s, wall {r['wall_time_s']:.3f} s, "
                    f"{r['particle_steps_per_s']:.4g} particle-steps/s, "
                    f"{r['steps_per_s']:.1f} steps/s, P={r['pressure_Pa']:.4e} Pa "
                    f"(start {r['pressure_initial_Pa']:.4e}), neigh/atom "
                    f"{r.get('neighbors_per_atom', float('nan')):.2f}, builds "
                    f"{r.get('neighbor_builds', -1)}, Pair "
                    f"{tm.get('Pair', {}).get('percent', '?')}%"
                    f" Comm {tm.get('Comm', {}).get('percent', '?')}%, cpu "
                    f"{r.get('cpu_time_s', 0):.2f}"
                    f" s, other procs {r.get('other_cpu_s', float('nan')):.2f} cpu-s, host busy "
                    f"before {busy if busy is None else round(busy, 2)}"
                )
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=1, default=str))
        print(f"results written to {args.json}")
    return rc


if __name__ == "__main__":
    sys.exit(main())
