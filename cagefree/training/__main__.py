"""``python -m cagefree.training ...``: the same as ``cagefree train ...``."""
from cagefree.training.cli import main

raise SystemExit(main())
