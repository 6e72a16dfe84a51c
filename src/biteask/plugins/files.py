"""The one loader of ``path/to/file.py:Name``, and how its modules reach worker processes.

A file is loaded by its path, never by its stem from the import path: a
user's ``statistics.py`` is that file, not the standard library's module. Its
module gets a name of its own, ``biteask_file_<stem>_<hash>`` (the hash of
the resolved path), and is registered in :data:`sys.modules` under it, so that
its classes pickle by reference as any other class does. The file's folder is
put at the end of the import path, so that it can import the files beside it.

A worker process does not have those modules. :class:`Portable` wraps a value
(a study's spec, whose config holds rule classes): pickled, it carries the
files this process loaded and unpickles by loading them first, under the same
names, then the value. Process pools and Ray pickle it alike.
"""

from __future__ import annotations

import hashlib
import importlib.util
import pickle
import re
import sys
from pathlib import Path
from types import ModuleType
from typing import Generic, TypeVar

from biteask.errors import BiteaskInputError

T = TypeVar("T")

#: Module name → resolved path of every file loaded in this process, in load order.
_LOADED: dict[str, str] = {}


def module_name_of(path: Path) -> str:
    """The module name of the file at ``path``: its stem and a hash of its resolved path."""
    resolved = path.resolve()
    digest = hashlib.sha256(str(resolved).encode("utf-8")).hexdigest()[:12]
    stem = re.sub(r"\W", "_", resolved.stem)
    return f"biteask_file_{stem}_{digest}"


def file_module(path: Path | str, where: str, what: str = "file") -> ModuleType:
    """The module of the Python file at ``path``, loaded once per process.

    A missing or unloadable file is a :class:`BiteaskInputError` naming
    ``where`` (the option); an error the file's own code raises goes on up
    (a bug in the file: its traceback names it).
    """
    file = Path(path)
    if not file.is_file():
        raise BiteaskInputError(where, f"no {what} {path}")
    name = module_name_of(file)
    found = sys.modules.get(name)
    if found is not None:
        return found
    resolved = file.resolve()
    spec = importlib.util.spec_from_file_location(name, resolved)
    if spec is None or spec.loader is None:
        raise BiteaskInputError(where, f"cannot load {path} as Python")
    module = importlib.util.module_from_spec(spec)
    folder = str(resolved.parent)
    if folder not in sys.path:
        sys.path.append(folder)
    # Registered before it runs, as `import` does: a class defined in it pickles by this name.
    sys.modules[name] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[name]
        raise
    _LOADED[name] = str(resolved)
    return module


def load_file_object(path: str, attribute: str, where: str, what: str) -> object:
    """The object ``attribute`` of the file at ``path`` (``what``: "rule file", "backend file").

    >>> load_file_object("nowhere.py", "Rule", "--rules", "rule file")
    Traceback (most recent call last):
    biteask.errors.BiteaskInputError: --rules: no rule file nowhere.py
    """
    module = file_module(path, where, what)
    try:
        return getattr(module, attribute)
    except AttributeError:
        raise BiteaskInputError(where, f"{what} {path} has no {attribute!r}") from None


def loaded_files() -> tuple[tuple[str, str], ...]:
    """(module name, resolved path) of every file loaded in this process, in load order."""
    return tuple(_LOADED.items())


def _load_named(name: str, path: str) -> None:
    """Load ``path`` under ``name`` (in a worker: the name its parent gave it)."""
    if name in sys.modules:
        return
    loaded = file_module(path, "worker")
    if loaded.__name__ != name:  # the same file under another path: alias it
        sys.modules[name] = loaded


def _restore(files: tuple[tuple[str, str], ...], payload: bytes) -> Portable[object]:
    for name, path in files:
        _load_named(name, path)
    return Portable(pickle.loads(payload))


class Portable(Generic[T]):
    """``value``, pickled with the files this process loaded, so that they load first."""

    def __init__(self, value: T) -> None:
        self.value = value

    def __reduce__(self) -> tuple[object, tuple[tuple[tuple[str, str], ...], bytes]]:
        return (_restore, (loaded_files(), pickle.dumps(self.value)))
