"""What users bring in files of their own: ``path/to/file.py:Name`` for rules and backends.

:func:`load_file_object` is the one loader of that syntax (``--rules
path.py:Class``, ``--backend path.py:build``); :class:`Portable` carries the
files it loaded to another process (a study's workers).
"""

from biteask.plugins.files import Portable, file_module, load_file_object, loaded_files

__all__ = ["Portable", "file_module", "load_file_object", "loaded_files"]
