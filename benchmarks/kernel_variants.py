"""The two variants of the step kernel on one thread, in one process: plain loops against numba's
parallel loops.

``dem.kernels.advance`` compiles a plain-loop variant (``parallel=None``, what
``Simulation.run`` takes when numba runs on one thread) and a block-parallel one
(``parallel=PARALLEL``); both give the same bits. This script times both on the same scene in the
same process, interleaved (so that the drift of a shared host's speed cancels), the parallel variant
run on one numba thread (``Simulation.run``'s thread choice is replaced by the variant's)::

    python benchmarks/kernel_variants.py [--kinds friction sintering] [--repeats 6] [--steps 400]

Scene: the 2048-sphere jammed FCC crystal of ``benchmarks/advance_throughput.py``. Prints steps per
CPU second of each variant (median of the repeats) and their ratio.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


class _Variant:
    """Stands in for ``dem.simulation.THREADS``: ``Simulation.run`` takes the plain loops when it
    chooses one thread and the parallel ones otherwise; here the choice is ``n`` and every call runs
    on numba's one thread."""

    n = 1

    @classmethod
    def choose(cls, requested):
        return cls.n

    @staticmethod
    def call_on(n, fn, *args):
        return fn(*args)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--kinds", nargs="+", default=["friction", "sintering"])
    ap.add_argument("--repeats", type=int, default=6)
    ap.add_argument("--steps", type=int, default=400)
    a = ap.parse_args(argv)
    import numba
    from advance_throughput import fcc_scene

    import multisinter.dem.simulation as S

    numba.set_num_threads(1)
    S.THREADS = _Variant  # the variant follows _Variant.n; numba itself runs one thread
    variants = {"plain loops": 1, "parallel, one thread": 2}
    for kind in a.kinds:
        sim = fcc_scene(kind)
        for n in variants.values():  # compile (or load) both
            _Variant.n = n
            sim.run(200)
        res = {v: [] for v in variants}
        for rep in range(a.repeats):
            for v in list(variants) if rep % 2 == 0 else list(variants)[::-1]:
                _Variant.n = variants[v]
                c0 = time.process_time()
                sim.run(a.steps)
                res[v].append(a.steps / (time.process_time() - c0))
        med = {v: statistics.median(x) for v, x in res.items()}
        for v, x in res.items():
            print(
                f"{kind:9s} {v:22s} {med[v]:8.1f} steps per CPU s  "
                f"({', '.join(f'{y:.0f}' for y in x)})"
            )
        print(f"{kind:9s} plain / parallel {med['plain loops'] / med['parallel, one thread']:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
