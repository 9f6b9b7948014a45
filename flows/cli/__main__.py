"""``python -m flows.cli``: the same as the ``stereolaser`` command."""
from flows.cli import main

main()
