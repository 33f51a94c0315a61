"""Generic wrappers: ``BeliefWrapper`` (POMDP -> belief MDP)."""
from cagefree.wrappers.belief import BeliefWrapper, load_filter

__all__ = ["BeliefWrapper", "load_filter"]
