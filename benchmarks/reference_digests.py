"""Behaviour unchanged? The reference set of issue 14 run on two commits, compared by data digest.

A refactoring that claims "behaviour unchanged" must give bit-identical results on the same machine
and package versions. This script runs a fixed reference set on each commit and compares a SHA-256
digest of every data variable and coordinate of every result (attributes such as wall times are
left out; they differ between any two runs)::

    python benchmarks/reference_digests.py --commits BEFORE AFTER  # two commits of this repository
    python benchmarks/reference_digests.py --run --json out.json   # the set on the current tree

Each commit is checked out into its own ``git worktree`` under a temporary folder and run there in
a fresh process with ``PYTHONPATH`` pointing at it, one numba thread and its own empty numba cache
(so that neither the cache nor the thread count can differ). The comparison goes to
``benchmarks/results/reference_digests.md`` (or ``--md FILE``): one row per case, the digests of
both commits and "identical" or the variables that differ.

The reference set: two spheres pressed with the Hertz and the linear law; two spheres sintering
free and under load; 150 particles in the die through the whole hot-pressing protocol; a periodic
RVE (homogenization.rve.run_rve_case: 100 particles sintering under 30 MPa hydrostatic pressure);
the default FE die run with the
closed-form law; a tiny multiscale workflow (RVE sweep, table, FE). About 3-5 minutes per commit
on one core, most of it numba compilation.

Digests depend on the compiler, numba, numpy and the CPU, so they are not a permanent test; the
test suite asserts physics with tolerances.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# the tree whose code runs (a commit's worktree in --commits mode, set by _run_commit)
ROOT_TREE = Path(os.environ.get("MULTISINTER_REFDIG_TREE", ROOT))


# ------------------------------------------------------------------------------------------------
# the reference set (runs inside the commit's tree: only public entry points that all commits have)
# ------------------------------------------------------------------------------------------------
def _module(name):
    """Our module ``name`` (``"dem.scenes"``) from the tree under test: ``multisinter.<name>`` in a
    tree with the ``multisinter`` namespace, the top-level ``<name>`` in an older one (whose
    folders were installed as top-level packages)."""
    ns = "multisinter." if (ROOT_TREE / "multisinter" / "__init__.py").is_file() else ""
    return importlib.import_module(ns + name)


def _cases():
    scenes = _module("dem.scenes")
    m = _module("dem.material").get_material()
    ProcessSchedule = _module("dem.schedule").ProcessSchedule
    ContactModel = _module("dem.simulation").ContactModel

    def die_150(integrator="explicit"):
        pk = scenes.generate_die_packing(150, 100e-6, material=m, seed=2)
        sched = ProcessSchedule.hot_pressing(pressure=30e6, hold=120.0)
        kw = {} if integrator == "explicit" else {"integrator": integrator}
        return scenes.hot_pressing(
            pk, m, ContactModel("hertz"), schedule=sched, n_output=3, inertia_target=3e-3, **kw
        )

    def rve(integrator="explicit"):
        kw = {} if integrator == "explicit" else {"integrator": integrator}
        return _module("homogenization.rve").run_rve_case(
            control="hydrostatic",
            pressure=30e6,
            n_particles=100,
            seed=0,
            final_density=0.68,
            n_output=5,
            **kw,
        )

    def fem_default():
        fem_die = _module("fem.die")
        olevsky = _module("homogenization.olevsky").OlevskyMaterial()
        sched = ProcessSchedule.hot_pressing(pressure=30e6)
        return fem_die.run_die(olevsky, sched, fem_die.DieConfig())

    def fe2_tiny():
        """The FE2 test's setting (tests/test_fe2.py) with a 1 s hold: 250-particle RVEs, a 2x1
        mesh, one cluster."""
        fe2 = _module("workflows.fe2")
        Stage = _module("dem.schedule").Stage
        T, P, PRE = 1673.15, 30e6, 0.3
        sched = ProcessSchedule((Stage("sintering", 1.0, T, T, P, P),))
        spec = fe2.RVESpec.from_packing(250, seed=0)
        start = fe2.initial_state(spec, T, P, PRE)
        cfg = _module("fem").DieConfig(nr=2, nz=1)
        return fe2.run_fe2(
            spec, sched, cfg, initial=start, n_clusters=1, strain_step=0.005, presinter=PRE
        )

    def multiscale_tiny():
        import xarray as xr

        over = {
            "comparison_material": None,
            "material": {"file": None},
            "protocol": {"hold": 300.0},
            "homogenization": {
                "n_particles": 250,
                "seeds": [0],
                "final_density": 0.75,
                "free_final_density": 0.655,
                "holdout_pressures": [15e6],
                "holdout_seeds": [],
                "n_output": 20,
                "sintering_law": "coble_min",
                "extrapolation": "clamp",
            },
            "fem": {
                "nr": 2,
                "nz": 2,
                "rtol": 1e-3,
                "dt_max_fraction": 0.25,
                "vtu": False,
                "xdmf": False,
            },
        }
        out = Path(tempfile.mkdtemp(prefix="refdig-ms-")) / "run"
        _module("workflows.pipeline").run_multiscale(
            ROOT_TREE / "workflows" / "scenes" / "multiscale_nial_30MPa.toml",
            out,
            overrides=over,
            client=False,
            progress=False,
            quiet=True,
        )
        return {
            "table": xr.load_dataset(out / "constitutive_table.nc"),
            "fem": xr.load_dataset(out / "fem" / "die.nc"),
        }

    def two(elastic):
        return scenes.two_particle(m, ContactModel(elastic), n_samples=11)

    def sinter(**load):
        return scenes.two_particle_sintering(
            m, ContactModel("hertz"), duration=120.0, n_output=10, **load
        )

    return {
        "two_particle_hertz": lambda: two("hertz"),
        "two_particle_linear": lambda: two("linear"),
        "two_sphere_sintering_free": lambda: sinter(),
        "two_sphere_sintering_loaded": lambda: sinter(load=1e-3),
        "die_150_hot_pressing": die_150,
        "die_150_hot_pressing_implicit": lambda: die_150("implicit"),
        "periodic_rve": rve,
        "periodic_rve_implicit": lambda: rve("implicit"),
        "fem_die_default": fem_default,
        "fe2_tiny": fe2_tiny,
        "multiscale_tiny": multiscale_tiny,
    }


def digest(ds) -> dict:
    """``{name: sha256}`` of every data variable and coordinate (values, dtype and shape), plus
    ``"*"`` over all of them; a dict of datasets gives ``part/name`` entries."""
    import numpy as np

    if isinstance(ds, dict):
        out = {}
        for part, d in ds.items():
            out.update({f"{part}/{k}": v for k, v in digest(d).items() if k != "*"})
    else:
        out = {}
        for name in sorted(list(ds.data_vars) + list(ds.coords), key=str):
            v = np.asarray(ds[name].values)
            if v.dtype.kind in "OUS":
                b = json.dumps(v.astype(str).tolist()).encode()
            else:
                b = np.ascontiguousarray(v).tobytes()
            out[str(name)] = hashlib.sha256(f"{v.dtype.str}{v.shape}".encode() + b).hexdigest()
    out["*"] = hashlib.sha256(
        "".join(f"{k}={v};" for k, v in sorted(out.items())).encode()
    ).hexdigest()
    return out


def run_set(only=None) -> dict:
    results = {}
    for name, fn in _cases().items():
        if only and name not in only:
            continue
        t0 = time.process_time()
        try:
            d = digest(fn())
            results[name] = {"digest": d, "cpu_s": time.process_time() - t0}
        except Exception as e:  # noqa: BLE001 - a case that fails is reported, not fatal
            results[name] = {"error": f"{type(e).__name__}: {e}", "cpu_s": time.process_time() - t0}
        print(
            f"{name}: {results[name].get('error') or results[name]['digest']['*'][:16]} "
            f"({results[name]['cpu_s']:.1f} s)",
            flush=True,
        )
    return results


# ------------------------------------------------------------------------------------------------
# two commits
# ------------------------------------------------------------------------------------------------
def _run_commit(commit: str, work: Path, only) -> dict:
    sha = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", commit], check=True, capture_output=True, text=True
    ).stdout.strip()
    tree = work / sha[:12]
    if not tree.exists():
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), sha],
            check=True,
            capture_output=True,
        )
    out = work / f"{sha[:12]}.json"
    env = dict(
        os.environ,
        PYTHONPATH=str(tree),
        NUMBA_NUM_THREADS="1",
        NUMBA_CACHE_DIR=str(work / f"nb-{sha[:12]}"),
        MULTISINTER_REFDIG_TREE=str(tree),
    )
    cmd = [sys.executable, str(Path(__file__).resolve()), "--run", "--json", str(out)]
    if only:
        cmd += ["--only", *only]
    print(f"--- {commit} ({sha[:12]}) in {tree}", flush=True)
    subprocess.run(cmd, check=True, env=env, cwd=str(tree))
    return {"commit": commit, "sha": sha, "results": json.loads(out.read_text())}


def compare(a: dict, b: dict) -> list[str]:
    lines = [
        f"# Reference set: {a['commit']} ({a['sha'][:12]}) against {b['commit']} ({b['sha'][:12]})",
        "",
        "Command: `python benchmarks/reference_digests.py --commits "
        f"{a['commit']} {b['commit']}` (one numba thread, an empty numba cache per commit, same "
        "machine "
        "and package versions).",
        "",
        "| case | digest before | digest after | result | CPU s before | CPU s after |",
        "|---|---|---|---|---|---|",
    ]
    same = 0
    for name in a["results"]:
        ra, rb = a["results"][name], b["results"].get(name, {"error": "missing"})
        if "error" in ra or "error" in rb:
            verdict = f"error: {ra.get('error', '')} / {rb.get('error', '')}"
            da = db = "—"
        else:
            da, db = ra["digest"]["*"][:16], rb["digest"]["*"][:16]
            if ra["digest"] == rb["digest"]:
                verdict, same = "identical", same + 1
            else:
                diff = sorted(
                    k
                    for k in set(ra["digest"]) | set(rb["digest"])
                    if k != "*" and ra["digest"].get(k) != rb["digest"].get(k)
                )
                verdict = "differs: " + ", ".join(diff[:8]) + (" …" if len(diff) > 8 else "")
        lines.append(
            f"| {name} | `{da}` | `{db}` | {verdict} | {ra.get('cpu_s', 0):.1f} | "
            f"{rb.get('cpu_s', 0):.1f} |"
        )
    lines += ["", f"**{same} of {len(a['results'])} cases bit-identical.**", ""]
    return lines


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument(
        "--commits", nargs=2, metavar=("BEFORE", "AFTER"), help="compare these two commits"
    )
    p.add_argument(
        "--run", action="store_true", help="run the set on the current tree (PYTHONPATH)"
    )
    p.add_argument("--json", type=Path, help="with --run: write the digests here")
    p.add_argument("--only", nargs="+", metavar="CASE", help="only these cases")
    p.add_argument(
        "--md",
        type=Path,
        default=ROOT / "benchmarks" / "results" / "reference_digests.md",
        help="with --commits: the markdown table (default: %(default)s)",
    )
    p.add_argument(
        "--work",
        type=Path,
        default=None,
        help="folder for the worktrees (default: a temporary one)",
    )
    a = p.parse_args(argv)
    if a.run:
        res = run_set(a.only)
        if a.json:
            a.json.write_text(json.dumps(res, indent=1))
        return 0
    if not a.commits:
        p.error("give --commits BEFORE AFTER or --run")
    work = a.work or Path(tempfile.mkdtemp(prefix="refdig-"))
    work.mkdir(parents=True, exist_ok=True)
    before, after = (_run_commit(c, work, a.only) for c in a.commits)
    lines = compare(before, after)
    a.md.parent.mkdir(parents=True, exist_ok=True)
    a.md.write_text("\n".join(lines))
    print("\n".join(lines))
    for sha in (before["sha"], after["sha"]):
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(work / sha[:12])],
            capture_output=True,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
