"""`biteask study` runs the simulator or a replay; any other backend is refused in one line.

Only the simulator can be seeded afresh per run and only a recording can be
resampled: a backend of one's own, or a real model, is recorded first
(`biteask record`) and the replay studied.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from biteask.backends.registry import backend_names
from biteask.cli import app

ROOT = Path(__file__).parents[1]
TRUTH = ROOT / "examples" / "truth_backend.py"


@pytest.mark.parametrize("backend", [f"{TRUTH}:build", "openai:gpt-4o"])
def test_study_refuses_a_backend_it_cannot_seed_in_one_line(tmp_path: Path, backend: str) -> None:
    out = tmp_path / "study"
    done = CliRunner().invoke(
        app, ["study", "--backend", backend, "--seeds", "2", "--out", str(out)]
    )
    assert done.exit_code == 2, done.output
    lines = [line for line in done.output.splitlines() if line.strip()]
    assert len(lines) == 1, done.output
    (line,) = lines
    assert line.startswith("error: --backend:")
    assert backend in line
    assert "biteask record" in line and "--backend replay:" in line
    assert "AssertionError" not in done.output and not out.exists()


def test_study_help_lists_only_the_backends_a_study_runs() -> None:
    done = CliRunner().invoke(app, ["study", "--help"], env={"COLUMNS": "300"})
    assert done.exit_code == 0
    text = " ".join(done.output.replace("│", " ").split())
    backend_help = text[text.index("--backend") : text.index("--out")]
    assert "'simulated'" in backend_help and "'replay:PATH'" in backend_help
    assert "openai" not in backend_help and "FILE.py" not in backend_help
    others = [name for name in backend_names() if name not in ("simulated", "replay")]
    assert others and not any(f"'{name}'" in backend_help for name in others)
