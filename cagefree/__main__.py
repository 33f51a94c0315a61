"""``python -m cagefree COMMAND ...``: the same as the ``cagefree`` console command (``cagefree.cli``)."""
from cagefree.cli import main

if __name__ == "__main__":
    raise SystemExit(main())
