"""Reproduce a scenario's experiments: ``python scripts/benchmark.py --config pedestrian_crossing --episodes 30``."""
from cagefree.benchmark import main

if __name__ == "__main__":
    raise SystemExit(main())
