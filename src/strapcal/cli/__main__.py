"""``python -m strapcal.cli``: the same as the ``strapcal`` console script."""

from strapcal.cli import main

main()
