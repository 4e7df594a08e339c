"""Mesh and step convergence of the die model, measured on material regions.

The density field of two runs on nested meshes is compared on the *material* cells of a coarse
mesh: every cell of a finer run is assigned (by its initial centroid) to the coarse cell that
contained it at t = 0, and the coarse-cell density of the fine run is the fine cells' mass over
their current volume. Both runs then describe the same material regions, so the difference is a
discretization error and not an interpolation artefact of piecewise-constant output.

Observed orders come from successive differences of a refinement sequence with ratio 2:
``e_k = |q_k - q_{k+1}|`` and ``p_k = log2(e_k / e_{k+1})`` (for the field, ``e_k`` is the
volume-weighted RMS difference of the coarse-cell densities).
"""

from __future__ import annotations

import numpy as np
from skfem import MeshQuad, MeshTri

from .mesh import die_mesh

__all__ = ["region_density", "probe_cells", "end_index", "observed_orders", "refinement_table"]


def end_index(ds, stage="sintering"):
    """Record index of the end of ``stage`` (default: the sintering hold), else the last record."""
    idx = np.where(ds.stage.values == stage)[0]
    return int(idx[-1]) if idx.size else ds.sizes["time"] - 1


def region_density(ds, n, coarse):
    """Density of the run ``ds`` at record ``n`` on the material cells of the (linear, initial)
    ``coarse`` mesh: returns (density per coarse cell, current volume per coarse cell)."""
    nv = int(ds.attrs["n_vertices"])
    X0 = ds.position.values[0, :nv]
    cen = X0[ds.cells.values].mean(axis=1)
    find = coarse.element_finder()
    owner = find(cen[:, 0], cen[:, 1])
    vol = ds.cell_volume.values[n]
    mass = ds.relative_density.values[n] * vol
    nc = coarse.t.shape[1]
    M = np.bincount(owner, mass, minlength=nc)
    V = np.bincount(owner, vol, minlength=nc)
    return M / V, V


def probe_cells(ds, n, pr, pz):
    """Index of the cell holding the material point that started at ``(pr R, pz H0)`` (normalized
    initial coordinates), and its current position at record ``n``. The mesh is Lagrangian, so a
    cell is a material region: the probe follows the material (robust to a non-flat top face)."""
    nv = int(ds.attrs["n_vertices"])
    X0 = ds.position.values[0, :nv].T
    cells = ds.cells.values.T
    lin = (MeshTri if cells.shape[0] == 3 else MeshQuad)(X0, cells, sort_t=False)
    idx = lin.element_finder()(
        np.asarray(pr, float) * X0[0].max(), np.asarray(pz, float) * X0[1].max()
    )
    return idx, ds.position.values[n][ds.cells.values[idx]].mean(axis=1)


def coarse_mesh(cfg, nr, nz):
    """The linear initial mesh whose cells are the material regions of the comparison."""
    m = die_mesh(cfg.radius, cfg.height, nr, nz, cfg.element, 1, cfg.grading_r, cfg.grading_z)
    return (
        MeshTri(m.p, m.t, sort_t=False)
        if cfg.element == "tri"
        else MeshQuad(m.p, m.t, sort_t=False)
    )


def observed_orders(errors):
    e = np.asarray(errors, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log2(e[:-1] / e[1:])


def refinement_table(runs, coarse, stage="sintering", h0=None):
    """Rows for a refinement sequence ``runs`` (Datasets, each refined by 2 over the previous):
    punch displacement ``H0 - h`` and region density at the end of ``stage``, the successive
    differences and the observed orders."""
    disp, fields, vols = [], [], []
    for ds in runs:
        n = end_index(ds, stage)
        H0 = float(ds.height.values[0]) if h0 is None else h0
        disp.append(H0 - float(ds.height.values[n]))
        f, v = region_density(ds, n, coarse)
        fields.append(f)
        vols.append(v)
    d_err = [abs(disp[k] - disp[k + 1]) for k in range(len(runs) - 1)]
    f_err = [
        float(np.sqrt(np.sum(vols[-1] * (fields[k] - fields[k + 1]) ** 2) / np.sum(vols[-1])))
        for k in range(len(runs) - 1)
    ]
    return dict(
        displacement=np.array(disp),
        displacement_diff=np.array(d_err),
        displacement_order=observed_orders(d_err),
        field_diff=np.array(f_err),
        field_order=observed_orders(f_err),
        fields=fields,
    )
