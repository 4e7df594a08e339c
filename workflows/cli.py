"""The ``multisinter`` command line (``python -m multisinter`` is the same program).

Subcommands are registered in :data:`COMMANDS` (name -> function adding the subparser and setting
``func``): ``run`` (one scene; ``--checkpoint`` / ``--resume`` for hot pressing), ``sweep`` (a task
sweep on dask), ``multiscale`` (the pipeline of :mod:`workflows.pipeline`), ``fem`` (its FE stage
alone), ``fe2`` (:func:`workflows.fe2.run_fe2_workflow`), ``report``, ``calibrate``
(:mod:`workflows.calibrate`) and ``check`` (validate a file with the loader of the command that
runs it and print the resolved parameters, writing nothing).

Every command checks everything it can before any work starts, and a problem found then is exit
status 2 with a message naming the ``section.key``, option or path, and nothing written: the scene
or workflow file completely (:mod:`workflows.scenefile`, :mod:`workflows.schema`,
:mod:`workflows.workflow`: types, ranges, finite numbers, particle counts, ...), ``--set`` items,
the numbers of ``--threads`` / ``--workers`` (at most ``MAX_WORKERS``) / ``--retries`` (at most
``MAX_RETRIES``), ``--scheduler`` (an address, or a scheduler file that exists; not together with
``--workers``) and the output location ``-o``
(:func:`workflows.outputs.check_writable`: its folder, or the nearest existing folder above a run
folder still to be created, must be a writable folder; probed with a file removed at once).

``--log-level`` (DEBUG | INFO | WARNING | ERROR | CRITICAL in any case, default INFO), ``-v``
(one level more) and ``-q`` (one level less) go before or after the subcommand: the
``multisinter`` log (:mod:`workflows.logs`: progress, status, failed tasks) goes to stderr
from that level up; ``sweep``, ``multiscale``, ``calibrate``, ``fem`` and ``fe2`` also write it to
``DIR/run.log``. The commands
print only their own summary lines to stdout.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
import sys
from importlib.metadata import version
from pathlib import Path

import numba
import numpy as np
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.dem.material import get_material
from multisinter.dem.scenes import SCENES
from multisinter.dem.scenes.hot_pressing import CHECKPOINT_EVERY as _CHECKPOINT_EVERY
from multisinter.dem.simulation import SimulationError
from multisinter.homogenization.olevsky import olevsky_from_params

from .calibrate import CalibrationError, load_calibration, run_calibration
from .dispatch import jsonable, run_scene
from .errors import SceneError
from .logs import LEVELS, configure, get_logger, run_log
from .outputs import check_writable
from .scenefile import load_scene
from .schema import CHECKPOINT_KINDS, DIES, TABLE_DEFAULT
from .store import KEY_ATTR, Store, data_digest
from .tasks import TASKS
from .tomlio import parse_set, read_text_file
from .workflow import (
    MAX_RETRIES,
    MAX_WORKERS,
    OUTPUT_DEFAULTS,
    check_scheduler,
    fe2_quadrature_points,
    load_workflow,
)


def _kinds_text(kinds) -> str:
    """``a, b and c`` of the scene kinds ``kinds``, in registry order."""
    names = [k for k in SCENES if k in kinds]
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


PROG = "multisinter"
EXIT_OK, EXIT_FAILED, EXIT_USAGE = 0, 1, 2


def _max_threads():
    """The threads numba can use (``NUMBA_NUM_THREADS``: the cores, unless set lower)."""
    return int(numba.config.NUMBA_NUM_THREADS)


def _whole_number(minimum, maximum=None):
    """An argparse type: a whole number in [``minimum``, ``maximum``]."""

    def parse(text):
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a whole number, got {text!r}") from None
        if n < minimum:
            raise argparse.ArgumentTypeError(f"must be >= {minimum}, got {n}")
        if maximum is not None and n > maximum:
            raise argparse.ArgumentTypeError(f"must be <= {maximum}, got {n}")
        return n

    return parse


_threads = _whole_number(1)


# ------------------------------------------------------------------------------------------------
# run
# ------------------------------------------------------------------------------------------------
def add_run(sub):
    p = sub.add_parser(
        "run",
        help="run one scene file and write its dataset",
        description="Run one scene (TOML, see workflows/scenes/) and write its xarray dataset as "
        "netCDF. "
        "The scene file is validated completely before any work starts. Beside OUT.nc it "
        "writes OUT.png (plot) and OUT.csv (table) when the scene's [output] asks for them, "
        'and with output.particles = "vtu" the particle series OUT_particles.pvd (open it in '
        "ParaView) with its frames in OUT_particles/. "
        "Every file is written under a temporary name and renamed when complete.",
        epilog="Exit status: 0 done; 1 the simulation failed; 2 bad scene file or arguments. "
        "Example: multisinter run workflows/scenes/die_hertz_30MPa.toml -o die_hm.nc "
        "--set scene.n_particles=300 --threads 2",
    )
    p.add_argument("scene", metavar="SCENE.toml", help="the scene file")
    p.add_argument(
        "-o",
        "--output",
        metavar="OUT.nc",
        required=True,
        help="netCDF file to write (missing folders are created once the run has finished); the "
        "plot and table go beside it "
        "as OUT.png and OUT.csv",
    )
    p.add_argument(
        "--threads",
        metavar="N",
        type=_threads,
        default=None,
        help="numba threads (default: numerics.threads of the scene, else all cores: "
        f"{_max_threads()} here)",
    )
    p.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="no progress bars (they go to stderr, and only on a terminal)",
    )
    p.add_argument(
        "--plot",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write (or not) OUT.png; default: output.plot of the scene (true if absent)",
    )
    p.add_argument(
        "--table",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="write (or not) OUT.csv where the scene has a table; default: output.table of "
        f"the scene (if absent: true for {_kinds_text(TABLE_DEFAULT)})",
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one key of the scene file (repeatable), e.g. --set scene.n_particles=300 "
        "--set protocol.pressure=5e6; VALUE is a TOML value",
    )
    p.add_argument(
        "--overwrite",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="replace an existing OUT.nc (default: yes); --no-overwrite refuses",
    )
    _checkpoint_options(p)
    p.set_defaults(func=cmd_run)
    return p


def cmd_run(args) -> int:
    # matplotlib is imported here, not at the top: it adds ~0.5 s to every command's start-up
    # (multisinter --help included), and only a run that plots or tabulates needs it
    from . import plots

    out = Path(args.output)
    # everything that can be checked is checked before the run starts
    if out.suffix == "":
        raise SceneError(f"-o {out}: give the netCDF file name, e.g. {out}.nc")
    if out.is_dir():
        raise SceneError(f"-o {out}: is a folder; give a file name such as {out / 'result.nc'}")
    check_writable(
        out, "-o", create=True
    )  # a missing folder is created (as multiscale does), after the run
    if out.exists() and not args.overwrite:
        raise SceneError(f"-o {out}: exists (and --no-overwrite was given)")
    overrides = parse_set(args.set)
    scene = load_scene(args.scene, overrides or None)
    threads = args.threads or scene.threads or _max_threads()
    if threads > _max_threads():
        raise SceneError(f"--threads {threads}: at most {_max_threads()} (the cores numba can use)")
    plot = scene.plot if args.plot is None else args.plot
    table = scene.table if args.table is None else args.table
    for on, suffix, option in ((plot, ".png", "--plot"), (table, ".csv", "--table")):
        if on and out.with_suffix(suffix).is_dir():
            raise SceneError(
                f"-o {out}: {out.with_suffix(suffix)} is a folder, so the {suffix[1:]} beside "
                f"{out.name} cannot be written (move it, or give --no-{option[2:]})"
            )
    ck, ck_every = _checkpoint_args(args, out, scene)

    particles = None
    if scene.output.get("particles"):
        # the frames are written during the run, so their folder must exist before it
        particles = out.with_suffix("")
        out.parent.mkdir(parents=True, exist_ok=True)
    if ck is not None:
        _start_checkpoint(ck, scene)
    try:
        ds = run_scene(
            scene,
            progress=args.progress,
            threads=threads,
            particles=particles,
            checkpoint=ck,
            checkpoint_every=ck_every,
        )
    except BaseException:
        if ck is not None and ck.exists():
            print(
                f"{PROG}: the checkpoint {ck} is kept: the same command with --resume continues "
                "from it",
                file=sys.stderr,
            )
        raise
    ds.attrs["threads"] = threads
    out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(out, lambda tmp: ds.to_netcdf(tmp))
    written = [out]
    if plot:
        png = plots.plot_dataset(ds, out.with_suffix(".png"))
        if png is not None:  # a scene without a plot
            written.append(png)
    if table:
        t = plots.write_table(ds, out.with_suffix(".csv"))
        if t is not None:
            written.append(t)
    if particles is not None:
        written.append(ds.attrs["particle_output"])
    done = ""
    if ck is not None:  # the result is written: the checkpoint has served
        ck.unlink(missing_ok=True)
        _checkpoint_tag(ck).unlink(missing_ok=True)
        done = f" (checkpoint {ck} removed)"
    print("wrote " + ", ".join(str(w) for w in written) + done)
    return EXIT_OK


CHECKPOINT_SUFFIX = ".checkpoint.nc"  # the default checkpoint: OUT.checkpoint.nc beside OUT.nc
CHECKPOINT_EVERY = (
    _CHECKPOINT_EVERY  # records between checkpoints (dem.scenes.hot_pressing's default)
)


def _checkpoint_options(p):
    g = p.add_argument_group(
        "checkpoints (hot_pressing scenes)",
        "A long hot-pressing run can write its full state (simulation and driver) to a checkpoint "
        "file "
        "and continue from it after an interruption, ending with the same numbers as a run that "
        "was not "
        "interrupted (bit for bit). The checkpoint (and OUT.checkpoint.json, the scene it belongs "
        "to) is "
        "removed once OUT.nc is written; after a failure or an interruption it is kept. Example: "
        "multisinter run workflows/scenes/hot_pressing_hertz_30MPa.toml -o hp.nc --checkpoint; "
        "after an "
        "interruption: the same command with --resume instead of --checkpoint.",
    )
    g.add_argument(
        "--checkpoint",
        metavar="FILE",
        nargs="?",
        const="",
        default=None,
        help=f"write checkpoints to FILE (default, --checkpoint alone: OUT{CHECKPOINT_SUFFIX} "
        "beside "
        "OUT.nc); refused when FILE exists (an interrupted run: give --resume, or remove it)",
    )
    g.add_argument(
        "--checkpoint-every",
        metavar="N",
        type=_whole_number(1, 100_000),
        default=None,
        help=f"records between checkpoints (default: {CHECKPOINT_EVERY}; the last record before an "
        "interruption is never more than N records back)",
    )
    g.add_argument(
        "--resume",
        action="store_true",
        help="continue from the checkpoint (--checkpoint FILE, default OUT"
        + CHECKPOINT_SUFFIX
        + ") of an interrupted run of the same scene and --set; refused when there is none, or "
        "when it was written for another scene",
    )


def _checkpoint_tag(ck: Path) -> Path:
    """The file beside a checkpoint that names the scene it belongs to (its validated
    configuration)."""
    return ck.with_name(
        ck.name[: -len(CHECKPOINT_SUFFIX)] + ".checkpoint.json"
        if ck.name.endswith(CHECKPOINT_SUFFIX)
        else ck.name + ".json"
    )


def _scene_fingerprint(scene) -> dict:
    """The validated configuration of ``scene`` as JSON data, as the checkpoint's tag holds it."""
    return json.loads(json.dumps(jsonable(scene.config), sort_keys=True))


