"""Particle output for ParaView (issue 15): the VTU series and its .pvd collection, read back with
meshio and with VTK's own XML reader, checked against the run's dataset and against geometry."""

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import meshio
import numba
import numpy as np
import pytest
import xarray as xr

from multisinter.dem.material import T_ROOM
from multisinter.dem.particle_output import ParticleOutput
from multisinter.dem.scenes import DiePacking, hot_pressing
from multisinter.workflows import cli
from multisinter.workflows.dispatch import run_scene
from multisinter.workflows.scenefile import load_scene

HP_FILE = (
    Path(__file__).resolve().parents[1] / "workflows" / "scenes" / "hot_pressing_hertz_30MPa.toml"
)
# 100 particles in a 100 um die, a 1 min hold, 2 records per stage (10 in all), every 2nd written
SMALL = {
    "scene": {"n_particles": 100, "die_diameter": 100e-6},
    "protocol": {"hold": 60.0},
    "numerics": {"n_output": 2, "min_steps_per_stage": 500, "inertia_target": 3e-3},
}
SETS = [
    "scene.n_particles=100",
    "scene.die_diameter=100e-6",
    "protocol.hold=60.0",
    "numerics.n_output=2",
    "numerics.min_steps_per_stage=500",
    "numerics.inertia_target=3e-3",
]


def _collection(pvd):
    """{frame time: {part: file}} of a .pvd, in file order."""
    out = {}
    for d in ET.parse(pvd).getroot().iter("DataSet"):
        out.setdefault(float(d.get("timestep")), {})[d.get("name")] = pvd.parent / d.get("file")
    return out


@pytest.fixture(scope="module")
def hp(tmp_path_factory):
    d = tmp_path_factory.mktemp("hp_particles")
    out = d / "hp.nc"
    rc = cli.main(
        [
            "run",
            str(HP_FILE),
            "-o",
            str(out),
            "--threads",
            "1",
            "--no-progress",
            "--no-plot",
            "--no-table",
            *[f"--set={s}" for s in SETS],
            "--set",
            f"output.packing='{d / 'packing.nc'}'",
            "--set",
            "output.particles='vtu'",
            "--set",
            "output.every=2",
        ]
    )
    assert rc == 0
    return d, xr.load_dataset(out)


def test_hot_pressing_series_matches_the_dataset(hp):
    d, ds = hp
    pvd = d / "hp_particles.pvd"
    assert ds.attrs["particle_output"] == str(pvd)
    frames = _collection(pvd)
    n_rec = ds.sizes["time"]
    assert n_rec == 10
    # frame 0 (the state before the first record), then records 2, 4, ..., 10
    rec = list(range(1, n_rec, 2))  # 0-based indices of the records written
    np.testing.assert_array_equal(list(frames), [0.0] + [float(t) for t in ds.time.values[rec]])
    pk = DiePacking.from_dataset(xr.load_dataset(d / "packing.nc"))
    alpha = load_scene(HP_FILE, SMALL).material.thermal_expansion
    for k, (t, parts) in enumerate(frames.items()):
        assert sorted(parts) == ["contacts", "particles", "walls"]
        p = meshio.read(parts["particles"])
        c = meshio.read(parts["contacts"])
        assert (
            p.points.shape == (100, 3)
            and p.cells[0].type == "vertex"
            and len(p.cells[0].data) == 100
        )
        lines = c.cells_dict["line"]
        state = c.cell_data["state"][0]
        neck = c.cell_data["neck_radius"][0]
        r = p.point_data["radius"]
        # every contact counted once at each of its two particles
        assert p.point_data["contacts"].sum() == 2 * len(lines)
        assert (
            p.point_data["bonded_contacts"]
            + p.point_data["sintering_contacts"]
            + p.point_data["capped_contacts"]
        ).sum() == 2 * np.count_nonzero(state > 0)
        # geometry: each line runs between the two centres, |x_j - x_i| = r_i + r_j - overlap r_eff
        i, j = c.cell_data["particle_i"][0], c.cell_data["particle_j"][0]
        np.testing.assert_allclose(c.points[lines[:, 0]], p.points[i], rtol=0, atol=0)
        length = np.linalg.norm(c.points[lines[:, 1]] - c.points[lines[:, 0]], axis=1)
        r_eff = r[i] * r[j] / (r[i] + r[j])
        np.testing.assert_allclose(
            length, r[i] + r[j] - c.cell_data["overlap"][0] * r_eff, rtol=1e-12
        )
        if k == 0:
            np.testing.assert_allclose(r, pk.radii, rtol=1e-12)  # room temperature, no growth
            continue
        m = rec[k - 1]
        # the dataset's counts and means at that record, from the contacts of the frame
        assert np.count_nonzero(state > 0) == int(ds.bonded_contacts.values[m])
        mean_neck = neck[state > 0].mean() if np.any(state > 0) else 0.0
        assert mean_neck == pytest.approx(float(ds.mean_neck_radius.values[m]), rel=1e-12)
        # thermal expansion of the radii, r = r_0 (1 + alpha (T - T_0)) (no mass conservation here)
        T = float(ds.temperature.values[m])
        np.testing.assert_allclose(r, pk.radii * (1 + alpha * (T - T_ROOM)), rtol=1e-9)
    # the walls: die wall (64 quads) and two punch discs at the punch positions (height of the
    # record)
    w = meshio.read(frames[float(ds.time.values[-1])]["walls"])
    assert len(w.cells_dict["quad"]) == 64 and len(w.cells_dict["triangle"]) == 128
    z = w.points[:, 2]
    assert z.max() - z.min() == pytest.approx(float(ds.height.values[-1]), rel=1e-12)


