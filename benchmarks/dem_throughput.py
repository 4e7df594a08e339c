"""DEM throughput: our numba engine against LAMMPS on the same periodic Hertz-Mindlin packings.

Scene (the issue's benchmark): periodic cube of NiAl spheres, Hertz normal law with the tangent
dashpot (damping ratio xi = 0.9), incremental Mindlin tangential spring, Coulomb friction
mu = 0.02, starting from rest, at ``dt = 0.2 dt_c`` where ``dt_c`` is the Hertz critical step of
the stiffest contact of the packing (``lammps_reference.critical_timestep``).

* ``mono``: radii 10 um, solid fraction 0.64 (jammed, coordination ~6.5);
* ``poly``: radii uniform in 5-15 um, solid fraction ``--poly-phi`` (default 0.66).  At 0.64
  this distribution is *not* jammed (coordination 2.7-4.3, kPa pressures, see
  ``lammps_reference``).  0.66 is jammed with coordination ~5.8 and overlaps like the mono
  packing (median 0.9 %, max 4 % of the smaller radius); 0.68 is over-compressed (median
  2.4 %, max 14 %).  The script checks coordination >= 4 and flags the case otherwise.

Both codes run the SAME packing (made by LAMMPS with ``lammps_dense_packing``, cached under
``benchmarks/out/lammps/`` with the naming of ``lammps_reference.py``, so its cached packings
are reused), the SAME ``dt`` and the SAME Verlet skin, in the same invocation, with ours and
LAMMPS repeats interleaved.  Our engine is given LAMMPS' dt through ``Simulation(dt=...)``;
if that exceeds our own critical-step estimate, both codes are run with 0.2 of ours instead
and the case is flagged.  N > 10000 packings are 2x2x2 tiles of N/8 (as in lammps_reference).

Timing: ours is the wall time of ``Simulation.run(steps)`` (numba compiled and threads
started by a warm-up run first; neighbour-list construction at set-up excluded), median of
``--repeats`` runs from the same state at rest; LAMMPS is the ``Loop time`` of ``run steps``
(set-up excluded), median of ``--lammps-repeats``.  Threads: ``numba.set_num_threads`` for
ours (the adaptive thread rule of ``dem.threads`` off: the count as asked), ``mpirun -np`` ranks for
LAMMPS (the Debian build has no threaded granular pair style).
ratio = ours / LAMMPS particle-steps per second (> 1: ours faster).

Physics cross-check: our Love-Weber pressure -tr(sigma)/3 from the first force evaluation
against LAMMPS' ``press`` at step 0 (virial only: from rest the kinetic part is 0), and the
same after the timed run.

Load: the host is shared, so for every timed run the CPU burnt by other processes meanwhile
(from /proc/stat, minus our own process time) is recorded as "other cores busy", together
with the load average; ``--wait-idle`` waits (bounded) for a quiet host before each case.

    python benchmarks/dem_throughput.py --quick          # smoke test, N = 500
    python benchmarks/dem_throughput.py                  # N = 2000, 20000; 1 and 2 threads

Writes ``benchmarks/out/dem_throughput{,_quick}.{md,csv,png,json}``.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(HERE.parent))

import lammps_reference as LR  # noqa: E402
import numpy as np  # noqa: E402
from dem_limit import Limit  # noqa: E402

OUT = HERE / "out"
CACHE = OUT / "lammps"
KINDS = {"mono": (10e-6, 10e-6), "poly": (5e-6, 15e-6)}


# ------------------------------------------------------------------------------------------------
# host load
# ------------------------------------------------------------------------------------------------
class Meter:
    """Wall time, own process CPU and the CPU the rest of the host used over a block."""

    def __enter__(self):
        self.load = os.getloadavg()
        self.h0 = LR._host_cpu()
        self.c0 = time.process_time()
        self.t0 = time.perf_counter()
        return self

    def __exit__(self, *exc):
        self.wall = time.perf_counter() - self.t0
        self.cpu = time.process_time() - self.c0
        h1 = LR._host_cpu()
        self.other = None
        if self.h0 is not None and h1 is not None:
            self.other = max(0.0, (h1[0] - self.h0[0]) - self.cpu)
        return False

    @property
    def other_cores(self):
        return None if self.other is None or self.wall <= 0 else self.other / self.wall


def top_processes(k=4, interval=1.0):
    """The ``k`` busiest other processes over ``interval`` s: [(pid, %cpu, name)]."""
    try:
        import psutil
    except ImportError:
        return []
    me = os.getpid()
    procs = []
    for p in psutil.process_iter(["pid", "name", "cmdline"]):
        try:
            p.cpu_percent(None)
            procs.append(p)
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    time.sleep(interval)
    out = []
    for p in procs:
        try:
            if p.pid == me:
                continue
            c = p.cpu_percent(None)
            if c > 1.0:
                cmd = " ".join(p.info.get("cmdline") or [p.info.get("name") or "?"])
                out.append((p.pid, round(c, 1), cmd[:90]))
        except (psutil.NoSuchProcess, psutil.AccessDenied):
            pass
    return sorted(out, key=lambda x: -x[1])[:k]


# ------------------------------------------------------------------------------------------------
# packings
# ------------------------------------------------------------------------------------------------
def get_packing(n, kind, phi, seed=0, mu=LR.FRICTION, damping_ratio=LR.DAMPING_RATIO):
    """(positions, radii, box, info) of a LAMMPS-made dense packing, cached as .npz."""
    r_min, r_max = KINDS[kind]
    rep = 2 if n > 10000 and n % 8 == 0 else 1
    name = f"pack_n{n}_r{r_min:.3g}-{r_max:.3g}_phi{phi:g}_mu{mu:g}_s{seed}_k{rep}.npz"
    path = CACHE / name
    info = {"file": str(path.relative_to(HERE.parent)), "replicate": rep}
    if path.exists():
        z = np.load(path)
        info["cached"] = True
        return z["positions"], z["radii"], z["box"], info
    t0 = time.perf_counter()
    pos, rad, box = LR.lammps_dense_packing(
        n, r_min, r_max, phi, seed, mu=mu, damping_ratio=damping_ratio, replicate=rep
    )
    info.update(cached=False, generation_s=time.perf_counter() - t0)
    CACHE.mkdir(parents=True, exist_ok=True)
    np.savez(path, positions=pos, radii=rad, box=box)
    return pos, rad, box, info


# ------------------------------------------------------------------------------------------------
# our engine
# ------------------------------------------------------------------------------------------------
def make_sim(pos, rad, box, dt, skin, mu, damping_ratio):
    from multisinter.dem.material import get_material
    from multisinter.dem.simulation import ContactModel, Simulation

    mat = get_material(friction=mu, damping_ratio=damping_ratio)
    # overlap_limit=None: the jammed packings have overlaps up to ~6 % of r_eff (limit 5 %)
    return Simulation(
        pos,
        rad,
        mat,
        ContactModel("hertz"),
        H=np.diag(box),
        periodic=[True] * 3,
        safety=0.2,
        dt=dt,
        skin=skin,
        overlap_limit=None,
    )


def pressure(sim):
    return float(-np.trace(sim.love_weber(sim.cell_volume())) / 3.0)


def ours_once(sim, snap, steps):
    """One timed run of ``steps`` from the stored state at rest."""
    sim.restore(snap)
    rb0 = sim.rebuilds
    with Meter() as m:
        sim.run(steps)
    n = len(sim.radius)
    return {
        "time_s": m.wall,
        "cpu_s": m.cpu,
        "other_cpu_s": m.other,
        "other_cores": m.other_cores,
        "load1": m.load[0],
        "particle_steps_per_s": n * steps / m.wall,
        "steps_per_s": steps / m.wall,
        "rebuilds": sim.rebuilds - rb0,
        "pressure_end_Pa": pressure(sim),
        "kinetic_energy_end_J": sim.kinetic_energy,
        "contacts_end": sim.n_contacts,
    }


def lammps_once(pos, rad, box, dt, steps, threads, skin, mu, damping_ratio):
    load = os.getloadavg()
    r = LR.run_lammps(
        pos,
        rad,
        box,
        mu=mu,
        damping_ratio=damping_ratio,
        dt=dt,
        nsteps=steps,
        threads=threads,
        skin=skin,
    )
    wall = r["wall_time_s"]
    r["load1"] = load[0]
    # other_cpu_s of run_lammps covers the whole launch (start-up included)
    r["other_cores"] = (
        None if r.get("other_cpu_s") is None or wall <= 0 else r["other_cpu_s"] / wall
    )
    return r


def med(xs):
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


# ------------------------------------------------------------------------------------------------
# driver
# ------------------------------------------------------------------------------------------------
def run_case(n, kind, phi, args, numba):
    pos, rad, box, pinfo = get_packing(n, kind, phi, mu=args.mu, damping_ratio=args.damping_ratio)
    if args.order == "morton":
        # both codes get the particles along a Morton curve (dem.packing.spatial_order), the order
        # in which the engine's neighbours are near in memory; LAMMPS sorts its atoms spatially
        # itself (atom_modify sort, on by default)
        from multisinter.dem.packing import spatial_order

        o = spatial_order(pos, box)
        pos, rad = pos[o], rad[o]
    crit = LR.critical_timestep(pos, rad, box)
    skin = 0.2 * float(rad.min()) if args.skin == "ours" else 0.2 * float(rad.max())
    dt = args.dt_factor * crit["dt_c"]
    dt_source = "LAMMPS"
    t0 = time.perf_counter()
    try:
        sim = make_sim(pos, rad, box, dt, skin, args.mu, args.damping_ratio)
    except ValueError as exc:
        print(
            f"  our engine refuses LAMMPS' dt = {dt:.4e} s ({exc}); both run with 0.2 of our dt_c"
        )
        sim = make_sim(pos, rad, box, None, skin, args.mu, args.damping_ratio)
        dt = sim.dt
        sim = make_sim(pos, rad, box, dt, skin, args.mu, args.damping_ratio)
        dt_source = "ours (LAMMPS dt above our critical step)"
    # the damped assembly's stable step (SPEC 5: the dashpots lower it below the contacts' 2/omega);
    # a fixed dt above it stops our run (Simulation.run), so both codes then run at 0.9 of it
    probe = make_sim(pos, rad, box, None, skin, args.mu, args.damping_ratio)
    probe.run(1)
    dt_spec = probe.spectral_step()
    if dt > dt_spec:
        print(
            f"  LAMMPS' dt = {dt:.4e} s exceeds the damped assembly's stable step {dt_spec:.4e} s: "
            f"both run with 0.9 of it"
        )
        dt = 0.9 * dt_spec
        sim = make_sim(pos, rad, box, dt, skin, args.mu, args.damping_ratio)
        dt_source = "0.9 of the damped stable step (LAMMPS dt above it)"
    setup_s = time.perf_counter() - t0
    snap = sim.snapshot()
    steps = args.steps or max(100, int(round(args.particle_steps / n)))
    jammed = crit["coordination"] >= 4.0
    base = {
        "case": f"{kind}{n}",
        "kind": kind,
        "n": len(rad),
        "phi": crit["solid_fraction"],
        "coordination": crit["coordination"],
        "jammed_Z_ge_4": jammed,
        "max_overlap_over_r": crit["max_overlap_over_r"],
        "dt_s": dt,
        "dt_source": dt_source,
        "dt_c_lammps_s": crit["dt_c"],
        "dt_c_ours_s": sim.dt_critical,
        "steps": steps,
        "skin_m": skin,
        "listed_pairs_ours": len(sim.pi),
        "setup_ours_s": setup_s,
        "packing": pinfo["file"],
        "replicate": pinfo["replicate"],
    }
    print(
        f"[{kind}{n}] N={len(rad)} phi={crit['solid_fraction']:.3f} Z={crit['coordination']:.2f}"
        f"{'' if jammed else ' (NOT jammed: Z < 4)'} max overlap/r={crit['max_overlap_over_r']:.3f}"
        f" dt={dt:.4e} s (dt_c LAMMPS {crit['dt_c']:.4e}, ours {sim.dt_critical:.4e}) steps={steps}"
        f" skin={skin:.3g} m pairs={len(sim.pi)}",
        flush=True,
    )
    # physics cross-check from rest: first force evaluation (ours: step 1; LAMMPS: step 0)
    sim.restore(snap)
    sim.run(1)
    p_ours0 = pressure(sim)
    rows = []
    for thr in args.threads:
        if thr > numba.config.NUMBA_NUM_THREADS:
            print(f"  threads={thr} > NUMBA_NUM_THREADS={numba.config.NUMBA_NUM_THREADS}: skipped")
            continue
        numba.set_num_threads(thr)
        # warm-up: compiled code loaded, thread pool started, caches filled
        sim.restore(snap)
        sim.run(min(steps, 50))
        # the limit (benchmarks/dem_limit.py): one core, the engine's pairs at the start, no
        # rebuilds
        limit = None
        if thr == 1 and not args.no_limit:
            sim.restore(snap)
            limit = Limit(sim)
            limit.run(min(steps, 50))  # compiled (or loaded) before timing
        busy = (
            LR.wait_for_idle(args.wait_idle, threshold=args.idle_threshold)
            if args.wait_idle > 0
            else None
        )
        ours, lmp, lim = [], [], []
        for rep in range(max(args.repeats, args.lammps_repeats)):
            if rep < args.repeats:
                ours.append(ours_once(sim, snap, steps))
                if limit is not None:
                    wall, xl = limit.run(steps)
                    dx = xl - sim.pos
                    dx -= box * np.round(dx / box)  # the engine wraps its positions at a rebuild
                    lim.append(
                        {
                            "time_s": wall,
                            "particle_steps_per_s": len(rad) * steps / wall,
                            "check": float(np.abs(dx).max() / rad.min()),
                        }
                    )
            if rep < args.lammps_repeats:
                try:
                    lmp.append(
                        lammps_once(
                            pos, rad, box, dt, steps, thr, skin, args.mu, args.damping_ratio
                        )
                    )
                except (LR.LammpsError, LR.LammpsUnavailableError) as exc:
                    print(f"  LAMMPS threads={thr} failed: {str(exc).splitlines()[0]}")
                    break
            slow = max(
                [ours[-1]["time_s"] if ours else 0.0, lmp[-1]["loop_time_s"] if lmp else 0.0]
            )
            if slow > args.max_run_s and rep + 1 < max(args.repeats, args.lammps_repeats):
                print(
                    f"  a run took {slow:.1f} s > --max-run-s {args.max_run_s}: no more repeats "
                    f"(host contention?)"
                )
                break
        o_psps = med([r["particle_steps_per_s"] for r in ours])
        l_psps = med([r["particle_steps_per_s"] for r in lmp])
        lim_psps = med([r["particle_steps_per_s"] for r in lim])
        row = dict(base)
        row.update(
            {
                "threads": thr,
                "ours_repeats": len(ours),
                "ours_particle_steps_per_s": o_psps,
                "ours_steps_per_s": med([r["steps_per_s"] for r in ours]),
                "ours_psps_min": min(r["particle_steps_per_s"] for r in ours),
                "ours_psps_max": max(r["particle_steps_per_s"] for r in ours),
                "ours_time_s": med([r["time_s"] for r in ours]),
                "ours_cpu_over_wall": med([r["cpu_s"] / r["time_s"] for r in ours]),
                "ours_rebuilds": med([r["rebuilds"] for r in ours]),
                "ours_other_cores": med([r["other_cores"] for r in ours]),
                "lammps_repeats": len(lmp),
                "lammps_particle_steps_per_s": l_psps,
                "lammps_steps_per_s": med([r["steps_per_s"] for r in lmp]),
                "lammps_psps_all": [r["particle_steps_per_s"] for r in lmp],
                "lammps_loop_s": med([r["loop_time_s"] for r in lmp]),
                "lammps_mode": lmp[0]["parallel_mode"] if lmp else None,
                "lammps_nprocs": lmp[0]["nprocs"] if lmp else None,
                "lammps_builds": med([r.get("neighbor_builds") for r in lmp]),
                "lammps_pair_percent": med(
                    [r.get("timing", {}).get("Pair", {}).get("percent") for r in lmp]
                ),
                "lammps_other_cores": med([r["other_cores"] for r in lmp]),
                "ratio_ours_over_lammps": (o_psps / l_psps) if (o_psps and l_psps) else None,
                "limit_particle_steps_per_s": lim_psps,
                "limit_psps_all": [r["particle_steps_per_s"] for r in lim],
                "ratio_limit_over_lammps": (lim_psps / l_psps) if (lim_psps and l_psps) else None,
                "ratio_ours_over_limit": (o_psps / lim_psps) if (o_psps and lim_psps) else None,
                "limit_check": max((r["check"] for r in lim), default=None),
                "pressure_ours_start_Pa": p_ours0,
                "pressure_lammps_start_Pa": lmp[0]["pressure_initial_Pa"] if lmp else None,
                "pressure_ours_end_Pa": ours[0]["pressure_end_Pa"],
                "pressure_lammps_end_Pa": lmp[0]["pressure_Pa"] if lmp else None,
                "host_busy_before": busy,
                "load1_before": ours[0]["load1"],
                "ours_psps_all": [r["particle_steps_per_s"] for r in ours],
            }
        )
        pl = row["pressure_lammps_start_Pa"]
        row["pressure_rel_diff_start"] = (p_ours0 - pl) / pl if pl else None
        ple = row["pressure_lammps_end_Pa"]
        row["pressure_rel_diff_end"] = (row["pressure_ours_end_Pa"] - ple) / ple if ple else None
        rows.append(row)
        print(
            f"  threads={thr}: ours {fmt(o_psps)} p-steps/s (median of {len(ours)}, "
            f"{fmt(row['ours_psps_min'])}-{fmt(row['ours_psps_max'])}, cpu/wall "
            f"{row['ours_cpu_over_wall']:.2f}, rebuilds {row['ours_rebuilds']}) | LAMMPS "
            f"{fmt(l_psps)} "
            f"({row['lammps_mode']}, {len(lmp)} runs, builds {row['lammps_builds']}) | ratio "
            f"{fmt(row['ratio_ours_over_lammps'], '.3f')} | other cores busy ours "
            f"{fmt(row['ours_other_cores'], '.2f')} LAMMPS {fmt(row['lammps_other_cores'], '.2f')} "
            "| P0 ours "
            f"{p_ours0:.5e} LAMMPS {fmt(pl, '.5e')} "
            f"({fmt(row['pressure_rel_diff_start'], '+.2e')})",
            flush=True,
        )
    return rows


def fmt(x, spec=".3g"):
    return "-" if x is None else format(x, spec)


def write_outputs(rows, meta, stem):
    OUT.mkdir(parents=True, exist_ok=True)
    scalar = [k for k in rows[0] if not isinstance(rows[0][k], list)]
    with open(f"{stem}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=scalar, extrasaction="ignore")
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in scalar})
    Path(f"{stem}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1, default=str))

    L = [
        "# DEM throughput: multisinter numba engine vs LAMMPS",
        "",
        f"Command: `{meta['command']}`  ",
        f"Date: {meta['date']}; host: {meta['host']}, {meta['cpus']} CPUs; numba {meta['numba']} "
        f"(threading layer {meta['threading_layer']}); LAMMPS {meta['lammps_version']} "
        f"(threads > 1 = MPI ranks).  ",
        f"Scene: periodic cube, Hertz + Mindlin (incremental), mu = {meta['mu']}, xi = "
        f"{meta['xi']}, "
        f"from rest, dt = {meta['dt_factor']} dt_c (LAMMPS' critical step of the stiffest "
        "contact), same "
        f"packing, dt and skin for both codes. mono: r = 10 um, phi = 0.64; poly: r ~ U(5, 15) um, "
        f"phi = {meta['poly_phi']} (0.64 is not jammed for this distribution). N = 20000 packings "
        "are "
        f"2x2x2 tiles of 2500. Particle order given to both codes: "(
            "along a Morton curve (dem.packing.spatial_order)"
            if meta.get("order") == "morton"
            else "as in the packing file"
        )
        + ".  ",
        f"Ours: median of {meta['repeats']} runs; LAMMPS: median of {meta['lammps_repeats']} (Loop "
        "time). "
        f"ratio = ours / LAMMPS particle-steps/s.  ",
        f"Load average at start {meta['load_start']}, at end {meta['load_end']}; busiest other "
        f"processes at start: {meta['top_start']}; at end: {meta['top_end']}.",
        "",
        "| case | N | Z | thr | dt [s] | steps | ours p-steps/s | ours steps/s | LAMMPS p-steps/s "
        "| LAMMPS steps/s | ratio | rebuilds ours / LAMMPS | other cores busy (ours / LAMMPS) |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        flag = "" if r["jammed_Z_ge_4"] else " (Z<4!)"
        L.append(
            f"| {r['case']}{flag} | {r['n']} | {r['coordination']:.2f} | {r['threads']} | "
            f"{r['dt_s']:.3e} | "
            f"{r['steps']} | {fmt(r['ours_particle_steps_per_s'])} | "
            f"{fmt(r['ours_steps_per_s'], '.1f')} | "
            f"{fmt(r['lammps_particle_steps_per_s'])} | {fmt(r['lammps_steps_per_s'], '.1f')} | "
            f"{fmt(r['ratio_ours_over_lammps'], '.2f')} | {fmt(r['ours_rebuilds'], 'g')} / "
            f"{fmt(r['lammps_builds'], 'g')} | {fmt(r['ours_other_cores'], '.2f')} / "
            f"{fmt(r['lammps_other_cores'], '.2f')} |"
        )
    lrows = [r for r in rows if r.get("limit_particle_steps_per_s")]
    if lrows:
        L += [
            "",
            "The limit (`benchmarks/dem_limit.py`, one core): a hand-written loop over the "
            "engine's pairs at "
            "the start (no neighbour search, no rebuilds), the same law, forces added as each pair "
            "is computed, "
            "then the leap-frog; nothing else (no energies, no rebuild tracking, no stress, no "
            "step control). "
            "Timed in the same invocation, interleaved with the engine's runs. check: the largest "
            "position "
            "difference from the engine's run of the same steps over the smallest radius (order 1 "
            "where the "
            "engine rebuilt its list: the limit misses the contacts that formed since).",
            "",
            "| case | N | limit p-steps/s | ours p-steps/s | LAMMPS p-steps/s | limit / LAMMPS | "
            "ours / LAMMPS "
            "| ours / limit | check |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for r in lrows:
            L.append(
                f"| {r['case']} | {r['n']} | {fmt(r['limit_particle_steps_per_s'])} | "
                f"{fmt(r['ours_particle_steps_per_s'])} | {fmt(r['lammps_particle_steps_per_s'])} "
                "| "
                f"{fmt(r['ratio_limit_over_lammps'], '.2f')} | "
                f"{fmt(r['ratio_ours_over_lammps'], '.2f')} | "
                f"{fmt(r['ratio_ours_over_limit'], '.2f')} | {fmt(r['limit_check'], '.1e')} |"
            )
    L += ["", "Parallel speed-up (2 threads / 1 thread):", ""]
    by = {(r["case"], r["threads"]): r for r in rows}
    for case in dict.fromkeys(r["case"] for r in rows):
        a, b = by.get((case, 1)), by.get((case, 2))
        if a and b:
            so = b["ours_particle_steps_per_s"] / a["ours_particle_steps_per_s"]
            sl = (
                b["lammps_particle_steps_per_s"] / a["lammps_particle_steps_per_s"]
                if a["lammps_particle_steps_per_s"] and b["lammps_particle_steps_per_s"]
                else None
            )
            L.append(f"- {case}: ours x{so:.2f}, LAMMPS x{fmt(sl, '.2f')}")
    L += [
        "",
        "Pressure cross-check (ours: Love-Weber -tr(sigma)/3 at step 1; LAMMPS: `press` at step 0, "
        "from rest so the kinetic part is 0; and both after the timed run):",
        "",
        "| case | P ours start [Pa] | P LAMMPS start [Pa] | rel. diff | P ours end [Pa] | P LAMMPS "
        "end [Pa] "
        "| rel. diff | dt_c LAMMPS [s] | dt_c ours [s] | dt from |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    seen = set()
    for r in rows:
        if r["case"] in seen:
            continue
        seen.add(r["case"])
        L.append(
            f"| {r['case']} | {r['pressure_ours_start_Pa']:.5e} | "
            f"{fmt(r['pressure_lammps_start_Pa'], '.5e')} | "
            f"{fmt(r['pressure_rel_diff_start'], '+.1e')} | {r['pressure_ours_end_Pa']:.5e} | "
            f"{fmt(r['pressure_lammps_end_Pa'], '.5e')} | "
            f"{fmt(r['pressure_rel_diff_end'], '+.1e')} | "
            f"{r['dt_c_lammps_s']:.3e} | {r['dt_c_ours_s']:.3e} | {r['dt_source']} |"
        )
    if meta.get("notes"):
        L += [""] + [f"- {s}" for s in meta["notes"]]
    Path(f"{stem}.md").write_text("\n".join(L) + "\n")
    plot(rows, f"{stem}.png", meta)


def plot(rows, path, meta):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = list(dict.fromkeys(r["case"] for r in rows))
    threads = sorted({r["threads"] for r in rows})
    series = [(code, t) for t in threads for code in ("ours", "lammps")]
    if any(r.get("limit_particle_steps_per_s") for r in rows):
        series.insert(0, ("limit", 1))
    fig, ax = plt.subplots(figsize=(max(6, 1.8 * len(cases)), 4.2))
    width = 0.8 / len(series)
    colors = {
        ("limit", 1): "#7f7f7f",
        ("ours", 1): "#1f77b4",
        ("ours", 2): "#6baed6",
        ("lammps", 1): "#d62728",
        ("lammps", 2): "#fc9272",
    }
    by = {(r["case"], r["threads"]): r for r in rows}
    vals = []
    for k, (code, t) in enumerate(series):
        xs, ys, lo, hi = [], [], [], []
        for c, case in enumerate(cases):
            r = by.get((case, t))
            if r is None or r.get(f"{code}_particle_steps_per_s") is None:
                continue
            y = r[f"{code}_particle_steps_per_s"]
            allv = r[f"{code}_psps_all"]
            xs.append(c + (k - (len(series) - 1) / 2) * width)
            ys.append(y)
            lo.append(y - min(allv))
            hi.append(max(allv) - y)
            vals.append(y)
        label = (
            {"ours": "ours (numba)", "lammps": "LAMMPS", "limit": "limit loop"}[code]
            + f", {t} {'rank' if code == 'lammps' else 'thread'}"
            + ("s" if t > 1 else "")
        )
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=2, label=label, color=colors.get((code, t)))
    if vals and max(vals) / max(min(vals), 1.0) > 30:
        ax.set_yscale("log")
    ax.set_xticks(range(len(cases)))
    ax.set_xticklabels(cases)
    ax.set_ylabel("particle-steps / s")
    ax.set_title(
        f"Periodic Hertz-Mindlin, mu={meta['mu']}, xi={meta['xi']}, dt=0.2 dt_c (bars: median, "
        f"whiskers: range)",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--n", type=int, nargs="+", default=None, help="particle counts (default 2000 20000)"
    )
    ap.add_argument("--kinds", nargs="+", default=["mono", "poly"], choices=sorted(KINDS))
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument(
        "--steps",
        type=int,
        default=None,
        help="steps per timed run (default: --particle-steps / N, at least 100)",
    )
    ap.add_argument(
        "--particle-steps", type=float, default=4e6, help="work per timed run if --steps is unset"
    )
    ap.add_argument(
        "--repeats", type=int, default=3, help="timed runs of our engine per case (median)"
    )
    ap.add_argument(
        "--lammps-repeats", type=int, default=3, help="timed LAMMPS runs per case (median)"
    )
    ap.add_argument(
        "--quick", action="store_true", help="smoke test: N = 500, 200 steps, outputs *_quick.*"
    )
    ap.add_argument("--mono-phi", type=float, default=0.64)
    ap.add_argument("--poly-phi", type=float, default=0.66)
    ap.add_argument("--mu", type=float, default=0.02)
    ap.add_argument("--damping-ratio", type=float, default=0.9)
    ap.add_argument("--dt-factor", type=float, default=0.2)
    ap.add_argument(
        "--skin",
        choices=["ours", "lammps"],
        default="ours",
        help="Verlet skin for both codes: ours = 0.2 r_min (our default), lammps = 0.2 r_max",
    )
    ap.add_argument(
        "--wait-idle",
        type=float,
        default=15.0,
        help="wait up to this many s for a quiet host before each case/thread count",
    )
    ap.add_argument(
        "--idle-threshold", type=float, default=0.15, help="host busy fraction counted as quiet"
    )
    ap.add_argument(
        "--max-run-s", type=float, default=15.0, help="stop repeating a case after a run this long"
    )
    ap.add_argument(
        "--out", type=str, default=None, help="output stem (default benchmarks/out/dem_throughput)"
    )
    ap.add_argument(
        "--no-limit", action="store_true", help="skip the limit loop (benchmarks/dem_limit.py)"
    )
    ap.add_argument(
        "--order",
        choices=["morton", "file"],
        default="morton",
        help="particle order given to both codes: along a Morton curve (default) or as in the "
        "packing file",
    )
    args = ap.parse_args(argv)
    if args.n is None:
        args.n = [500] if args.quick else [2000, 20000]
    if args.quick and args.steps is None:
        args.steps = 200
    if args.repeats < 3:
        print(f"note: --repeats {args.repeats} < 3")
    stem = args.out or str(OUT / ("dem_throughput_quick" if args.quick else "dem_throughput"))

    if LR.lammps_available() is None:
        print("LAMMPS (lmp) not found: apt-get install lammps")
        return 1
    import numba

    from multisinter.dem import kernels  # noqa: F401  (imports numba kernels before timing)
    from multisinter.dem.simulation import THREADS

    # the thread count as asked: the adaptive rule (dem.threads) would read the interleaved LAMMPS
    # runs, which use both cores just before each of ours, as a loaded host and run on one thread
    THREADS.mode = "fixed"
    info = LR.lammps_info()
    t_start = time.perf_counter()
    meta = {
        "command": "python benchmarks/dem_throughput.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d %H:%M:%S"),
        "host": platform.node(),
        "cpus": os.cpu_count(),
        "numba": numba.__version__,
        "lammps_version": info["version"],
        "mu": args.mu,
        "xi": args.damping_ratio,
        "dt_factor": args.dt_factor,
        "poly_phi": args.poly_phi,
        "order": args.order,
        "repeats": args.repeats,
        "lammps_repeats": args.lammps_repeats,
        "load_start": tuple(round(x, 2) for x in os.getloadavg()),
        "top_start": top_processes(),
        "notes": [],
    }
    print(
        f"numba {numba.__version__}, LAMMPS {info['version']}, load {meta['load_start']}, "
        f"busiest others {meta['top_start']}",
        flush=True,
    )
    rows = []
    c0 = time.process_time()
    for n in args.n:
        for kind in args.kinds:
            phi = args.mono_phi if kind == "mono" else args.poly_phi
            rows += run_case(n, kind, phi, args, numba)
    meta["threading_layer"] = numba.threading_layer()
    meta["load_end"] = tuple(round(x, 2) for x in os.getloadavg())
    meta["top_end"] = top_processes()
    meta["elapsed_s"] = time.perf_counter() - t_start
    meta["cpu_self_s"] = time.process_time() - c0
    import resource

    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    meta["cpu_children_s"] = ru.ru_utime + ru.ru_stime
    meta["notes"].append(
        f"wall {meta['elapsed_s']:.0f} s; CPU this process {meta['cpu_self_s']:.0f} s, "
        f"LAMMPS children {meta['cpu_children_s']:.0f} s"
    )
    busy = [
        r
        for r in rows
        if (r["ours_other_cores"] or 0) > 0.3 or (r["lammps_other_cores"] or 0) > 0.3
    ]
    if busy:
        meta["notes"].append(
            "other processes used > 0.3 cores during: "
            + ", ".join(f"{r['case']}/{r['threads']}t" for r in busy)
            + " -- those numbers (2-thread ones most) are "
            "distorted by host contention"
        )
    if not rows:
        print("no results")
        return 1
    write_outputs(rows, meta, stem)
    print(Path(f"{stem}.md").read_text())
    print(f"written {stem}.md/.csv/.png/.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