def _checkpoint_args(args, out: Path, scene):
    """``(checkpoint, checkpoint_every)`` of ``--checkpoint`` / ``--checkpoint-every`` /
    ``--resume``
    (``(None, None)`` without them), every problem a SceneError before the run."""
    if args.checkpoint is None and not args.resume:
        if args.checkpoint_every is not None:
            raise SceneError(
                f"--checkpoint-every {args.checkpoint_every}: needs --checkpoint (or --resume)"
            )
        return None, None
    opt = "--resume" if args.resume else "--checkpoint"
    if scene.kind not in CHECKPOINT_KINDS:
        raise SceneError(
            f"{opt}: a {scene.kind} scene has no checkpoints; only "
            f"{', '.join(sorted(CHECKPOINT_KINDS))} "
            f"scenes ({', '.join(f'dem.scenes.{k}' for k in sorted(CHECKPOINT_KINDS))}) write them",
            path=scene.path,
            key="scene.kind",
            value=scene.kind,
        )
    ck = Path(args.checkpoint) if args.checkpoint else out.with_name(out.stem + CHECKPOINT_SUFFIX)
    if ck.suffix == "":
        raise SceneError(f"--checkpoint {ck}: give the netCDF file name, e.g. {ck}.nc")
    if ck.resolve() == out.resolve():
        raise SceneError(f"--checkpoint {ck}: is the output file -o {out}; give another name")
    check_writable(ck, "--checkpoint", create=True)
    tag = _checkpoint_tag(ck)
    if args.resume:
        if not ck.is_file():
            raise SceneError(
                f"--resume: there is no checkpoint {ck} to continue from (start the run without "
                "--resume; --checkpoint writes one)"
            )
        if tag.is_file():
            try:
                written = json.loads(tag.read_text()).get("scene_config")
            except (OSError, ValueError, AttributeError):
                written = None
            now = _scene_fingerprint(scene)
            if written is not None and written != now:
                diff = sorted(
                    f"{s}.{k}"
                    for s in set(written) | set(now)
                    for k in set(written.get(s, {})) | set(now.get(s, {}))
                    if written.get(s, {}).get(k) != now.get(s, {}).get(k)
                )
                raise SceneError(
                    f"--resume: the checkpoint {ck} was written for another scene (differs in "
                    f"{', '.join(diff[:5]) or 'its sections'}); resume with the same file and "
                    "--set, "
                    "or remove the checkpoint to start afresh"
                )
    elif ck.exists():
        raise SceneError(
            f"--checkpoint {ck}: exists (a run that was interrupted): give --resume to continue "
            "from it, or remove it to start afresh"
        )
    return ck, args.checkpoint_every


