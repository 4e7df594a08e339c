"""The packing library: jammed RVE packings shipped with the project, so that a run does not
generate (and compile the generator of) a packing that is an input like any other.

A packing of :func:`homogenization.rve.generate_rve` is a pure function of its inputs (particle
count, seed, jamming pressure, elastic law, material overrides) on one machine, but generating it
costs a fresh process its longest numba compilation (the loose insertion and the frictionless
compression: about 20 s of the ~45 s a one-thread worker compiles) plus the settling run, and a
chaotic packing differs in its bits from one CPU or library version to another. The library holds
the packings the default workflows start from (:data:`SHIPPED`), generated once by
``python -m multisinter.homogenization.library`` (:func:`homogenization.rve.regenerate_library`)
and stored as netCDF under
``homogenization/packings/``:
every machine then starts its RVE runs from the same packing, and the main job's workers compile
only the kernels of the runs themselves.

:func:`lookup` gives a library packing for a set of inputs, or ``None`` when the library has none
or has one from another model revision (``dem.versions.MODEL_REVISION``: the file is then out of
date, logged as a warning, and the packing is generated instead;
``tests/test_homogenization_library.py`` fails until the library is regenerated).
:func:`homogenization.rve.cached_packing` looks there first unless told ``source="generate"``.

Each file records what made it: the inputs, the model version, the library versions, the machine
and the packing's solid fraction; the tests check its stress and rest against the generator's
acceptance criteria.
"""

from __future__ import annotations

import hashlib
import json
import logging
import platform
from pathlib import Path

import numpy as np
import xarray as xr

from multisinter.dem import versions

__all__ = ["LIBRARY_DIR", "SHIPPED", "packing_inputs", "packing_name", "lookup", "write_packing"]

log = logging.getLogger("multisinter.library")

LIBRARY_DIR = Path(__file__).resolve().parent / "packings"

# (n_particles, seed, jamming_pressure [Pa], elastic, material overrides as JSON): the two packings
# of the main job and of the 5 MPa workflow (fitted seed 0, held-out seed 1)
SHIPPED = ((300, 0, 0.1e6, "hertz", "{}"), (300, 1, 0.1e6, "hertz", "{}"))


def packing_inputs(n_particles, seed, jamming_pressure, elastic, material_json) -> dict:
    """The inputs of a packing as plain JSON values (the overrides parsed): the key of its file."""
    return {
        "n_particles": int(n_particles),
        "seed": int(seed),
        "jamming_pressure": float(jamming_pressure),
        "elastic": str(elastic),
        "material": json.loads(material_json),
    }


def packing_name(n_particles, seed, jamming_pressure, elastic, material_json) -> str:
    """File name of a packing in the library: the count, the seed and a digest of all inputs."""
    key = json.dumps(
        packing_inputs(n_particles, seed, jamming_pressure, elastic, material_json),
        sort_keys=True,
        separators=(",", ":"),
    )
    digest = hashlib.sha256(key.encode()).hexdigest()[:12]
    return f"rve_n{int(n_particles)}_seed{int(seed)}_{digest}.nc"


def lookup(
    n_particles, seed, jamming_pressure, elastic, material_json, directory=None, quiet=False
):
    """``(positions, radii, H)`` of the library's packing for these inputs (the arguments of
    :func:`homogenization.rve.cached_packing`), or ``None``: no such file, or one written under
    another model revision (a warning says so unless ``quiet``); the revision is read at each
    call."""
    path = Path(directory or LIBRARY_DIR) / packing_name(
        n_particles, seed, jamming_pressure, elastic, material_json
    )
    if not path.is_file():
        return None
    with xr.open_dataset(path) as ds:
        ds.load()
    want = packing_inputs(n_particles, seed, jamming_pressure, elastic, material_json)
    got = json.loads(ds.attrs["inputs"])
    if got != want:  # a digest collision or a hand-edited file
        raise ValueError(f"packing library file {path} holds the packing of {got}, not of {want}")
    if int(ds.attrs["model_revision"]) != int(versions.MODEL_REVISION):
        if quiet:
            return None
        log.warning(
            "the packing library's %s was generated under model revision %s, this is revision %s: "
            "generating the packing instead (regenerate the library: python -m "
            "multisinter.homogenization.library)",
            path.name,
            ds.attrs["model_revision"],
            versions.MODEL_REVISION,
        )
        return None
    return (
        np.ascontiguousarray(ds["positions"].values, dtype=float),
        np.ascontiguousarray(ds["radii"].values, dtype=float),
        np.ascontiguousarray(ds["cell"].values, dtype=float),
    )


def write_packing(path, pos, rad, H, inputs: dict):
    """Write one library file (atomically: a temporary file renamed), with the packing's solid
    fraction at 20 degC in its attributes."""
    ds = xr.Dataset(
        {
            "positions": (("particle", "xyz"), np.asarray(pos, float), {"units": "m"}),
            "radii": (
                ("particle",),
                np.asarray(rad, float),
                {"units": "m", "long_name": "radii at 20 degC"},
            ),
            "cell": (
                ("i", "j"),
                np.asarray(H, float),
                {"units": "m", "long_name": "cell matrix (columns)"},
            ),
        }
    )
    ds.attrs = {
        "title": "jammed periodic RVE packing (homogenization.rve.generate_rve)",
        "inputs": json.dumps(inputs, sort_keys=True),
        "model_revision": int(versions.MODEL_REVISION),
        "multisinter_model": versions.model_version(),
        "machine": f"{platform.machine()} {platform.processor()}".strip(),
        **versions.library_versions(),
    }
    ds.attrs["relative_density"] = float(
        np.sum(4.0 / 3.0 * np.pi * np.asarray(rad, float) ** 3)
        / abs(np.linalg.det(np.asarray(H, float)))
    )
    path = Path(path)
    tmp = path.with_suffix(".tmp.nc")
    ds.to_netcdf(tmp)
    tmp.replace(path)
    return path


if __name__ == "__main__":
    # The command that regenerates the library. The generator is homogenization.rve, which takes
    # its packings from this module, so it is imported only where this module runs as a program.
    from multisinter.homogenization.rve import regenerate_library

    regenerate_library()
