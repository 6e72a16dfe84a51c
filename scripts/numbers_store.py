"""The committed summary behind a generated block of numbers, and how a test checks it cheaply.

``scripts/readme_numbers.py`` and ``scripts/rules_numbers.py`` each compute the
numbers of one block of docs/results.md from 200-seed studies (minutes). ``--write`` runs
them once and keeps, in a small JSON file beside the script
(``scripts/<name>.json``):

* ``inputs``: exactly the parts of the studies the block is rendered from
  (every other key of the study documents is dropped: :class:`Reads` records
  what the renderer read);
* ``probe``: the same block computed over a few seeds only;
* ``code``: the SHA-256 of every file those numbers come from (the script,
  this module, every ``biteask`` module the computation imported, and
  ``biteask/data/*``), as the probe's process found them; of a module, its
  syntax tree without docstrings (a comment or docstring edit is no change).

A test then checks, in seconds: the block is the one rendered from
``inputs``; the probe recomputed now (a few seeds, in a fresh process) is the
same text; and no file of ``code`` changed. What it does not do is rerun the
200 seeds: a change that leaves the probe's seeds alone but moves the others
is caught only through ``code`` (some file changed), not by its numbers.
"""

from __future__ import annotations

import ast
import hashlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

SCRIPTS = Path(__file__).resolve().parent
ROOT = SCRIPTS.parent


class Reads(dict[str, Any]):
    """A dict that records which keys were read (recursively), to keep only those.

    Nested dicts are wrapped on the way out; anything else a read reaches
    (a list, a number) is kept whole.
    """

    def __init__(self, data: dict[str, Any]) -> None:
        super().__init__(data)
        self.read: dict[str, Reads | None] = {}

    def __getitem__(self, key: str) -> Any:
        value = super().__getitem__(key)
        if isinstance(value, dict):
            child = self.read.get(key)
            if child is None:
                child = self.read[key] = Reads(value)
            return child
        self.read[key] = None
        return value

    def get(self, key: str, default: Any = None) -> Any:
        try:
            return self[key]
        except KeyError:
            return default

    def items(self) -> Iterator[tuple[str, Any]]:  # type: ignore[override]
        for key in self.keys():
            yield key, self[key]

    def values(self) -> Iterator[Any]:  # type: ignore[override]
        for key in self.keys():
            yield self[key]

    def kept(self) -> dict[str, Any]:
        """Only what was read, as plain data (insertion order of the original)."""
        out: dict[str, Any] = {}
        for key in self.keys():
            if key not in self.read:
                continue
            child = self.read[key]
            out[key] = dict.__getitem__(self, key) if child is None else child.kept()
        return out


def _code(path: Path) -> bytes:
    """What a file contributes to the numbers: a module's syntax tree without docstrings.

    Comments, docstrings and layout do not change what the code computes, so
    editing them does not make the numbers stale; anything else (a data file)
    counts byte for byte.
    """
    data = path.read_bytes()
    if path.suffix != ".py":
        return data
    tree = ast.parse(data)
    for node in ast.walk(tree):
        body = getattr(node, "body", None)
        if (
            isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef)
            and isinstance(body, list)
            and body
            and isinstance(body[0], ast.Expr)
            and isinstance(body[0].value, ast.Constant)
            and isinstance(body[0].value.value, str)
        ):
            node.body = body[1:] or [ast.Pass()]
    return ast.dump(tree).encode("utf-8")


def code_hash(path: Path) -> str:
    """SHA-256 (16 hex digits) of what ``path`` contributes to the numbers."""
    return hashlib.sha256(_code(path)).hexdigest()[:16]


def code_files(script: Path) -> dict[str, str]:
    """SHA-256 (16 hex digits) of the script, this module, the loaded ``biteask`` modules, data.

    Call it after the computation, in a process that ran nothing else: the
    modules are those the computation imported. Keys are relative paths.
    """
    import biteask

    package = Path(biteask.__file__).resolve().parent
    files = {script.resolve(), Path(__file__).resolve()}
    for name, module in list(sys.modules.items()):
        path = getattr(module, "__file__", None)
        if (name == "biteask" or name.startswith("biteask.")) and path:
            files.add(Path(path).resolve())
    files |= {p.resolve() for p in (package / "data").iterdir() if p.is_file()}
    files = {p for p in files if p.suffix != ".pyc"}

    def key(path: Path) -> str:
        if path.is_relative_to(package):
            return "biteask/" + path.relative_to(package).as_posix()
        return path.relative_to(ROOT).as_posix()

    return {key(p): code_hash(p) for p in sorted(files, key=key)}


def run_probe(script: Path) -> dict[str, Any]:
    """``python SCRIPT --probe`` in a fresh process: its probe block and its code files."""
    done = subprocess.run(
        [sys.executable, str(script), "--probe"],
        capture_output=True,
        text=True,
        check=False,
        timeout=600,
    )
    if done.returncode != 0:
        raise RuntimeError(f"{script.name} --probe failed:\n{done.stderr}")
    result: dict[str, Any] = json.loads(done.stdout)
    return result


def probe_output(script: Path, probe_block: str) -> str:
    """What ``--probe`` prints: the block over the probe seeds and the code files."""
    return json.dumps({"probe": probe_block, "code": code_files(script)}, ensure_ascii=False)


def store_path(script: Path) -> Path:
    """``scripts/<name>.json``, beside the script."""
    return script.with_suffix(".json")


def write_store(script: Path, inputs: dict[str, Any], probe: dict[str, Any]) -> Path:
    """Write the summary (inputs, probe block, code files), keys in a stable order."""
    path = store_path(script)
    document = {
        "generated_by": f"python scripts/{script.name} --write",
        "probe": probe["probe"],
        "code": probe["code"],
        "inputs": inputs,
    }
    path.write_text(json.dumps(document, indent=1, ensure_ascii=False) + "\n", encoding="utf-8")
    return path


def read_store(script: Path) -> dict[str, Any]:
    """The committed summary of ``script``."""
    document: dict[str, Any] = json.loads(store_path(script).read_text(encoding="utf-8"))
    return document


def changed_code(stored: dict[str, str], now: dict[str, str]) -> list[str]:
    """Files whose hash differs, or that appear in only one of the two."""
    return sorted(k for k in stored.keys() | now.keys() if stored.get(k) != now.get(k))


def refresh_code(script: Path) -> list[str]:
    """After a change that moves code but not numbers: record the code's new hashes.

    Runs the probe; if its block is the stored one, character for character,
    the stored ``inputs`` are kept and only ``code`` is rewritten; otherwise a
    RuntimeError says to regenerate with ``--write``. Returns the files whose
    hash changed. The probe covers a few seeds only, so this is for changes
    shown byte-identical on the protocol's own outputs first
    (``scripts/byte_identical.sh``), such as moving modules into packages.
    """
    stored = read_store(script)
    now = run_probe(script)
    if now["probe"] != stored["probe"]:
        raise RuntimeError(
            f"{script.name}: the probe's block changed; regenerate with "
            f"`python scripts/{script.name} --write`"
        )
    write_store(script, stored["inputs"], now)
    return changed_code(stored["code"], now["code"])


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="Record the new code hashes of a numbers store.")
    parser.add_argument("--refresh", nargs="+", type=Path, required=True, metavar="SCRIPT")
    for script in parser.parse_args().refresh:
        moved = refresh_code(script.resolve())
        print(f"{script}: {len(moved)} files' hashes recorded anew")
