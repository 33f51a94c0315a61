"""Planner latency and env throughput: ``cagefree latency`` (code in ``cagefree/latency.py``)."""
from cagefree.latency import main

if __name__ == "__main__":
    raise SystemExit(main())