def _start_checkpoint(ck: Path, scene):
    """Create the checkpoint's folder and write the file naming its scene (atomic)."""
    ck.parent.mkdir(parents=True, exist_ok=True)
    tag = {
        "scene_file": str(scene.path) if scene.path else None,
        "scene_config": _scene_fingerprint(scene),
        "checkpoint": ck.name,
    }
    write_atomic(_checkpoint_tag(ck), lambda tmp: Path(tmp).write_text(json.dumps(tag, indent=1)))


# ------------------------------------------------------------------------------------------------
# sweep, multiscale, report
# ------------------------------------------------------------------------------------------------
_workers = _whole_number(1, MAX_WORKERS)
_retries = _whole_number(0, MAX_RETRIES)


def _cluster_options(p):
    g = p.add_argument_group("cluster")
    g.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        default=None,
        help="run on an existing dask cluster: scheduler address (tcp://host:8786) or scheduler "
        "file (.json); default: cluster.scheduler of the workflow, else a local cluster",
    )
    g.add_argument(
        "--workers",
        metavar="N",
        type=_workers,
        default=None,
        help="worker processes of the local cluster (1 thread each, listening on 127.0.0.1 only); "
        "default: cluster.n_workers of the workflow, else the cores available",
    )
    g.add_argument(
        "--retries",
        metavar="N",
        type=_retries,
        default=None,
        help="re-executions of a failed task before it is recorded as failed (default: "
        "cluster.retries of the workflow, else 2)",
    )
    p.add_argument(
        "--no-progress",
        dest="progress",
        action="store_false",
        help="no progress bars (they go to stderr, and only on a terminal)",
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one key of the workflow file (repeatable), e.g. --set protocol.pressure=5e6 "
        "--set fem.nr=4; VALUE is a TOML value",
    )


def _out_dir(text):
    # the run folder and any missing folders above it are created (mkdir -p), so that the README's
    # "-o results/multiscale_30MPa" works in a fresh checkout; a file in the way is an error, and
    # so is a folder that cannot be written
    return check_writable(text, "-o", folder=True)


def _cluster_args(args, cl: dict, path=None):
    """``--scheduler`` / ``--workers`` against each other and the file's [cluster] table ``cl``,
    before work."""
    if args.scheduler is not None:
        check_scheduler(args.scheduler, "--scheduler", exists=True)
        if args.workers is not None:
            raise SceneError(
                f"--workers {args.workers}: sizes a local cluster; it cannot be combined with "
                f"--scheduler (the existing cluster has its own workers)"
            )
    elif "scheduler" in cl:
        if args.workers is not None:
            raise SceneError(
                f"--workers {args.workers}: sizes a local cluster, but the workflow's "
                "cluster.scheduler "
                f"= {cl['scheduler']!r} connects to an existing one (give --scheduler to override "
                "it)"
            )
        check_scheduler(cl["scheduler"], "cluster.scheduler", path, exists=True)


def add_sweep(sub):
    p = sub.add_parser(
        "sweep",
        help="run the task sweep of a workflow file on a dask cluster",
        description="Run the sweep of a workflow file: the [sweep] grid of a kind = 'sweep' "
        "workflow, or the "
        "RVE cases of a multiscale workflow with homogenization.material = 'table'. Every task "
        "result is one netCDF under DIR/tasks/<kind>/<key>.nc (key: sha256 of the task and its "
        "parameters), written atomically; results that exist and validate are reused, so running "
        "the command again computes only what is missing. A failed task is retried, then "
        "recorded under DIR/errors/<kind>/ while the rest goes on.",
        epilog="Exit status: 0 every task done; 1 some tasks failed (recorded); 2 bad workflow "
        "file or "
        "arguments. Example: multisinter sweep workflows/scenes/sweep_two_particle_sintering.toml "
        "-o results/sweep --workers 2. Analyse with "
        "workflows.store.Store('DIR').open_mfdataset('KIND') "
        "(dims task, record; time and the task parameters as coordinates). The log: DIR/run.log.",
    )
    p.add_argument("workflow", metavar="WORKFLOW.toml", help="the workflow file")
    p.add_argument(
        "-o", "--output", metavar="DIR", required=True, help="run folder (created if missing)"
    )
    _cluster_options(p)
    p.set_defaults(func=cmd_sweep)
    return p


