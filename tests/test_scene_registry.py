"""The scene registry: parameters declared once (dataclass), the scene-file schema and the public
functions derived from them."""

from __future__ import annotations

import dataclasses
import inspect
import tomllib

import pytest

import multisinter.dem.scenes as S
from multisinter.dem.scenes import SCENES, Scene, param
from multisinter.dem.scenes._params import check, defaults, specs
from multisinter.workflows import schema
from multisinter.workflows.errors import SceneError
from multisinter.workflows.scenefile import load_scene
from multisinter.workflows.schema import SCHEMA, build_schema, example_file

PUBLIC = {  # public function -> the parameter classes its keyword defaults come from
    S.two_particle: (S.TwoParticleParams,),
    S.two_particle_sintering: (S.TwoParticleSinteringParams,),
    S.die: (S.DieParams,),
    S.hot_pressing: (S.HotPressingParams,),
    S.generate_die_packing: (S.DiePackingParams,),
    S.periodic: (S.PeriodicParams, S.PeriodicPackingParams),
    S.periodic_packing: (S.PeriodicPackingParams,),
}


@pytest.mark.parametrize("fn", list(PUBLIC), ids=lambda f: f.__name__)
def test_public_defaults_are_the_dataclass_defaults(fn):
    sig = inspect.signature(fn).parameters
    dflt = {}
    for cls in PUBLIC[fn]:
        dflt = {**defaults(cls), **dflt}
    shared = [k for k in sig if k in dflt]
    assert shared
    for k in shared:
        assert sig[k].default == dflt[k], (fn.__name__, k)


def test_every_parameter_has_doc_units_and_a_valid_default():
    for kind, sc in SCENES.items():
        for cls in (sc.params, sc.packing):
            if cls is None:
                continue
            cls()  # the defaults pass the checks
            for name, m in specs(cls).items():
                assert m["doc"], f"{cls.__name__}.{name}"
                if m["type"] in ("float", "int", "float_list", "matrix3") and m["section"]:
                    assert m["units"], f"{cls.__name__}.{name} has no unit"


def test_parameters_are_frozen_and_checked():
    p = S.TwoParticleParams()
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.radius = 1.0
    with pytest.raises(ValueError, match=r"protocol.max_strain must lie in \(0, 0.2\), got 0.3"):
        S.TwoParticleParams(max_strain=0.3)
    with pytest.raises(ValueError, match=r"numerics.n_output must lie in \[1, 100,000\], got 0"):
        S.HotPressingParams(n_output=0)
    with pytest.raises(
        ValueError, match="protocol.mode must be one of displacement, force, collision"
    ):
        S.TwoParticleParams(mode="push")
    with pytest.raises(ValueError, match="numerics.chunk_steps must be a whole number"):
        S.TwoParticleSinteringParams(chunk_steps=2.5)
    with pytest.raises(ValueError, match="contact.mass_conservation"):
        S.HotPressingParams(mass_conservation="some")
    with pytest.raises(ValueError, match="scene.die_diameter must be > 0"):
        S.generate_die_packing(10, -1e-6)


def test_schema_keys_are_the_registered_parameters():
    for kind in SCENES:
        for sec, name, cls in schema.scene_parameters(kind):
            key = SCHEMA[sec][name]
            assert kind in key.kinds
            m = specs(cls)[name]
            assert (key.type, key.lo, key.hi, key.choices) == (
                m["type"],
                m["lo"],
                m["hi"],
                m["choices"],
            )
    assert SCHEMA["scene"]["kind"].choices == tuple(SCENES)
    assert schema.TABLE_DEFAULT == {k for k, sc in SCENES.items() if sc.table_default}


def test_example_files_load():
    for kind in SCENES:
        text = example_file(kind)
        cfg = tomllib.loads(text)
        assert cfg["scene"]["kind"] == kind
        if kind == "periodic":  # no strain rate by default
            with pytest.raises(SceneError, match="protocol.strain_rate: is zero"):
                load_scene(cfg)
            cfg["protocol"] = {"strain_rate_zz": -1e3}
        assert load_scene(cfg).kind == kind


@dataclasses.dataclass(frozen=True)
class _Spin:
    """A throwaway scene."""

    omega: float = param(1.0, "angular speed", units="1/s", section="protocol", lo=0.0)
    pressure: float = param(
        1.0, "a pressure of another range", units="Pa", section="protocol", lo=0.0, hi=2.0
    )

    def __post_init__(self):
        check(self)


def test_a_registered_scene_gets_its_keys_and_runs_through_the_registry(monkeypatch):
    def run(params, material=None, contact=None, *, progress=False):
        return {"omega": params.omega, "progress": progress}

    monkeypatch.setitem(SCENES, "spin", Scene(_Spin, run))
    with pytest.raises(
        TypeError,
        match=r"protocol.pressure: _Spin declares it as float that must lie in "
        r"\(0, 2\), the die scene as",
    ):
        build_schema()
    monkeypatch.setitem(
        SCENES,
        "spin",
        Scene(
            dataclasses.make_dataclass(
                "_Spin2",
                [
                    (
                        "omega",
                        float,
                        param(1.0, "angular speed", units="1/s", section="protocol", lo=0.0),
                    )
                ],
                frozen=True,
            ),
            run,
        ),
    )
    schema = build_schema()
    assert (
        schema["protocol"]["omega"].kinds == {"spin"} and "spin" in schema["scene"]["kind"].choices
    )
    assert SCENES["spin"].call(omega=2.0, progress=True) == {"omega": 2.0, "progress": True}
    assert SCENES["spin"].entry_point.endswith(".run")
