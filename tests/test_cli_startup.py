"""The command line starts light: importing it (what ``multisinter --help`` does) imports neither
dask, matplotlib nor scikit-fem; each is imported by the commands that use it."""

from __future__ import annotations

import subprocess
import sys

HEAVY = ("dask", "distributed", "matplotlib", "skfem")


def test_the_command_line_imports_no_heavy_library_at_start():
    code = (
        "import sys, multisinter.workflows.cli\n"
        f"print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "", f"imported at start: {r.stdout.strip()}"