def test_a_vtk_reader_reads_the_same_arrays(hp):
    """VTK's own XML reader (not meshio) reads the files ParaView would open."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    d, ds = hp
    last = list(_collection(d / "hp_particles.pvd").values())[-1]
    for part in ("particles", "contacts", "walls"):
        ref = meshio.read(last[part])
        reader = vtkXMLUnstructuredGridReader()
        reader.SetFileName(str(last[part]))
        reader.Update()
        grid = reader.GetOutput()
        assert grid.GetNumberOfPoints() == len(ref.points)
        assert grid.GetNumberOfCells() == sum(len(b.data) for b in ref.cells)
        np.testing.assert_array_equal(vtk_to_numpy(grid.GetPoints().GetData()), ref.points)
        if part == "particles":
            np.testing.assert_array_equal(
                vtk_to_numpy(grid.GetPointData().GetArray("radius")), ref.point_data["radius"]
            )
        if part == "contacts":
            np.testing.assert_array_equal(
                vtk_to_numpy(grid.GetCellData().GetArray("normal_force")),
                ref.cell_data["normal_force"][0],
            )
            assert grid.GetNumberOfCells() == len(ref.cells_dict["line"]) > 0


def test_a_resumed_run_writes_the_same_frames(hp, tmp_path):
    """Stopped after 5 records (checkpoint) and resumed: the frames kept and the frames written
    after
    the restart are those of the uninterrupted run, bit for bit (same thread count)."""
    d, _ = hp
    scene = load_scene(HP_FILE, SMALL)
    pk = DiePacking.from_dataset(xr.load_dataset(d / "packing.nc"))
    ck = tmp_path / "ck.nc"
    old = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        kw = dict(
            scene.kwargs,
            packing=pk,
            material=scene.material,
            contact=scene.contact,
            checkpoint=str(ck),
        )
        hot_pressing(
            **kw,
            checkpoint_every=5,
            stop_after_records=5,
            particle_output=ParticleOutput(tmp_path / "hp", every=2),
        )
        first = _collection(tmp_path / "hp_particles.pvd")
        assert len(first) == 3  # frames 0, 2, 4
        hot_pressing(**kw, particle_output=ParticleOutput(tmp_path / "hp", every=2))
    finally:
        numba.set_num_threads(old)
    ours, ref = _collection(tmp_path / "hp_particles.pvd"), _collection(d / "hp_particles.pvd")
    assert list(ours) == list(ref)
    for t in ref:
        for part in ("particles", "contacts"):
            a, b = meshio.read(ours[t][part]), meshio.read(ref[t][part])
            np.testing.assert_array_equal(a.points, b.points)
            for name in b.point_data:
                np.testing.assert_array_equal(a.point_data[name], b.point_data[name])
            for name in b.cell_data:
                np.testing.assert_array_equal(a.cell_data[name][0], b.cell_data[name][0])


def test_periodic_cell_lines_reach_the_nearest_image(tmp_path):
    """In a periodic cell a contact line runs from centre i to the nearest image of centre j, so its
    length is still r_i + r_j - overlap r_eff; the cell is drawn as its 12 edges."""
    scene = {
        "scene": {"kind": "periodic", "n_particles": 60},
        "packing": {"solid_fraction": 0.62, "radius": 10e-6},
        "protocol": {"strain_rate_zz": -1e3, "strain": 0.01},
        "numerics": {"n_output": 2},
        "output": {"particles": "vtu"},
    }
    ds = run_scene(scene, progress=False, threads=1, particles=tmp_path / "per")
    frames = _collection(tmp_path / "per_particles.pvd")
    assert len(frames) == ds.sizes["time"] + 1
    last = list(frames.values())[-1]
    p, c, w = (meshio.read(last[k]) for k in ("particles", "contacts", "walls"))
    lines = c.cells_dict["line"]
    i, j = c.cell_data["particle_i"][0], c.cell_data["particle_j"][0]
    r = p.point_data["radius"]
    length = np.linalg.norm(c.points[lines[:, 1]] - c.points[lines[:, 0]], axis=1)
    np.testing.assert_allclose(
        length, r[i] + r[j] - c.cell_data["overlap"][0] * r[i] * r[j] / (r[i] + r[j]), rtol=1e-12
    )
    # some contacts cross the cell boundary: their far end lies beyond it, at the image of j
    H = ds.cell.values[-1]
    assert np.any(
        np.linalg.norm(c.points[lines[:, 1]] - p.points[j], axis=1) > 0.5 * np.abs(H).max()
    )
    edges = w.cells_dict["line"]
    assert len(edges) == 12
    np.testing.assert_allclose(
        sorted(np.linalg.norm(w.points[edges[:, 1]] - w.points[edges[:, 0]], axis=1))[-1],
        np.linalg.norm(H, axis=0).max(),
        rtol=1e-12,
    )


def test_two_particle_sintering_frames_carry_the_neck(tmp_path):
    scene = {
        "scene": {"kind": "two_particle_sintering"},
        "protocol": {"duration": 60.0},
        "numerics": {"n_output": 4},
        "output": {"particles": "vtu", "every": 3},
    }
    ds = run_scene(scene, progress=False, threads=1, particles=tmp_path / "tps")
    frames = _collection(tmp_path / "tps_particles.pvd")
    assert len(frames) == 3  # frame 0, record 3, the last record (4)
    c = meshio.read(list(frames.values())[-1]["contacts"])
    assert len(c.cells_dict["line"]) == 1
    assert c.cell_data["neck_radius"][0][0] == pytest.approx(
        float(ds.neck_radius.values[-1]), rel=1e-12
    )
    assert c.cell_data["state"][0][0] == int(ds.contact_state.values[-1])
    p = meshio.read(list(frames.values())[-1]["particles"])
    np.testing.assert_array_equal(
        p.point_data["neck_radius"], [c.cell_data["neck_radius"][0][0]] * 2
    )
    assert not math.isnan(float(p.point_data["neck_radius"][0]))


def test_bad_particle_output_is_refused_before_the_run(tmp_path, capsys):
    def refused(sets, *expected):
        out = tmp_path / "x.nc"
        rc = cli.main(
            [
                "run",
                str(HP_FILE),
                "-o",
                str(out),
                "--no-progress",
                *[f"--set={s}" for s in SETS + sets],
            ]
        )
        err = capsys.readouterr().err
        assert rc == 2 and all(e in err for e in expected), err
        assert not out.exists() and not (tmp_path / "x_particles.pvd").exists()

    refused(["output.every=5"], "output.every", "only used with output.particles")
    refused(["output.particles='vtp'"], "output.particles", "'vtu'")
    refused(
        ["output.particles='vtu'", "output.every=0"], "output.every", "must lie in [1, 100,000]"
    )
    (tmp_path / "x_particles").write_text("in the way")
    refused(["output.particles='vtu'"], "x_particles is a file")
    # from Python: the base name is required with output.particles, refused without it
    with pytest.raises(ValueError, match="base name of the particle files"):
        run_scene(
            {"scene": {"kind": "two_particle"}, "output": {"particles": "vtu"}}, progress=False
        )
    with pytest.raises(ValueError, match="does not ask for particle output"):
        run_scene({"scene": {"kind": "two_particle"}}, progress=False, particles=tmp_path / "y")
