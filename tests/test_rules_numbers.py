"""README's "Rules beyond the paper" numbers; this keeps them equal to what the code computes today.

The block takes the whole study of ``scripts/rules_numbers.py`` (200 seeds,
the α sweep and a study with memory): about a minute and a half here.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def _script() -> ModuleType:
    path = ROOT / "scripts" / "rules_numbers.py"
    spec = importlib.util.spec_from_file_location("rules_numbers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["rules_numbers"] = module
    spec.loader.exec_module(module)
    return module


def test_readme_rules_numbers_are_current() -> None:
    script = _script()
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    # On failure: python scripts/rules_numbers.py --write --plot docs/rules-pareto.png
    assert text == script.replace_block(text, script.block())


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
