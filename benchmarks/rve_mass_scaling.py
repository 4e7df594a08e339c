"""Per-particle mass scaling in the RVE runs of the main job: speed against error (issue 17).

The RVE runs (``homogenization.rve.run_rve_case``) scale every mass by the same factor by default;
``mass_scaling_mode = "per_particle"`` gives particle ``i`` the factor ``max(1, (r_mean/r_i)^2)``
(``dem.simulation.per_particle_mass_factors``), so that the smallest particles no longer set the
critical step, and the inertia-number time scaling holds the same target on the scaled density.
This script compares two complete main jobs that differ only in that key::

    multisinter multiscale workflows/scenes/multiscale_nial_30MPa.toml -o A
    multisinter multiscale workflows/scenes/multiscale_nial_30MPa.toml -o B \
        --set homogenization.mass_scaling_mode=per_particle
    python benchmarks/rve_mass_scaling.py A B [--out benchmarks/results/rve_mass_scaling.md]

It reports, per RVE case, the steps and the run time of both; the two tables at the reference
temperature per density bin (relative differences of K, G, sigma_s) beside the table's own
held-out error (its law against RVE runs it was not fitted to: the scatter between packings and
stress paths that the table is known to) and the strain-rate error of either table against the
held-out runs of the other; the FE die's mean relative density of both chains at the six measured
points, the end of the hold and after unloading. No runs of its own.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import sys
from pathlib import Path

import numpy as np
import xarray as xr

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from comparison_rescale import _git, densities, holdout_rate_errors, rel_stats  # noqa: E402


def _runs(run_dir: Path):
    from multisinter.workflows.store import Store

    table = xr.load_dataset(run_dir / "constitutive_table.nc")
    keys = json.loads(table.attrs["multisinter_params"])["runs"]
    st = Store(run_dir)
    return table, [st.load("rve", k) for k in keys]


def _case(r):
    a = r.attrs
    return (
        a.get("control"),
        float(a.get("case_pressure", 0.0)),
        int(a.get("seed", -1)),
        a.get("label"),
    )


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "uniform", type=Path, help="folder of the main job with the uniform mass scaling"
    )
    ap.add_argument(
        "per_particle",
        type=Path,
        help="folder of the same job with mass_scaling_mode = per_particle",
    )
    ap.add_argument(
        "--out", type=Path, default=ROOT / "benchmarks" / "results" / "rve_mass_scaling.md"
    )
    a = ap.parse_args(argv)
    tA, runsA = _runs(a.uniform)
    tB, runsB = _runs(a.per_particle)
    modes = (
        {r.attrs.get("mass_scaling_mode", "uniform") for r in runsA},
        {r.attrs.get("mass_scaling_mode") for r in runsB},
    )
    if modes != ({"uniform"}, {"per_particle"}):
        raise SystemExit(
            f"expected uniform runs in {a.uniform} and per_particle runs in {a.per_particle}, got "
            f"{modes}"
        )
    byA, byB = {_case(r): r for r in runsA}, {_case(r): r for r in runsB}
    L = [
        "# Per-particle mass scaling in the RVE runs of the main job (issue 17)",
        "",
        f"Command: `python benchmarks/rve_mass_scaling.py {a.uniform} {a.per_particle}`; "
        f"{_dt.date.today().isoformat()}, commit `{_git('rev-parse', '--short', 'HEAD')}`; host "
        "load "
        f"{os.getloadavg()[0]:.2f} (2 shared cores). Both folders: `multisinter multiscale "
        "workflows/scenes/multiscale_nial_30MPa.toml`, the second with `--set "
        "homogenization.mass_scaling_mode=per_particle`.",
        "",
        "## The RVE runs",
        "",
        "| case | seed | label | steps uniform | steps per-particle | ratio | run time uniform [s] "
        "| per-particle [s] | "
        "final density uniform | per-particle |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    tot = [0.0, 0.0, 0, 0]
    for k in sorted(byA, key=str):
        ra, rb = byA[k], byB.get(k)
        if rb is None:
            continue
        sa, sb = int(ra.attrs["steps"]), int(rb.attrs["steps"])
        wa, wb = float(ra.attrs["wall_time"]), float(rb.attrs["wall_time"])
        tot = [tot[0] + wa, tot[1] + wb, tot[2] + sa, tot[3] + sb]
        L.append(
            f"| {k[0]} {k[1] / 1e6:g} MPa | {k[2]} | {k[3]} | {sa} | {sb} | {sb / sa:.2f} | "
            f"{wa:.1f} | {wb:.1f} | "
            f"{float(ra.relative_density[-1]):.4f} | {float(rb.relative_density[-1]):.4f} |"
        )
    L += [
        f"| **all** | | | {tot[2]} | {tot[3]} | {tot[3] / tot[2]:.2f} | {tot[0]:.1f} | "
        f"{tot[1]:.1f} | | |",
        "",
        f"Mass-weighted mean mass factor of the per-particle runs: "
        f"{float(runsB[0].attrs.get('mass_density_factor', np.nan)):.3f} (uniform: 1).",
        "",
    ]
    T_ref = float(tA.attrs["reference_temperature"])
    common = np.intersect1d(
        np.round(tA["relative_density"].values, 9), np.round(tB["relative_density"].values, 9)
    )
    A = tA.sel(temperature=T_ref).sel(relative_density=common, method="nearest")
    B = tB.sel(temperature=T_ref).sel(relative_density=common, method="nearest")
    L += [
        "## The tables at the reference temperature",
        "",
        f"{len(common)} common density bins ({common[0]:.4f} .. {common[-1]:.4f}); relative "
        "difference |B/A - 1|.",
        "",
        "| quantity | median | 90 % | max | at density |",
        "|---|---|---|---|---|",
    ]
    for q in ("bulk_viscosity", "shear_viscosity", "sintering_stress"):
        s = rel_stats(B[q].values, A[q].values)
        L.append(
            f"| {q} | {s['median']:.3g} | {s['p90']:.3g} | {s['max']:.3g} | "
            f"{common[s['argmax']]:.4f} |"
        )
    dss = np.abs(B["sintering_stress"].values - A["sintering_stress"].values)
    L += [
        "",
        f"sintering stress, absolute: median {np.median(dss) / 1e3:.1f} kPa, max "
        f"{dss.max() / 1e3:.1f} kPa "
        "(the uniform table's sigma_s: median "
        f"{np.median(np.abs(A['sintering_stress'].values)) / 1e6:.2f} MPa).",
        "",
        "Held-out error (relative strain-rate error of a table's law against held-out RVE runs; "
        "median / max "
        "per run):",
        "",
        "| held-out run | uniform table, uniform runs | per-particle table, per-particle runs | "
        "uniform table, per-particle runs |",
        "|---|---|---|---|",
    ]
    hA, hB, hX = (
        holdout_rate_errors(tA, runsA),
        holdout_rate_errors(tB, runsB),
        holdout_rate_errors(tA, runsB),
    )
    for x, y, z in zip(hA, hB, hX):
        L.append(
            f"| {x['control']} {x['pressure'] / 1e6:g} MPa seed {x['seed']} | {x['median']:.3f} / "
            f"{x['max']:.3f} | "
            f"{y['median']:.3f} / {y['max']:.3f} | {z['median']:.3f} / {z['max']:.3f} |"
        )
    L += [
        "",
        "## The FE die (mean relative density)",
        "",
        "| quantity | main chain uniform | per-particle | difference | comparison chain uniform | "
        "per-particle | difference |",
        "|---|---|---|---|---|---|---|",
    ]
    dA = densities(xr.load_dataset(a.uniform / "fem" / "die.nc"))
    dB = densities(xr.load_dataset(a.per_particle / "fem" / "die.nc"))
    cA = densities(xr.load_dataset(a.uniform / "comparison" / "fem" / "die.nc"))
    cB = densities(xr.load_dataset(a.per_particle / "comparison" / "fem" / "die.nc"))
    for k in dA:
        L.append(
            f"| {k} | {dA[k]:.4f} | {dB[k]:.4f} | {dB[k] - dA[k]:+.4f} | {cA[k]:.4f} | {cB[k]:.4f} "
            f"| {cB[k] - cA[k]:+.4f} |"
        )
    mA = json.loads((a.uniform / "manifest.json").read_text())
    mB = json.loads((a.per_particle / "manifest.json").read_text())
    L += [
        "",
        f"Workflow wall time (manifest): uniform {mA.get('wall_s')} s, per-particle "
        f"{mB.get('wall_s')} s "
        "(each folder's own run; a warm or cold numba cache and the host load differ between them: "
        "the run "
        "times above are the comparable numbers).",
        "",
    ]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(L))
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
