"""The numbers of docs/results.md's "Rules beyond the paper", kept equal to what the code computes.

What it checks, and what not: the block in docs/results.md is the one rendered from
``scripts/rules_numbers.json`` (the 200-seed studies' numbers: every rule, the
α sweep, memory, kept by ``python scripts/rules_numbers.py --write``); the same
block over seeds 0–1, recomputed now in a fresh process (seconds, where the
whole study takes minutes), is the one kept there; and no file the numbers
come from (the script, every ``biteask`` module the computation imports,
``biteask/data``) changed since. It does not rerun the 200 seeds: a change to
the code fails here through its file's hash even when only later seeds would
move; the cure is one command, ``python scripts/rules_numbers.py --write``.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out
ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results.md"
REGENERATE = "python scripts/rules_numbers.py --write --plot docs/rules-pareto.png"


def _script() -> ModuleType:
    path = ROOT / "scripts" / "rules_numbers.py"
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))  # the script imports numbers_store beside it
    spec = importlib.util.spec_from_file_location("rules_numbers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["rules_numbers"] = module
    spec.loader.exec_module(module)
    return module


def test_the_rules_block_is_the_one_rendered_from_the_committed_numbers() -> None:
    script = _script()
    assert script.DOC == RESULTS
    text = RESULTS.read_text(encoding="utf-8")
    assert text == script.replace_block(text, script.committed_block()), REGENERATE


def test_the_committed_numbers_match_the_code_on_two_seeds() -> None:
    script = _script()
    from numbers_store import changed_code, read_store, run_probe

    stored = read_store(script.SCRIPT)
    now = run_probe(script.SCRIPT)
    changed = changed_code(stored["code"], now["code"])
    assert not changed, f"changed since the numbers were written: {changed}; run {REGENERATE}"
    assert now["probe"] == stored["probe"], f"seeds 0-1 give other numbers now; run {REGENERATE}"


def test_only_the_rules_block_is_replaced() -> None:
    script = _script()
    text = f"before\n{script.BEGIN}\nold\n{script.END}\nafter\n"
    assert script.replace_block(text, "NEW") == "before\nNEW\nafter\n"


def test_questions_at_the_target_interpolate_between_points() -> None:
    # Points (questions, SR): (2, 0.3), (6, 0.5), (10, 0.9). Target 0.4 lies
    # halfway from (2, 0.3) to (6, 0.5): 4 questions; 0.5 is reached at 6;
    # 0.95 never; 0.2 already at the first point, 2.
    script = _script()

    def point(q: float, sr: float) -> object:
        return script.Point("conformal", None, {"mean": sr}, {"mean": q})

    curve = [point(10, 0.9), point(2, 0.3), point(6, 0.5)]
    assert script.questions_at(curve, 0.4) == 4.0
    assert script.questions_at(curve, 0.5) == 6.0
    assert script.questions_at(curve, 0.95) is None
    assert script.questions_at(curve, 0.2) == 2.0


def test_random_reaches_the_target_over_its_curve_and_the_joint_rows_say_what_they_are() -> None:
    script = _script()

    def summary(mean: float) -> dict[str, float]:
        return {"mean": mean, "mean_ci_low": mean - 0.01, "mean_ci_high": mean + 0.01}

    # Random over p: (0 questions, SR 0.5), (4, 0.7), (8, 1.0); the target SR 0.6 is
    # halfway to the second point: 2 questions, 0.5 × the best paper rule's 4.
    frontier = [
        {"knob": p, "questions": summary(q), "sr": summary(sr)}
        for p, q, sr in ((0.0, 0.0, 0.5), (0.5, 4.0, 0.7), (1.0, 8.0, 1.0))
    ]
    versus = {
        "sr_difference": {"mean": 0.4, "mean_ci_low": 0.3, "mean_ci_high": 0.5},
        "verdict": "beats random",
    }
    main = {
        "frontier": {"m1": {"random": frontier}},
        "versus_random": {"m1": {"oracle": versus}},
        "modules": {
            "m1": {
                "random": {"test": {"SR": summary(0.5), "questions": summary(0.0)}},
                "oracle": {"test": {"SR": summary(1.0), "questions": summary(3.0)}},
            }
        },
    }
    random_row, oracle_row = script.reference_rows({"main": main}, "m1", 0.6, 4.0)
    assert random_row[0] == "RANDOM" and random_row[3:6] == ["2.00", "0.50", "-"]
    assert oracle_row[0] == "ORACLE" and oracle_row[3:5] == ["3.00", "0.75"]
    assert oracle_row[5] == "+0.400 (+0.300–+0.500): beats random"
    assert "joint" in script.row_title("conformal_joint", "m1")
    assert script.row_title("conformal_joint", "end_to_end") == "CONFORMAL JOINT"
    assert script.row_title("conformal", "m1") == "CONFORMAL"
