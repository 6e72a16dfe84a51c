"""What a start of the command line costs: ``import biteask.cli`` leaves the heavy libraries out.

Every ``biteask`` command imports ``biteask.cli``, which registers every
command. scipy.stats (with scipy.optimize, which it pulls in) took about 1 s
of CPU of the 2 s of that import, though only the simulator's fit, its
checks, the operating points' LTT bound and two rules' fits use them; the
web app (fastapi), the OpenAI SDK and matplotlib belong to the commands that
use them. ``benchmarks/bench_cli_start.py`` measures the start itself.
"""

from __future__ import annotations

import subprocess
import sys

import pytest

#: Libraries that no command's registration needs (each is imported where it is used).
HEAVY = ("scipy.stats", "scipy.optimize", "fastapi", "openai", "matplotlib", "ray")


def _loaded_after(statement: str) -> list[str]:
    code = f"import sys; {statement}; print(' '.join(m for m in {HEAVY!r} if m in sys.modules))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return done.stdout.split()


def test_importing_the_command_line_loads_no_heavy_library() -> None:
    assert _loaded_after("import biteask.cli") == []


def test_the_heavy_libraries_are_what_the_check_looks_for() -> None:
    # The check above can fail: a statement that uses scipy.stats shows it.
    loaded = _loaded_after("import biteask.cli; from scipy import stats")
    assert loaded == ["scipy.stats", "scipy.optimize"]


@pytest.mark.parametrize(
    ("statement", "loaded"),
    [
        # The fit's and the LTT bound's own functions still find scipy.stats when called.
        ("from biteask.operating.ltt import hb_p_value; hb_p_value(0.05, 50, 0.1)", "scipy.stats"),
        (
            "import numpy as np; from biteask.rules.expected_cost import fit_model; "
            "fit_model(np.array([0.9, 0.6]), np.array([False, True]), 2.0)",
            "scipy.optimize",
        ),
    ],
)
def test_a_function_that_needs_scipy_imports_it_when_called(statement: str, loaded: str) -> None:
    assert loaded in _loaded_after(statement)
