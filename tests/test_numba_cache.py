"""numba's on-disk cache shared by processes that compile at the same time (dem.numba_cache).

The lock itself: processes that save many entries into one cache index at once, with the
read-modify-write of the index widened by a sleep, keep every entry with its own data.

The kernels: two processes start on an empty cache folder and compile the same kernels at once, in
opposite
order of their specializations (with and without friction), as the dask workers of a first run
do; a third process then loads everything from that cache. Without the lock two saves can give
two signatures the same data file, and the third process runs another specialization's machine
code (numba issues 4807, 10128: a segmentation fault). Every process must exit cleanly and get
bit-identical results (same code, same machine, same thread count)."""

import os
import subprocess
import sys
import textwrap
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

WORK = textwrap.dedent("""
    import hashlib, sys
    import numpy as np
    from multisinter import dem
    from multisinter.dem import numba_cache
    from multisinter.dem.material import get_material
    from multisinter.dem.scenes import periodic_packing
    from multisinter.dem.simulation import ContactModel, Simulation
    assert numba_cache.installed()
    order = sys.argv[1].split(",")
    pos, rad, H = periodic_packing(60, seed=1, distribution="uniform", r_min=8e-6, r_max=12e-6,
                                   solid_fraction=0.62, relax_steps=0)
    out = {}
    for name in order:
        friction = {"frictionless": 0.0, "friction": 0.3}[name]
        sim = Simulation(pos, rad, get_material(), ContactModel("hertz", friction=friction), H=H,
                         periodic=[True] * 3)
        sim.set_velocity_gradient(np.diag([-1.0, -1.0, -1.0]))
        sim.run(300)
        out[name] = hashlib.sha256(sim.pos.tobytes() + sim.vel.tobytes()).hexdigest()[:16]
    print(" ".join(f"{k}={out[k]}" for k in sorted(out)))
""")


def _env(cache):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache), NUMBA_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT), env.get("PYTHONPATH", "")])
    return env


def test_concurrent_compilation_leaves_a_usable_cache(tmp_path):
    cache = tmp_path / "numba_cache"
    cmd = [sys.executable, "-c", WORK]
    first = [
        subprocess.Popen(
            cmd + [order],
            env=_env(cache),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for order in ("frictionless,friction", "friction,frictionless")
    ]
    results = []
    for p in first:
        out, err = p.communicate(timeout=900)
        assert p.returncode == 0, err[-3000:]
        results.append(out.strip())
    assert any(cache.rglob("*.nbi")), "nothing was cached: the test does not exercise the cache"
    again = subprocess.run(
        cmd + ["friction,frictionless"],
        env=_env(cache),
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert again.returncode == 0, again.stderr[-3000:]  # -11 (SIGSEGV) with a corrupted cache
    assert results[0] == results[1] == again.stdout.strip()


SAVE = textwrap.dedent("""
    import pickle, sys, time
    from multisinter import dem  # installs the lock (unless told not to)
    from numba.core.caching import IndexDataCacheFile as C
    if sys.argv[3] == "unlocked":
        C.save, C.load = C.save.__wrapped__, C.load.__wrapped__
    load = C._load_index
    def slow_load(self):
        out = load(self)
        time.sleep(0.01)  # widen the window between reading and writing the index
        return out
    C._load_index = slow_load
    f = C(sys.argv[1], "kernel", "stamp")
    for k in range(25):
        f.save(f"{sys.argv[2]}-{k}", pickle.dumps(f"{sys.argv[2]}-{k}"))
""")


def _saves(tmp_path, mode):
    folder = tmp_path / mode
    folder.mkdir()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", SAVE, str(folder), name, mode], env=_env(tmp_path / "nc")
        )
        for name in ("a", "b", "c")
    ]
    assert [p.wait(timeout=300) for p in procs] == [0, 0, 0]
    import pickle

    from numba.core.caching import IndexDataCacheFile

    from multisinter import dem  # noqa: F401 - the reader stamps the index as the writers did (dem.numba_cache)

    f = IndexDataCacheFile(str(folder), "kernel", "stamp")
    got = {}
    for name in ("a", "b", "c"):
        for k in range(25):
            data = f.load(f"{name}-{k}")
            got[f"{name}-{k}"] = None if data is None else pickle.loads(data)
    return got


