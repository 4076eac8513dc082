"""``python -m strapcal``: the same as the ``strapcal`` console script."""

from strapcal.cli import main

main()
