"""Refresh ``constraints.txt``: every package that ``pip install -e ".[dev]"`` brings in, pinned.

The lock pins the *toolchain and test environment* (mypy, ruff, pytest, numpy, …)
so that a new release upstream cannot turn the test command red without a
commit. Users installing biteask as a library still get the ranges in
``pyproject.toml``: a library must not pin its runtime dependencies.

Run it from the repository root; it builds a throwaway virtual environment,
installs ``.[dev]`` there with no constraints (the newest releases the ranges
admit), and writes what pip resolved::

    python scripts/lock.py            # rewrite constraints.txt
    python scripts/lock.py --check    # exit 1 if the lock would change

Then run the README's test command against the new lock before committing it.
"""

from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOCK = ROOT / "constraints.txt"

HEADER = """\
# The locked toolchain: every package that `pip install -e ".[dev]"` installs, pinned.
# The README's test command and .ci/run install with `-c constraints.txt`.
# Refresh with `python scripts/lock.py` (resolved on Python {python}, {machine}),
# then run the test command; tests/test_lock.py checks the install matches.
"""


def resolve() -> list[str]:
    """Install ``.[dev]`` into a fresh venv, unconstrained, and return its frozen pins."""
    with tempfile.TemporaryDirectory(prefix="biteask-lock-") as tmp:
        env_dir = Path(tmp) / "venv"
        venv.create(env_dir, with_pip=True)
        python = env_dir / "bin" / "python"
        # No constraint of ours may leak into the resolution being refreshed.
        env = {k: v for k, v in os.environ.items() if k != "PIP_CONSTRAINT"}
        subprocess.run(
            [str(python), "-m", "pip", "install", "-q", "-e", f"{ROOT}[dev]"],
            check=True,
            env=env,
        )
        frozen = subprocess.run(
            [str(python), "-m", "pip", "freeze", "--exclude-editable"],
            check=True,
            capture_output=True,
            text=True,
            env=env,
        ).stdout
    pins = [line.strip() for line in frozen.splitlines() if "==" in line]
    return sorted(pins, key=lambda pin: pin.split("==")[0].lower())


def render(pins: list[str]) -> str:
    """The lock file's text for ``pins``."""
    header = HEADER.format(python=platform.python_version(), machine=platform.machine())
    return header + "".join(f"{pin}\n" for pin in pins)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 if the lock is stale")
    args = parser.parse_args(argv)
    text = render(resolve())
    if args.check:
        old = LOCK.read_text(encoding="utf-8") if LOCK.exists() else ""
        same = [ln for ln in old.splitlines() if not ln.startswith("#")] == [
            ln for ln in text.splitlines() if not ln.startswith("#")
        ]
        print("constraints.txt is current" if same else "constraints.txt is stale")
        return 0 if same else 1
    LOCK.write_text(text, encoding="utf-8")
    print(f"wrote {LOCK.name}: {text.count('==')} pins")
    return 0


if __name__ == "__main__":
    sys.exit(main())
