"""docs/results.md publishes numbers; this keeps them equal to what the code computes.

What it checks, and what not: the paper's rules' block in docs/results.md
(which the README's short table quotes) is the one rendered from
``scripts/readme_numbers.json`` (the 200-seed studies' numbers, kept by
``python scripts/readme_numbers.py --write``); the same block over seeds 0–2,
recomputed now in a fresh process, is the one kept in that file; and no file the
numbers come from (the script, every ``biteask`` module the computation
imports, ``biteask/data``) changed since. It does not rerun the 200 seeds: a
change to the code fails here through its file's hash even when only later
seeds would move, and the cure for either failure is one command,
``python scripts/readme_numbers.py --write``. It also runs the Python examples of
docs/python-api.md and docs/extending.md. (The file's name is from when the
block lived in README.md.)
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

pytestmark = pytest.mark.slow  # the slow tier: pytest -m 'not slow' leaves it out

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "docs" / "results.md"
REGENERATE = "python scripts/readme_numbers.py --write"


def _script() -> ModuleType:
    path = ROOT / "scripts" / "readme_numbers.py"
    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))  # the script imports numbers_store beside it
    spec = importlib.util.spec_from_file_location("readme_numbers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["readme_numbers"] = module
    spec.loader.exec_module(module)
    return module


def test_the_results_block_is_the_one_rendered_from_the_committed_numbers() -> None:
    script = _script()
    assert script.DOC == RESULTS
    text = RESULTS.read_text(encoding="utf-8")
    # On failure: python scripts/readme_numbers.py --write
    assert text == script.replace_block(text, script.committed_block()), REGENERATE


def test_the_committed_numbers_match_the_code_on_three_seeds() -> None:
    script = _script()
    from numbers_store import changed_code, read_store, run_probe

    stored = read_store(script.SCRIPT)
    now = run_probe(script.SCRIPT)
    changed = changed_code(stored["code"], now["code"])
    assert not changed, f"changed since the numbers were written: {changed}; run {REGENERATE}"
    assert now["probe"] == stored["probe"], f"seeds 0-2 give other numbers now; run {REGENERATE}"


def test_the_block_is_replaced_between_its_markers_only() -> None:
    script = _script()
    text = f"before\n{script.BEGIN}\nold\n{script.END}\nafter\n"
    assert script.replace_block(text, "NEW") == "before\nNEW\nafter\n"


def _python_blocks(page: str) -> list[str]:
    text = (ROOT / "docs" / page).read_text(encoding="utf-8")
    return [part.split("```", 1)[0] for part in text.split("```python\n")[1:]]


@pytest.mark.parametrize(("page", "values"), [("python-api.md", 8), ("extending.md", 2)])
def test_the_python_examples_print_what_their_comments_say(page: str, values: int) -> None:
    # Each page runs in a namespace of its own, its blocks in order (as a reader would).
    import ast

    namespace: dict[str, object] = {}
    checked = 0
    for block in _python_blocks(page):
        for line in block.splitlines():
            code, _, comment = line.partition("  # ")
            if not code.strip() or "..." in code:
                continue  # an elided example (its arguments are left to the reader)
            try:
                expected = ast.literal_eval(comment.split(":")[0].strip())
            except (ValueError, SyntaxError):
                expected = None
            try:
                compiled = compile(code.strip(), page, "eval")
            except SyntaxError:
                exec(compile(code.strip(), page, "exec"), namespace)
                continue
            value = eval(compiled, namespace)
            if expected is not None:
                assert value == expected, f"{page}: {line.strip()}"
                checked += 1
    assert checked >= values  # the examples whose comments give their value


def test_only_what_the_block_reads_is_kept() -> None:
    _script()
    from numbers_store import Reads, changed_code

    doc = Reads({"a": {"x": 1, "y": 2}, "b": [1, 2], "c": 3, "d": {"e": {"f": 4}}})
    assert doc["a"]["x"] == 1 and doc.get("b") == [1, 2] and doc.get("z") is None
    assert [k for k, _ in doc["d"].items()] == ["e"]
    # "y" and "c" were never read; "d" was walked but "e" not looked into.
    assert doc.kept() == {"a": {"x": 1}, "b": [1, 2], "d": {"e": {}}}
    assert changed_code({"p": "1", "q": "2"}, {"p": "1", "q": "3", "r": "4"}) == ["q", "r"]


def test_a_docstring_or_comment_is_no_change_of_the_code(tmp_path: Path) -> None:
    _script()
    from numbers_store import code_hash

    def sha(name: str, text: str) -> str:
        path = tmp_path / name
        path.write_text(text, encoding="utf-8")
        return str(code_hash(path))

    plain = sha("a.py", "def f(x):\n    return x + 1\n")
    documented = '"""Doc."""\n\n\ndef f(x):  # why\n    """F."""\n    return x + 1\n'
    assert sha("b.py", documented) == plain
    assert sha("c.py", "def f(x):\n    return x + 2\n") != plain
    assert sha("d.toml", "a = 1\n") != sha("e.toml", "a = 1 # n\n")  # data: byte for byte


def test_the_tables_say_whether_a_rule_beats_random_at_its_own_questions() -> None:
    script = _script()

    def cell(low: float, mean: float, high: float, verdict: str) -> dict[str, object]:
        d = {"mean": mean, "mean_ci_low": low, "mean_ci_high": high}
        return {"sr_difference": d, "verdict": verdict}

    doc = {
        "versus_random": {
            "m1": {
                "rule_2": cell(0.02, 0.1, 0.18, "beats random"),
                "rule_1a": cell(-0.05, -0.01, 0.03, "no difference"),
            }
        }
    }
    assert script.versus_random(doc, "m1", "rule_2") == "+0.100 (+0.020 to +0.180): beats random"
    assert script.versus_random(doc, "m1", "rule_1a") == "-0.010 (-0.050 to +0.030): no difference"
    # Random's own row, and a study without random, have nothing to say.
    assert script.versus_random(doc, "m1", "random") == "-"
    assert script.versus_random({}, "m1", "rule_2") == "-"
    assert script.RULES[-2:] == ("random", "oracle")


def test_refresh_keeps_the_numbers_and_refuses_a_changed_probe(tmp_path: Path) -> None:
    _script()
    from numbers_store import read_store, refresh_code

    # A stand-in script whose probe prints the block "A" and one code hash.
    script = tmp_path / "fake_numbers.py"
    printed = {"probe": "A", "code": {"x.py": "new"}}
    script.write_text(f"print({json.dumps(json.dumps(printed))})\n", encoding="utf-8")
    stored = {"generated_by": "-", "probe": "A", "code": {"x.py": "old"}, "inputs": {"n": 1}}
    script.with_suffix(".json").write_text(json.dumps(stored), encoding="utf-8")
    assert refresh_code(script) == ["x.py"]
    after = read_store(script)
    assert (after["probe"], after["code"], after["inputs"]) == ("A", {"x.py": "new"}, {"n": 1})
    # A probe that computes another block: the numbers moved, so no refresh.
    script.write_text(f"print({json.dumps(json.dumps({**printed, 'probe': 'B'}))})\n")
    with pytest.raises(RuntimeError, match="regenerate"):
        refresh_code(script)