def cmd_sweep(args) -> int:
    # the pipeline is imported here, not at the top: it imports scikit-fem, ~60 ms of every
    # command's start-up (multisinter --help included)
    from .pipeline import run_workflow_sweep

    out = _out_dir(args.output)
    wf = load_workflow(args.workflow, parse_set(args.set) or None)
    _cluster_args(args, wf.section("cluster"), wf.path)
    res = run_workflow_sweep(
        wf,
        out,
        scheduler=args.scheduler,
        n_workers=args.workers,
        retries=args.retries,
        progress=args.progress,
    )
    print(res.summary())
    print(f"results: {res.store.folder(res.kind)} (log: {Path(out) / 'run.log'})")
    return EXIT_OK if res.ok else EXIT_FAILED


def add_multiscale(sub):
    p = sub.add_parser(
        "multiscale",
        help="run the multiscale hot-pressing workflow (RVE sweep -> table -> FE die -> report)",
        description="Run a multiscale workflow file (kind = 'multiscale', see "
        "workflows/scenes/multiscale_*.toml): "
        "the RVE sweep over the states the process passes through (dask), the identification of "
        "the constitutive table, the FE die model of the specimen and the report. Every stage's "
        "result is stored under its key in DIR; running the command again (after an interruption, "
        "say) recomputes only what is missing.",
        epilog="Exit status: 0 done; 1 a stage failed; 2 bad workflow file or arguments. Writes "
        "DIR/constitutive_table.nc, DIR/fem/die.nc, DIR/fem/vtu/die.pvd, DIR/fem/die.xdmf, "
        "DIR/report/index.md. Example: multisinter multiscale "
        "workflows/scenes/multiscale_nial_30MPa.toml "
        "-o results/multiscale_30MPa",
    )
    p.add_argument("workflow", metavar="WORKFLOW.toml", help="the workflow file")
    p.add_argument(
        "-o", "--output", metavar="DIR", required=True, help="run folder (created if missing)"
    )
    p.add_argument(
        "--report",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="write the report at the end (default: yes)",
    )
    _cluster_options(p)
    p.set_defaults(func=cmd_multiscale)
    return p


def cmd_multiscale(args) -> int:
    # the pipeline is imported here, not at the top: it imports scikit-fem, ~60 ms of every
    # command's start-up (multisinter --help included)
    from .pipeline import PipelineError, run_multiscale

    out = _out_dir(args.output)
    wf = load_workflow(args.workflow, parse_set(args.set) or None)
    _cluster_args(args, wf.section("cluster"), wf.path)
    try:
        man = run_multiscale(
            wf,
            out,
            scheduler=args.scheduler,
            n_workers=args.workers,
            retries=args.retries,
            progress=args.progress,
            report=args.report,
        )
    except PipelineError as e:
        print(f"{PROG}: error: {e} (log: {Path(out) / 'run.log'})", file=sys.stderr)
        return EXIT_FAILED
    stages = ", ".join(
        f"{k} {v}" if isinstance(v, str) else f"{k} {v['computed']} computed, {v['cached']} reused"
        for k, v in man["stages"].items()
    )
    stale = sum(man.get("stale", {}).values())
    report = Path(out) / man["report"] if "report" in man else "not written"
    print(
        f"done in {man['wall_s']:.1f} s: {stages}; {stale} stale results recomputed; report: "
        f"{report}; "
        f"log: {Path(out) / 'run.log'}"
    )
    return EXIT_OK


def add_fem(sub):
    p = sub.add_parser(
        "fem",
        help="run the FE die model alone (the FE stage of a multiscale workflow)",
        description="Run the axisymmetric FE die model of a multiscale workflow file alone: the "
        "stage 'multisinter "
        "multiscale' runs after the table, with the same inputs ([protocol], [material], [fem], "
        "[homogenization]) and the same code (workflows.pipeline.fe_stage), so the same inputs "
        "give "
        "the same numbers. The material: the closed-form Olevsky law of [homogenization] "
        "(homogenization.material = 'olevsky'), or with --table a constitutive table written by a "
        "multiscale run (homogenization.material = 'table'; homogenization.extrapolation applies). "
        "The result is stored under its key in DIR (DIR/tasks/fem/): running the command again "
        "reuses it.",
        epilog="Exit status: 0 done; 1 the FE run failed; 2 bad workflow file or arguments. Writes "
        "DIR/fem/die.nc "
        "(output.fem of the workflow), DIR/fem/vtu/die.pvd and DIR/fem/die.xdmf (unless fem.vtu / "
        "fem.xdmf "
        "= false), DIR/run.log. Examples: multisinter fem "
        "workflows/scenes/multiscale_nial_30MPa_olevsky.toml "
        "-o results/fem_olevsky --set fem.nr=4 --set fem.nz=2; multisinter fem "
        "workflows/scenes/multiscale_nial_30MPa.toml -o results/fem_table --table "
        "results/multiscale_30MPa/constitutive_table.nc",
    )
    p.add_argument(
        "workflow", metavar="WORKFLOW.toml", help="the workflow file (kind = 'multiscale')"
    )
    p.add_argument(
        "-o", "--output", metavar="DIR", required=True, help="run folder (created if missing)"
    )
    p.add_argument(
        "--table",
        metavar="PATH",
        default=None,
        help="constitutive table (netCDF, e.g. DIR/constitutive_table.nc of a multiscale run) as "
        "the "
        "material; needs homogenization.material = 'table' (default: none, the Olevsky law of "
        "[homogenization])",
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one key of the workflow file (repeatable), e.g. --set fem.nr=4 "
        "--set protocol.pressure=5e6; VALUE is a TOML value",
    )
    p.set_defaults(func=cmd_fem)
    return p


def _read_table(text: str):
    """The constitutive table ``--table PATH`` and its key: the store key it was written under (a
    table of a multiscale run), else the digest of its data."""
    f = Path(text)
    if f.is_dir():
        raise SceneError(f"--table {text}: is a folder, not a constitutive table (netCDF)")
    if not f.is_file():
        raise SceneError(f"--table {text}: no such file")
    try:
        table = xr.load_dataset(f)
    except Exception as e:  # noqa: BLE001 - any unreadable file is a usage error
        raise SceneError(f"--table {text}: cannot read a netCDF file: {e}") from None
    missing = [
        v
        for v in (
            "relative_density",
            "temperature",
            "sintering_stress",
            "bulk_viscosity",
            "shear_viscosity",
        )
        if v not in table.variables
    ]
    if missing:
        raise SceneError(
            f"--table {text}: is not a constitutive table (it lacks {', '.join(missing)}; "
            "a multiscale run writes one as DIR/constitutive_table.nc)"
        )
    return table, str(table.attrs.get(KEY_ATTR) or data_digest(table))


