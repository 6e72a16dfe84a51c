"""``python -m biteask.cli``: the ``biteask`` command."""

from biteask.cli.commands import main

main()
