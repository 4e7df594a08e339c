"""The packing library (homogenization/library.py): the shipped packings are current, belong to
their seed, are jammed and at rest by the generator's own criteria, and the main job uses them."""

import json
import logging
from pathlib import Path

import numpy as np
import pytest

from multisinter.dem import versions
from multisinter.dem.material import get_material
from multisinter.dem.packing import sample_radii
from multisinter.homogenization import library
from multisinter.homogenization.rve import (
    RVE,
    SETTLE_FORCE_RATIO,
    Control,
    cached_packing,
    packing_source,
)
from multisinter.workflows.pipeline import _packing_of, rve_cases
from multisinter.workflows.workflow import load_workflow

SCENES = Path(__file__).resolve().parents[1] / "workflows" / "scenes"

# generate_rve's default powder (SPEC 5) and settling tolerance (RVE.equilibrate's rtol)
POWDER = {"mean_diameter": 15e-6, "std_diameter": 4e-6, "min_diameter": 5e-6, "max_diameter": 30e-6}
STRESS_RTOL = 0.02


@pytest.mark.parametrize("entry", library.SHIPPED)
def test_a_shipped_packing_is_current_and_belongs_to_its_seed(entry):
    n, seed, p, elastic, mjson = entry
    got = library.lookup(*entry)
    assert got is not None, (
        f"the packing library has no packing of {entry} at model revision "
        f"{versions.MODEL_REVISION}: run python -m multisinter.homogenization.library"
    )
    pos, rad, H = got
    assert pos.shape == (n, 3) and rad.shape == (n,) and H.shape == (3, 3)
    # the radii are the seed's draw (numpy's Generator is the same on every machine; the loose
    # insertion may reorder them), so the file is the packing of that seed
    drawn = sample_radii(n, np.random.default_rng(seed), "normal", **POWDER)
    np.testing.assert_array_equal(np.sort(rad), np.sort(drawn))
    # every particle inside the cell (fractional coordinates in [0, 1))
    frac = np.linalg.solve(H, pos.T).T
    assert frac.min() >= 0.0 and frac.max() < 1.0


@pytest.mark.parametrize("entry", library.SHIPPED)
def test_a_shipped_packing_is_jammed_at_its_pressure_and_at_rest(entry):
    n, seed, p, elastic, mjson = entry
    rve = RVE(
        *library.lookup(*entry), get_material(**json.loads(mjson))
    )  # one step: the contact forces
    sim = rve.sim
    # what generate_rve settled it to: every normal stress within 2 % of -p
    np.testing.assert_allclose(np.diag(sim.love_weber(sim.cell_volume())), -p, rtol=STRESS_RTOL)
    # and at rest: the file keeps positions, not the tangential spring history, so the normal forces
    # alone are a little out of balance; the generator's own settling run finds it at rest at once
    # (calm_chunks calm chunks in a row: the least it can take), where a loose packing takes
    # thousands of steps
    step0 = sim.step
    rve.equilibrate(Control.hydrostatic(p), calm_chunks=5)
    assert sim.step - step0 <= 2 * 5 * rve.chunk_steps
    assert sim.unbalanced_force_ratio() < SETTLE_FORCE_RATIO
    # test_jammed_packing's bounds (seeds 3-11: density 0.638-0.646, z 4.99-5.28)
    assert 0.62 < rve.relative_density < 0.67
    assert sim.coordination_number() > 4.0


def test_the_main_job_starts_from_the_library():
    for name in ("multiscale_nial_30MPa.toml", "multiscale_nial_5MPa.toml"):
        cases = rve_cases(load_workflow(SCENES / name))
        sources = {packing_source(*_packing_of(c)) for c in cases}
        assert sources and all(s.startswith("library:") for s in sources), (name, sources)


def test_a_file_of_another_revision_is_not_used(tmp_path, monkeypatch, caplog):
    entry = library.SHIPPED[0]
    path = tmp_path / library.packing_name(*entry)
    pos, rad, H = library.lookup(*entry)
    library.write_packing(path, pos, rad, H, library.packing_inputs(*entry))
    assert library.lookup(*entry, directory=tmp_path) is not None
    monkeypatch.setattr(versions, "MODEL_REVISION", versions.MODEL_REVISION + 1)
    with caplog.at_level(logging.WARNING, logger="multisinter.library"):
        assert library.lookup(*entry, directory=tmp_path) is None
    assert "regenerate the library" in caplog.text
    assert library.lookup(*entry, directory=tmp_path, quiet=True) is None


def test_a_file_that_holds_other_inputs_is_refused(tmp_path):
    entry = library.SHIPPED[0]
    pos, rad, H = library.lookup(*entry)
    other = (entry[0], entry[1] + 7) + entry[2:]
    library.write_packing(
        tmp_path / library.packing_name(*entry), pos, rad, H, library.packing_inputs(*other)
    )
    with pytest.raises(ValueError, match="holds the packing of"):
        library.lookup(*entry, directory=tmp_path)


def test_bad_source():
    with pytest.raises(ValueError, match="packing source"):
        cached_packing(300, 0, 0.1e6, "hertz", "{}", "shipped")


def test_the_workflow_option_asks_for_generation():
    from multisinter.workflows.errors import SceneError

    wf = load_workflow(
        SCENES / "multiscale_nial_30MPa.toml", {"homogenization": {"packing": "generate"}}
    )
    cases = rve_cases(wf)
    assert {c["packing"] for c in cases} == {"generate"}
    assert {packing_source(*_packing_of(c)) for c in cases} == {"generated"}
    with pytest.raises(SceneError, match="packing"):
        load_workflow(
            SCENES / "multiscale_nial_30MPa.toml", {"homogenization": {"packing": "shipped"}}
        )