def cmd_fem(args) -> int:
    # the pipeline is imported here, not at the top: it imports scikit-fem, ~60 ms of every
    # command's start-up (multisinter --help included)
    from .pipeline import (
        PipelineError,
        fe_stage,
        olevsky_material,
        table_material,
        write_fe_outputs,
    )

    out = _out_dir(args.output)
    wf = load_workflow(args.workflow, parse_set(args.set) or None)
    if wf.kind != "multiscale":
        raise SceneError(
            f"workflow.kind is {wf.kind!r}; 'multisinter fem' runs the FE die model of a kind = "
            "'multiscale' workflow",
            path=wf.path,
            key="workflow.kind",
            value=wf.kind,
        )
    fem_dir = wf.output_paths(out)["fem"]
    check_writable(fem_dir, "output.fem", folder=True, path=wf.path)
    fem_cfg = wf.fem_config()
    if args.table is not None:
        if wf.material_kind != "table":
            raise SceneError(
                f"--table {args.table}: the workflow's homogenization.material is "
                f"{wf.material_kind!r}; a table is the material of homogenization.material = "
                "'table' "
                "(leave out --table for the Olevsky law, or give a table workflow)",
                path=wf.path,
                key="homogenization.material",
                value=wf.material_kind,
            )
        table, tkey = _read_table(args.table)
        try:
            material, mat_params, fem_cfg = table_material(wf, table, tkey, fem_cfg)
        except (ValueError, KeyError, TypeError) as e:
            raise SceneError(
                f"--table {args.table}: not a usable constitutive table: {e}"
            ) from None
    else:
        if wf.material_kind == "table":
            raise SceneError(
                "homogenization.material is 'table': give --table PATH, the constitutive table of "
                "a "
                "multiscale run (DIR/constitutive_table.nc), or run 'multisinter multiscale'",
                path=wf.path,
                key="homogenization.material",
                value="table",
            )
        material, mat_params = olevsky_material(wf)
    log = get_logger("fem")
    with run_log(out):
        log.info("FE die model of %r (%s material) into %s", wf.name, mat_params["kind"], out)
        try:
            die_ds, _, cached = fe_stage(wf, Store(out), fem_dir, material, mat_params, fem_cfg)
            written = write_fe_outputs(wf, die_ds, fem_dir)
        except PipelineError as e:
            log.error("the run stopped: %s", e)
            print(f"{PROG}: error: {e} (log: {Path(out) / 'run.log'})", file=sys.stderr)
            return EXIT_FAILED
    rho = die_ds.sinter.density
    hold = float(die_ds.sinter.stage("sintering").sinter.density[-1])
    print(
        f"FE die model ({mat_params['kind']}, {'reused' if cached else 'computed'}): mean relative "
        "density "
        f"{hold:.4f} at the end of the hold, {float(rho[-1]):.4f} at the end; wrote "
        + ", ".join(str(p) for p in written.values())
        + f"; log: {Path(out) / 'run.log'}"
    )
    return EXIT_OK


