"""Running a scene: a validated :class:`~workflows.scenefile.Scene` dispatched to its registered
scene function (:data:`dem.scenes.SCENES`), the dataset returned with the scene's provenance.

:func:`run_scene` takes a scene file, a dict or a validated Scene; it sets the numba threads of
the run, generates (and saves, with ``output.packing``) a die packing, writes the particle output
the scene asks for and its checkpoints (the scenes that take them), and records the validated
configuration in ``attrs["scene_config"]`` (JSON) and the file in ``attrs["scene_file"]``.
"""

from __future__ import annotations

import json

import numba
import xarray as xr

from multisinter.dem.atomic import write_atomic
from multisinter.dem.particle_output import ParticleOutput
from multisinter.dem.scenes import SCENES, DiePackingParams, generate_die_packing

from .errors import SceneError
from .scenefile import Scene, load_scene
from .schema import CHECKPOINT_KINDS

__all__ = ["run_scene", "jsonable"]


def jsonable(cfg):
    """``cfg`` as JSON data: arrays as lists, anything else JSON cannot hold as its text."""
    return json.loads(
        json.dumps(cfg, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    )


def _checkpoint_kwargs(scene: Scene, entry, checkpoint, checkpoint_every) -> dict:
    """The checkpoint keyword arguments of the scene function ``entry`` (empty without
    checkpoints); a scene without checkpoints, or ``checkpoint_every`` without a file, is
    refused."""
    ck_kw = {}  # checkpoints: only the scenes that take them (dem.scenes.hot_pressing)
    if checkpoint is not None or checkpoint_every is not None:
        if not entry.checkpoints:
            raise SceneError(
                f"a {scene.kind} scene has no checkpoints (only "
                f"{', '.join(sorted(CHECKPOINT_KINDS))} "
                "scenes do)",
                path=scene.path,
                key="scene.kind",
                value=scene.kind,
            )
        if checkpoint is None:
            raise SceneError("checkpoint_every is given without a checkpoint file", path=scene.path)
        ck_kw["checkpoint"] = str(checkpoint)
        if checkpoint_every is not None:
            ck_kw["checkpoint_every"] = int(checkpoint_every)
    return ck_kw


def _particle_writer(scene: Scene, particles) -> ParticleOutput | None:
    """The particle output of ``output.particles`` with the base name ``particles``, or ``None``;
    a base name without ``output.particles``, or the reverse, is refused."""
    fmt = scene.output.get("particles")
    if fmt is not None and particles is None:
        raise SceneError(
            "output.particles is set: give the base name of the particle files (run_scene(..., "
            "particles='results/run'); multisinter run uses OUT of -o OUT.nc)",
            path=scene.path,
            key="output.particles",
            value=fmt,
        )
    if fmt is None and particles is not None:
        raise SceneError(
            f"particles={str(particles)!r}: the scene does not ask for particle output (set "
            'output.particles = "vtu")',
            path=scene.path,
            key="output.particles",
        )
    writer = None
    if fmt is not None:
        try:
            writer = ParticleOutput(particles, every=scene.output.get("every", 1), fmt=fmt)
        except ValueError as e:
            raise SceneError(str(e), path=scene.path, key="output.particles", value=fmt) from None
    return writer


def run_scene(
    source,
    progress: bool = True,
    overrides: dict | None = None,
    threads: int | None = None,
    particles=None,
    checkpoint=None,
    checkpoint_every: int | None = None,
) -> xr.Dataset:
    """Validate a scene (path, dict or :class:`Scene`) and run it; returns the scene's dataset with
    the validated configuration in ``attrs["scene_config"]`` (JSON) and the file in
    ``attrs["scene_file"]``. ``overrides``: nested dict merged over the file (``None`` removes a
    key).
    ``checkpoint``: a netCDF path for the scene function's checkpoints (hot_pressing only; a file
    that exists is resumed from, bit for bit), written every ``checkpoint_every`` records.
    ``threads``: numba threads for this run (default: ``numerics.threads`` or unchanged).
    ``particles``: the base name ``OUT`` of the particle output the scene's ``output.particles``
    asks for (``OUT_particles.pvd``, ``OUT_particles/``; :mod:`dem.particle_output`); required then,
    and refused otherwise."""
    scene = source if isinstance(source, Scene) else load_scene(source, overrides)
    if isinstance(source, Scene) and overrides:
        raise TypeError("overrides apply to a file or dict, not to an already validated Scene")
    entry = SCENES[scene.kind]
    ck_kw = _checkpoint_kwargs(scene, entry, checkpoint, checkpoint_every)
    writer = _particle_writer(scene, particles)
    n_threads = threads or scene.threads
    old = None
    if n_threads:
        old = numba.get_num_threads()
        numba.set_num_threads(int(n_threads))
    try:
        kw = dict(scene.kwargs)
        if writer is not None:
            kw["particle_output"] = writer
        if scene.packing_kw is not None:
            if (
                entry.packing is DiePackingParams
            ):  # generated here, so that output.packing can save it
                pk = generate_die_packing(
                    material=scene.material, progress=progress, **scene.packing_kw
                )
                if scene.save_packing is not None:
                    write_atomic(scene.save_packing, lambda tmp: pk.to_dataset().to_netcdf(tmp))
                kw["packing"] = pk
            else:
                kw["packing_kw"] = scene.packing_kw
        ds = entry.call(scene.material, scene.contact, progress=progress, **kw, **ck_kw)
    except ValueError as e:
        # what only the run can find out (a random insertion that does not fit, say) is still a
        # problem of the scene's values: report it the same way
        raise SceneError(f"during the run: {e}", path=scene.path) from e
    finally:
        if old is not None:
            numba.set_num_threads(old)
    ds.attrs["scene_file"] = str(scene.path) if scene.path else ""
    ds.attrs["scene_config"] = json.dumps(jsonable(scene.config), sort_keys=True)
    if "description" in scene.config.get("scene", {}):
        ds.attrs["description"] = scene.config["scene"]["description"]
    if scene.packing_file is not None:
        ds.attrs["packing_file"] = str(scene.packing_file)
    if writer is not None:
        ds.attrs["particle_output"] = str(writer.pvd)
    return ds
