"""Wrappers: ``BeliefWrapper`` (POMDP -> belief MDP) and the scenarios' filters."""
from cagefree.wrappers.belief import BeliefWrapper

__all__ = ["BeliefWrapper"]