def add_fe2(sub):
    p = sub.add_parser(
        "fe2",
        help="run an FE^2 workflow: the die model with live DEM RVEs as its material",
        description="Run an FE^2 workflow file (kind = 'fe2', see "
        "workflows/scenes/fe2_nial_30MPa.toml): the "
        "axisymmetric die model through the isothermal hold of [protocol] (or, with fe2.protocol = "
        "'full', workflows/scenes/fe2_nial_30MPa_protocol.toml, through the whole [protocol]: the "
        "RVEs "
        "at or above the switch temperature, the outside table fe2.table elsewhere), its "
        "quadrature "
        "points in [fe2] n_clusters clusters, each with a live DEM RVE that is probed for its "
        "viscosities and "
        "advanced with its cluster's strain rate every step (workflows.fe2.run_fe2; the RVE tasks "
        "on "
        "dask, or in this process when one worker is all the run can use). After every step a "
        "checkpoint is written to DIR/checkpoint/; after an interruption --resume continues from "
        "it with the same numbers as a run that was not interrupted. The checkpoint is removed "
        "once "
        "DIR/fe2.nc is written.",
        epilog="Exit status: 0 done; 1 the run failed or stopped at fe2.max_steps before the end "
        "of its schedule "
        "(the checkpoint is kept); 2 bad workflow file or arguments. Writes DIR/fe2.nc (the die "
        "dataset with the "
        "clusters' RVE diagnostics), DIR/workflow.toml, DIR/run.log. Example: multisinter fe2 "
        "workflows/scenes/fe2_nial_30MPa.toml -o results/fe2_30MPa; after an interruption: "
        "multisinter fe2 "
        "workflows/scenes/fe2_nial_30MPa.toml -o results/fe2_30MPa --resume",
    )
    p.add_argument("workflow", metavar="WORKFLOW.toml", help="the workflow file (kind = 'fe2')")
    p.add_argument(
        "-o", "--output", metavar="DIR", required=True, help="run folder (created if missing)"
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue from DIR/checkpoint/ (refused when there is none, or when it was written "
        "for "
        "other inputs; default: start afresh, refused over an existing checkpoint)",
    )
    _cluster_options(p)
    p.set_defaults(func=cmd_fe2)
    return p


def cmd_fe2(args) -> int:
    # the FE^2 driver is imported here, not at the top: with scikit-fem and matplotlib (its plot)
    # it adds ~0.6 s to every command's start-up (multisinter --help included)
    from .fe2 import FE2_RESULT, FE2Error, FE2Incomplete, check_fe2_checkpoint, run_fe2_workflow

    out = _out_dir(args.output)
    wf = load_workflow(args.workflow, parse_set(args.set) or None)
    if wf.kind != "fe2":
        raise SceneError(
            f"workflow.kind is {wf.kind!r}; 'multisinter fe2' runs kind = 'fe2' (use 'multisinter "
            f"{'sweep' if wf.kind == 'sweep' else 'multiscale'}' for this one)",
            path=wf.path,
            key="workflow.kind",
            value=wf.kind,
        )
    _cluster_args(args, wf.section("cluster"), wf.path)
    if (Path(out) / FE2_RESULT).is_dir():
        raise SceneError(
            f"-o {out}: {Path(out) / FE2_RESULT} is a folder, so the result cannot be written"
        )
    check_fe2_checkpoint(wf, out, args.resume)
    try:
        ds = run_fe2_workflow(
            wf,
            out,
            scheduler=args.scheduler,
            n_workers=args.workers,
            retries=args.retries,
            resume=args.resume,
            progress=args.progress,
        )
    except (FE2Incomplete, FE2Error) as e:
        print(f"{PROG}: error: {e} (log: {Path(out) / 'run.log'})", file=sys.stderr)
        return EXIT_FAILED
    except SceneError:  # a bad input found at run time (e.g. fe2.table unreadable): exit 2 in main
        raise
    except (
        ValueError
    ) as e:  # the inputs were checked: an RVE or the die model reached a limit of its model
        ck = Path(out) / "checkpoint"
        kept = (
            f"; the last good step's checkpoint is kept in {ck}"
            if (ck / "manifest.json").is_file()
            else ""
        )
        print(
            f"{PROG}: error: the FE^2 run failed: {e}{kept} (log: {Path(out) / 'run.log'})",
            file=sys.stderr,
        )
        return EXIT_FAILED
    print(
        f"FE^2 ({ds.attrs['fe2_n_clusters_used']} clusters of "
        f"{ds.attrs['fe2_n_particles']}-particle RVEs): mean "
        f"relative density {float(ds['mean_relative_density'].values[-1]):.4f} at the end "
        f"(t = {float(ds['time'].values[-1]):g} s; from "
        f"{ds.attrs['fe2_initial_relative_density']:.4f}), "
        f"{ds.attrs['fe2_steps']} coupled steps; wrote {Path(out) / FE2_RESULT}; log: "
        f"{Path(out) / 'run.log'}"
    )
    return EXIT_OK


def add_report(sub):
    p = sub.add_parser(
        "report",
        help="write the report of a multiscale run folder",
        description="Write the report of a run folder of 'multisinter multiscale': PNGs (density "
        "vs time with "
        "the paper's measured points, the specimen's density field at the end of the hold, the "
        "constitutive table, the RVE runs) and index.md, with the benchmark speed-vs-error tables "
        "copied beside them.",
        epilog="Example: multisinter report results/multiscale_30MPa (writes "
        "results/multiscale_30MPa/report/)",
    )
    p.add_argument("run", metavar="DIR", help="the run folder (with manifest.json)")
    p.add_argument(
        "-o",
        "--output",
        metavar="REPORT_DIR",
        default=None,
        help="folder of the report (default: DIR/report)",
    )
    p.set_defaults(func=cmd_report)
    return p


def cmd_report(args) -> int:
    # the report is imported here, not at the top: its matplotlib adds ~0.5 s to every command's
    # start-up (multisinter --help included)
    from .report import make_report

    print(f"wrote {make_report(args.run, args.output)}")
    summ = Store(args.run).summary()
    if summ:
        print(
            "stored results: "
            + "; ".join(f"{k} {c['valid']} valid, {c['stale']} stale" for k, c in summ.items())
        )
    return EXIT_OK


def add_calibrate(sub):
    p = sub.add_parser(
        "calibrate",
        help="fit dH_gb to the measured densities of Table 2 (the paper's fitting parameter)",
        description="Calibrate the activation enthalpy of grain-boundary diffusion dH_gb, the "
        "paper's one fitting "
        "parameter, against the measured densities (Table 2) at the fitting pressure with the die "
        "scene: a first bracket, then golden-section search, every trial the full hot-pressing "
        "protocol for every packing seed, each run a task of the store (cached: running the "
        "command "
        "again reuses every run) on a dask cluster. Then the held-out pressures, the best value "
        "per "
        "pressure, the sensitivity to the inputs the paper does not give and a verification at the "
        "paper's particle count. Every key of CALIBRATION.toml is optional "
        "(workflows/calibrations/calibration_nial.toml documents them all).",
        epilog="Exit status: 0 done; 1 the calibration could not finish (the reason is printed); 2 "
        "bad file or "
        "arguments. Writes DIR/material.toml (name it from a scene or workflow file as [material] "
        "file = ...), DIR/calibration.nc, DIR/calibration.json, DIR/report/index.md (fit.png, "
        "objective.png), "
        "DIR/run.log. Example: multisinter calibrate workflows/calibrations/calibration_nial.toml "
        "-o results/calibration",
    )
    p.add_argument(
        "calibration",
        metavar="CALIBRATION.toml",
        nargs="?",
        default=None,
        help="the calibration file (default: every default)",
    )
    p.add_argument(
        "-o", "--output", metavar="DIR", required=True, help="run folder (created if missing)"
    )
    p.add_argument(
        "--sensitivity",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run the sensitivity alternatives (default: calibration.sensitivity of the file, else "
        "yes)",
    )
    p.add_argument(
        "--verification",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="run the verification at verification.n_particles (default: verification.enabled, "
        "else yes)",
    )
    _cluster_options(p)
    p.set_defaults(func=cmd_calibrate)
    return p


def cmd_calibrate(args) -> int:
    out = _out_dir(args.output)
    cfg = load_calibration(args.calibration, parse_set(args.set) or None)
    _cluster_args(args, cfg.cluster, cfg.path)
    try:
        s = run_calibration(
            cfg,
            out,
            scheduler=args.scheduler,
            n_workers=args.workers,
            retries=args.retries,
            progress=args.progress,
            sensitivity=args.sensitivity,
            verification=args.verification,
        )
    except CalibrationError as e:
        print(f"{PROG}: error: {e} (log: {Path(out) / 'run.log'})", file=sys.stderr)
        return EXIT_FAILED
    f = s["fit"]
    held = ", ".join(
        f"{h['pressure'] / 1e6:g} MPa largest difference {h.get('max_abs', float('nan')):.3f}"
        for h in s["held_out"]
    )
    print(
        f"{s['parameter']} = {f['best'] / 1e3:.2f} kJ/mol (seeds ±{f['seed_std'] / 1e3:.1f}; paper "
        f"{s['paper_value'] / 1e3:.0f}) at {s['fit_pressure'] / 1e6:g} MPa: RMS {f['rms']:.4f}, "
        "largest difference "
        f"{f['trial']['max_abs']:.3f}; held out: {held}; {s['wall_s'] / 60:.1f} min. Material: "
        f"{Path(out) / 'material.toml'}; report: {s['report']}"
    )
    return EXIT_OK


# ------------------------------------------------------------------------------------------------
# check
# ------------------------------------------------------------------------------------------------
FILE_TYPES = {"scene": "run", "workflow": "multiscale | sweep | fe2", "calibration": "calibrate"}


def detect_file_type(path) -> str | None:
    """``"scene"`` | ``"workflow"`` | ``"calibration"`` by the file's ``[scene]`` / ``[workflow]`` /
    ``[calibration]`` table (a header, or a dotted key ``scene.kind = ...`` at the top); ``None``
    when the file cannot be read or has none of them. The text is only looked at here: the
    loader of the type reads and checks the file itself (so its messages are the command's)."""
    try:
        with open(path, "rb") as fh:
            text = fh.read(MAX_DETECT_BYTES).decode("utf-8", errors="replace")
    except OSError:
        return None
    found = []
    for t in FILE_TYPES:
        if re.search(rf"^\s*(\[\s*{t}\s*\]|{t}\s*\.\s*[A-Za-z_]+\s*=)", text, re.MULTILINE):
            found.append(t)
    if len(found) > 1:
        raise SceneError(
            f"has {' and '.join(f'[{t}]' for t in found)}: a file is one of a scene ([scene]), a "
            "workflow ([workflow]) or a calibration ([calibration]); give --as TYPE to check it "
            "as one",
            path=Path(path),
        )
    return found[0] if found else None


def _plain(obj, limit: int = 64):
    """``obj`` as JSON data: dataclasses as tables, arrays as lists (larger ones as a summary:
    shape, min, max), paths as strings."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name), limit) for f in dataclasses.fields(obj)}
    if isinstance(obj, np.ndarray):
        if obj.size <= limit:
            return _plain(obj.tolist(), limit)
        return {
            "array": list(obj.shape),
            "dtype": str(obj.dtype),
            "min": float(np.min(obj)),
            "max": float(np.max(obj)),
        }
    if isinstance(obj, dict):
        return {str(k): _plain(v, limit) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v, limit) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    return str(obj)


def resolved_scene(scene) -> dict:
    """What ``multisinter run`` would run: the validated configuration, the resolved material and
    contact model and the keyword arguments of the ``dem.scenes`` function."""
    kw = dict(scene.kwargs)
    if "packing" in kw:  # a packing read from packing.file
        pk = kw["packing"]
        kw["packing"] = {
            "file": str(scene.packing_file),
            "n_particles": int(len(pk.radii)),
            "die_radius": pk.die_radius,
            "height": pk.height,
            "seed": pk.seed,
        }
    out = {
        "type": "scene",
        "command": "multisinter run",
        "file": str(scene.path) if scene.path else None,
        "kind": scene.kind,
        "config": scene.config,
        "material": scene.material,
        "contact": scene.contact.resolved(scene.material),
        "function": SCENES[scene.kind].entry_point,
        "kwargs": kw,
    }
    if scene.kind in DIES and "packing" not in scene.kwargs:
        out["packing"] = {
            "function": "multisinter.dem.scenes.generate_die_packing",
            "kwargs": scene.packing_kw,
        }
    elif scene.packing_kw:
        out["packing_kw"] = scene.packing_kw
    if scene.save_packing is not None:
        out["save_packing"] = scene.save_packing
    out["threads"] = scene.threads
    out["output"] = {"plot": scene.plot, "table": scene.table}
    return _plain(out)


def resolved_workflow(wf) -> dict:
    """What ``multisinter multiscale`` / ``sweep`` would run: the validated configuration, the
    resolved material, schedule, FE configuration and the tasks."""
    # the FE model and the pipeline are imported here, not at the top: with scikit-fem they add
    # ~60 ms to every command's start-up (multisinter --help included)
    from multisinter import fem

    from .pipeline import comparison_table_mode, rve_cases

    mat = dict(wf.section("material"))
    out = {
        "type": "workflow",
        "command": f"multisinter {wf.kind}",
        "file": str(wf.path) if wf.path else None,
        "kind": wf.kind,
        "name": wf.name,
        "config": wf.config,
        "material": get_material(mat.pop("preset", "NiAl"), **mat),
    }
    if wf.kind == "sweep":
        params = wf.sweep_params()
        out.update(
            {
                "task": wf.section("sweep")["task"],
                "function": TASKS[wf.section("sweep")["task"]],
                "n_tasks": len(params),
                "tasks": params[:MAX_LISTED],
            }
        )
    elif wf.kind == "multiscale":
        out["schedule"] = wf.schedule()
        h = {"material": wf.material_kind}
        if wf.material_kind == "olevsky":
            h["olevsky"] = olevsky_from_params(wf.olevsky_params(), wf.section("material")).attrs()
        else:
            cases = rve_cases(wf)
            h.update(
                {
                    "n_rve_cases": len(cases),
                    "rve_cases": cases[:MAX_LISTED],
                    "identify": wf.identify_options(),
                    "extrapolation": wf.section("homogenization").get("extrapolation", "error"),
                }
            )
            if (
                wf.comparison() is not None
            ):  # the comparison chain's table: rescaled or its own RVE runs
                h["comparison_table"] = dict(
                    zip(("mode", "reason"), comparison_table_mode(wf, wf.comparison()))
                )
        out["homogenization"] = h
        fe = wf.section("fem")
        out["fem"] = {
            "config": fem.DieConfig(
                **{k: (tuple(v) if isinstance(v, list) else v) for k, v in wf.fem_config().items()}
            ),
            "vtu": fe.get("vtu", True),
            "xdmf": fe.get("xdmf", True),
            "output_stride": fe.get("output_stride", 1),
        }
        out["output"] = {**OUTPUT_DEFAULTS, **wf.section("output")}
    elif wf.kind == "fe2":
        spec_kw, run_kw = wf.fe2_options()
        out.update(
            {
                "schedule": wf.fe2_schedule(),
                "rve": {
                    "function": "multisinter.workflows.fe2.RVESpec.from_packing",
                    "kwargs": spec_kw,
                },
                "run_fe2": run_kw,
                "fem": fem.DieConfig(
                    **{
                        k: (tuple(v) if isinstance(v, list) else v)
                        for k, v in wf.fem_config().items()
                    }
                ),
                "quadrature_points": fe2_quadrature_points(wf.section("fem")),
            }
        )
    if "comparison_material" in wf.config:
        cm = dict(wf.config["comparison_material"])
        out["comparison_material"] = get_material(cm.pop("preset", "NiAl"), **cm)
    return _plain(out)


def resolved_calibration(cfg) -> dict:
    """What ``multisinter calibrate`` would run: every field of the calibration and the paper's
    value of the parameter."""
    d = {f.name: getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name != "text"}
    return _plain(
        {
            "type": "calibration",
            "command": "multisinter calibrate",
            "file": cfg.path,
            **d,
            "paper_value": cfg.paper_value,
        }
    )


MAX_DETECT_BYTES = 11 * 2**20  # more than a scene file may hold (tomlio.MAX_FILE_BYTES)
MAX_LISTED = 20  # tasks / RVE cases printed by check (the count is printed too)


def add_check(sub):
    p = sub.add_parser(
        "check",
        help="validate a scene, workflow or calibration file and print what would run",
        description="Validate a scene file ([scene]), workflow file ([workflow]) or calibration "
        "file "
        "([calibration]) with the loader of the command that runs it ('run', 'multiscale' / "
        "'sweep' / 'fe2', 'calibrate'), so a bad file is refused with the same message and exit "
        "status. "
        "On success print the resolved parameters as JSON on stdout: the validated configuration "
        "with --set applied, the material with every field, and for a scene the keyword arguments "
        "the dem.scenes function receives (for a workflow the schedule, FE configuration and "
        "tasks). Nothing is run and nothing is written.",
        epilog="Exit status: 0 the file is valid; 2 it is not (the message names the file, "
        "section.key and "
        "value). Examples: multisinter check workflows/scenes/hot_pressing_hertz_30MPa.toml "
        "--set scene.n_particles=300; multisinter check "
        "workflows/scenes/multiscale_nial_30MPa.toml; "
        "multisinter check my.toml --as scene",
    )
    p.add_argument("file", metavar="FILE", help="the scene, workflow or calibration file (TOML)")
    p.add_argument(
        "--as",
        dest="as_type",
        choices=tuple(FILE_TYPES),
        default=None,
        help="check the file as this type (default: by its [scene], [workflow] or [calibration] "
        "table)",
    )
    p.add_argument(
        "--set",
        metavar="SECTION.KEY=VALUE",
        action="append",
        default=[],
        help="override one key of the file (repeatable), as for the command that runs it; VALUE is "
        "a TOML value",
    )
    p.set_defaults(func=cmd_check, scheduler=None, workers=None)
    return p


def cmd_check(args) -> int:
    t = args.as_type or detect_file_type(args.file)
    if t is None:
        read_text_file(args.file, "scene, workflow or calibration file")  # names an unreadable file
        raise SceneError(
            "has no [scene], [workflow] or [calibration] table, so it is none of a scene, workflow "
            "or calibration file (give --as scene | workflow | calibration to check it as one)",
            path=Path(args.file),
        )
    overrides = parse_set(args.set)
    if t == "scene":
        res = resolved_scene(load_scene(args.file, overrides or None))
    elif t == "workflow":
        wf = load_workflow(args.file, overrides or None)
        _cluster_args(args, wf.section("cluster"), wf.path)
        res = resolved_workflow(wf)
    else:
        cfg = load_calibration(args.file, overrides or None)
        _cluster_args(args, cfg.cluster, cfg.path)
        res = resolved_calibration(cfg)
    print(json.dumps(res, indent=2))
    return EXIT_OK


COMMANDS = {
    "run": add_run,
    "sweep": add_sweep,
    "multiscale": add_multiscale,
    "report": add_report,
    "calibrate": add_calibrate,
    "check": add_check,
    "fem": add_fem,
    "fe2": add_fe2,
}


def add_log_options(p, top: bool) -> None:
    """``--log-level``, ``-v`` and ``-q`` on the program (``top``) and on each subcommand, so that
    they work before or after the subcommand's name; a subcommand's copy sets a value only when it
    is given (``SUPPRESS``), so it never resets one given before the name."""
    default = {} if top else {"default": argparse.SUPPRESS}
    p.add_argument(
        "--log-level",
        metavar="LEVEL",
        type=str.upper,
        choices=LEVELS,
        help="log on stderr from this level up: " + " | ".join(LEVELS) + " (any case; default: "
        "INFO); the commands with a run folder (-o DIR) also write the log to DIR/run.log",
        **({"default": "INFO"} if top else default),
    )
    p.add_argument(
        "-v",
        "--verbose",
        action="count",
        help="one level more per -v than --log-level (-v: DEBUG)",
        **({"default": 0} if top else default),
    )
    p.add_argument(
        "-q",
        "--quiet",
        action="count",
        help="one level less per -q than --log-level (-q: WARNING, -qq: ERROR)",
        **({"default": 0} if top else default),
    )


def log_level(args) -> str:
    """The level of ``--log-level`` moved by ``-v`` (one level down each) and ``-q`` (one up),
    held within :data:`LEVELS`."""
    i = LEVELS.index(args.log_level) - args.verbose + args.quiet
    return LEVELS[min(max(i, 0), len(LEVELS) - 1)]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog=PROG,
        description="multisinter: multiscale modelling of pressure-assisted sintering. "
        "Run DEM scenes from scene files and multiscale workflows from workflow files "
        "(TOML); results are xarray/netCDF.",
        epilog=f"'{PROG} COMMAND --help' documents each command. 'python -m multisinter' is the "
        "same program.",
    )
    try:
        v = version("multisinter")
    except Exception:  # noqa: BLE001 - not installed
        v = "unknown"
    parser.add_argument("--version", action="version", version=f"{PROG} {v}")
    add_log_options(parser, top=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for add in COMMANDS.values():
        add_log_options(add(sub), top=False)
    return parser


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    configure(log_level(args), summaries=False)  # the commands print their summaries on stdout
    try:
        return args.func(args)
    except SceneError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_USAGE
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130
    except OSError as e:  # writing the results (disk full, permissions)
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return EXIT_FAILED
    except Exception as e:  # noqa: BLE001
        # a plain RuntimeError is how a scene reports a run that did not finish (a step budget
        # spent)
        if isinstance(e, SimulationError) or type(e) is RuntimeError:
            print(f"{PROG}: error: {e}", file=sys.stderr)
            return EXIT_FAILED
        raise


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