def test_the_lock_keeps_every_entry_of_concurrent_saves(tmp_path):
    got = _saves(tmp_path, "locked")
    assert all(v == k for k, v in got.items()), {k: v for k, v in got.items() if v != k}


def test_without_the_lock_concurrent_saves_lose_or_mix_entries(tmp_path):
    """The control: the same saves without the lock go wrong (so the test above can fail)."""
    got = _saves(tmp_path, "unlocked")
    assert sum(v != k for k, v in got.items()) > 0


STALE = textwrap.dedent("""
    import sys
    sys.path.insert(0, sys.argv[1])
    from multisinter.dem.probe_kernel import probe
    print(probe())
""")


def test_a_change_in_another_module_of_dem_recompiles_the_kernels(tmp_path):
    """numba keys a cache entry on the function's own file only: a kernel that reads a constant
    (or inlines a law) from another module kept its old machine code when only that module
    changed. With the package digest in the stamp, the new value is compiled in."""
    import shutil

    pkg = tmp_path / "src" / "dem"
    shutil.copytree(ROOT / "dem", pkg, ignore=shutil.ignore_patterns("__pycache__"))
    # a source tree of its own: the namespace package finds dem/ beside it (multisinter/__init__.py)
    shutil.copytree(
        ROOT / "multisinter",
        tmp_path / "src" / "multisinter",
        ignore=shutil.ignore_patterns("__pycache__"),
    )
    shutil.copy(ROOT / "pyproject.toml", tmp_path / "src" / "pyproject.toml")
    (pkg / "probe_law.py").write_text("FACTOR = 1.0\n")
    (pkg / "probe_kernel.py").write_text(
        "from numba import njit\nfrom .probe_law import FACTOR\n\n\n"
        "@njit(cache=True)\ndef probe():\n    return 3.0 * FACTOR\n"
    )
    env = dict(_env(tmp_path / "cache"), PYTHONPATH="")

    def run():
        return subprocess.run(
            [sys.executable, "-c", STALE, str(tmp_path / "src")],
            env=env,
            capture_output=True,
            text=True,
            timeout=300,
        )

    first = run()
    assert first.returncode == 0, first.stderr[-2000:]
    assert float(first.stdout) == 3.0 and any((tmp_path / "cache").rglob("*.nbi"))
    (pkg / "probe_law.py").write_text("FACTOR = 2.0\n")  # same size, the kernel's file untouched
    second = run()
    assert second.returncode == 0, second.stderr[-2000:]
    assert float(second.stdout) == 6.0


COMPILE = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, sys.argv[1])
    from multisinter import dem  # installs the locks (unless told not to)
    from numba.core import compiler, dispatcher
    if sys.argv[2] == "unlocked":
        dispatcher.Dispatcher.compile = dispatcher.Dispatcher.compile.__wrapped__
    compile_extra = compiler.compile_extra
    def slow(*args, **kwargs):
        time.sleep(3.0)  # a compilation that takes long enough for the other process to ask for it
        return compile_extra(*args, **kwargs)
    compiler.compile_extra = slow
    from probe_double import double
    assert double(1.5) == 3.0
    print(sum(double.stats.cache_misses.values()))
""")


def _compilers(tmp_path, mode):
    src = tmp_path / mode
    src.mkdir()
    (src / "probe_double.py").write_text(
        "from numba import njit\n\n\n@njit(cache=True)\ndef double(x):\n    return 2.0 * x\n"
    )
    env = _env(tmp_path / f"cache_{mode}")
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", COMPILE, str(src), mode],
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(2)
    ]
    misses = []
    for p in procs:
        out, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-3000:]
        misses.append(int(out.strip()))
    return misses


def test_of_two_processes_asking_for_one_specialization_at_once_one_compiles(tmp_path):
    """Both start on an empty cache and ask for ``double(float64)`` while the other compiles it
    (each compilation takes 3 s here): the second waits for the first's lock and loads its machine
    code from the cache (a cache hit, no compilation)."""
    assert sorted(_compilers(tmp_path, "locked")) == [0, 1]


def test_without_the_compile_lock_both_processes_compile(tmp_path):
    """The control: without the lock both compile (so the test above can fail)."""
    assert _compilers(tmp_path, "unlocked") == [1, 1]
