"""Workflow files: validation with clear errors, Celsius keys, data-only tasks, output paths that
cannot leave the output folder."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from multisinter.workflows.errors import SceneError
from multisinter.workflows.workflow import inside, load_workflow

SCENES = Path(__file__).resolve().parents[1] / "workflows" / "scenes"
MS = {"workflow": {"kind": "multiscale"}}


def _fails(cfg, key, *texts):
    with pytest.raises(SceneError) as e:
        load_workflow(cfg)
    assert e.value.key == key, str(e.value)
    for t in texts:
        assert t in str(e.value), str(e.value)
    return e.value


def test_shipped_workflows_validate():
    wf = load_workflow(SCENES / "multiscale_nial_30MPa.toml")
    assert wf.kind == "multiscale" and wf.material_kind == "table"
    assert load_workflow(SCENES / "multiscale_nial_30MPa_olevsky.toml").material_kind == "olevsky"
    s = wf.schedule()
    assert s.stages[2].T_start == pytest.approx(1673.15, abs=1e-12)  # T_sinter_C = 1400
    assert s.stages[0].p_end == 30e6 and s.stages[2].duration == 1800.0
    assert wf.fem_config()["wall_friction"] == 0.3 and "vtu" not in wf.fem_config()
    assert load_workflow(SCENES / "multiscale_nial_5MPa.toml").schedule().stages[0].p_end == 5e6
    sw = load_workflow(SCENES / "sweep_two_particle_sintering.toml")
    params = sw.sweep_params()
    assert len(params) == 6 and {p["duration"] for p in params} == {600.0}
    assert sorted({(p["temperature"], p["radius"]) for p in params})[0] == (1473.15, 5e-6)


def test_unknown_keys_and_sections_name_the_closest():
    _fails(
        {**MS, "protocol": {"presure": 5e6}}, "protocol.presure", "did you mean protocol.pressure?"
    )
    _fails({**MS, "protocl": {}}, "protocl", "did you mean [protocol]?")
    _fails(
        {**MS, "fem": {"wall_frction": 0.1}}, "fem.wall_frction", "did you mean fem.wall_friction?"
    )
    _fails(
        {**MS, "cluster": {"n_worker": 2}}, "cluster.n_worker", "did you mean cluster.n_workers?"
    )
    _fails({"workflow": {"kind": "multiscal"}}, "workflow.kind", "did you mean 'multiscale'?")
    _fails({"protocol": {}}, "workflow.kind", "missing")
    _fails(
        {**MS, "sweep": {"task": "two_particle_sintering"}},
        "sweep",
        "not used by a multiscale workflow",
    )


def test_values_are_checked_with_the_key_and_value():
    _fails({**MS, "protocol": {"pressure": "30e6"}}, "protocol.pressure", "without quotes")
    _fails({**MS, "protocol": {"pressure": -1.0}}, "protocol.pressure", "-1.0")
    # 1700 degC is above the NiAl melting point (1911 K = 1637.85 degC)
    _fails({**MS, "protocol": {"T_sinter_C": 1700}}, "protocol.T_sinter", "T_m = 1911 K")
    _fails(
        {**MS, "protocol": {"T_sinter_C": 1400, "T_sinter": 1673.15}},
        "protocol.T_sinter_C",
        "not both",
    )
    _fails({**MS, "fem": {"wall_friction": -0.1}}, "fem.wall_friction", "must be >= 0")
    _fails(
        {**MS, "homogenization": {"material": "olevsky", "n_particles": 300}},
        "homogenization.n_particles",
        "only with homogenization.material = 'table'",
    )
    _fails(
        {**MS, "cluster": {"n_workers": 2, "scheduler": "tcp://127.0.0.1:8786"}},
        "cluster.n_workers",
        "cannot be combined",
    )


def test_sweep_tasks_are_registry_names_and_parameters_are_checked():
    base = {"workflow": {"kind": "sweep"}}
    # a workflow file is data: it cannot name a module or function to import
    _fails({**base, "sweep": {"task": "os:system"}}, "sweep.task", "must be one of")
    _fails(
        {**base, "sweep": {"task": "two_particle_sintring"}},
        "sweep.task",
        "did you mean 'two_particle_sintering'?",
    )
    _fails(
        {**base, "sweep": {"task": "two_particle_sintering", "fixed": {"durration": 1.0}}},
        "sweep.fixed.durration",
        "did you mean sweep.fixed.duration?",
    )
    _fails(
        {**base, "sweep": {"task": "two_particle_sintering", "grid": {"temperature": 1500.0}}},
        "sweep.grid.temperature",
        "non-empty list",
    )
    wf = load_workflow(
        {
            **base,
            "sweep": {
                "task": "two_particle_sintering",
                "fixed": {"duration": 1.0},
                "grid": {"temperature": [1500.0, 1600.0], "load": [0.0, 1e-4, 2e-4]},
            },
        }
    )
    assert len(wf.sweep_params()) == 6


def test_table_material_needs_the_identification_layer():
    try:
        import multisinter.homogenization.identify  # noqa: F401
        import multisinter.homogenization.table  # noqa: F401
    except ImportError:
        _fails({**MS, "homogenization": {"material": "table"}}, "homogenization.material", "lacks")
    else:  # present: an Olevsky parameter is refused with the table
        _fails(
            {**MS, "homogenization": {"material": "table", "eta0_ref": 1e10}},
            "homogenization.eta0_ref",
            "not used with homogenization.material = 'table'",
        )


@pytest.mark.parametrize("rel", ["../x", "a/../../x", "/tmp/x", "~/x", "..", "."])
def test_output_paths_cannot_leave_the_output_folder(tmp_path, rel):
    _fails({**MS, "output": {"report": rel}}, "output.report")
    with pytest.raises(SceneError):
        inside(tmp_path, rel, "output.report")


def test_output_paths_through_a_link_are_refused(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    os.symlink(tmp_path, out / "link")  # a link inside the folder pointing outside it
    wf = load_workflow({**MS, "output": {"report": "link/report", "table": "sub/../t.nc"}})
    with pytest.raises(SceneError, match="through a link"):
        wf.output_paths(out)
    wf = load_workflow({**MS, "output": {"table": "sub/../t.nc"}})
    p = wf.output_paths(out)
    assert p["table"] == (out / "t.nc").resolve() and p["report"] == (out / "report").resolve()
