"""README.md publishes numbers; this keeps them equal to what the code computes today."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

ROOT = Path(__file__).resolve().parent.parent


def _script() -> ModuleType:
    path = ROOT / "scripts" / "readme_numbers.py"
    spec = importlib.util.spec_from_file_location("readme_numbers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["readme_numbers"] = module
    spec.loader.exec_module(module)
    return module


def test_readme_numbers_are_current() -> None:
    script = _script()
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    expected = script.replace_block(text, script.block())
    # On failure: python scripts/readme_numbers.py --write
    assert text == expected


def test_the_block_is_replaced_between_its_markers_only() -> None:
    script = _script()
    text = f"before\n{script.BEGIN}\nold\n{script.END}\nafter\n"
    assert script.replace_block(text, "NEW") == "before\nNEW\nafter\n"


def _python_blocks() -> list[str]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    api = text[text.index("## Python API") : text.index("## Choices where the paper is silent")]
    return [part.split("```", 1)[0] for part in api.split("```python\n")[1:]]


def test_readme_python_examples_print_what_their_comments_say() -> None:
    import ast

    namespace: dict[str, object] = {}
    checked = 0
    for block in _python_blocks():
        for line in block.splitlines():
            code, _, comment = line.partition("  # ")
            if not code.strip() or "..." in code:
                continue  # an elided example (its arguments are left to the reader)
            try:
                expected = ast.literal_eval(comment.split(":")[0].strip())
            except (ValueError, SyntaxError):
                expected = None
            try:
                compiled = compile(code.strip(), "README.md", "eval")
            except SyntaxError:
                exec(compile(code.strip(), "README.md", "exec"), namespace)
                continue
            value = eval(compiled, namespace)
            if expected is not None:
                assert value == expected, f"README: {line.strip()}"
                checked += 1
    assert checked >= 8  # the examples whose comments give their value
