"""``python -m telldrive.cli``: the ``telldrive`` command."""

from telldrive.cli import main

main()
