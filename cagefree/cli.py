"""The cagefree console command: one front door to the package's tools.

    cagefree leaderboard [--quick | --full] [--scenarios a,b] [--out docs]
    cagefree benchmark --config pedestrian_crossing --episodes 30
    cagefree train --env cagefree/PedestrianCrossing-v0 --algo ppo
    cagefree latency --sections planners
    cagefree predictors --seed 0
    cagefree COMMAND --help                   # that tool's own options

Each subcommand forwards the rest of the command line, unparsed, to its tool's ``main(argv)``; the tool's
module is imported only when its subcommand runs (``COMMANDS``: name -> ("module:function", one-line help)),
so a slow or optional import costs nothing elsewhere. ``python -m cagefree ...`` is the same command.
"""
from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Callable

COMMANDS: dict[str, tuple[str, str]] = {
    "leaderboard": ("cagefree.leaderboard:main", "planners vs shipped RL baselines, every scenario"),
    "benchmark": ("cagefree.benchmark:main", "a scenario config's experiments: CSV, tables, figures"),
    "train": ("cagefree.training.cli:main", "train a learned baseline: PPO or SAC, 3 seeds"),
    "latency": ("cagefree.latency:main", "planner latency and env throughput tables"),
    "predictors": ("cagefree.predictors.evaluate:main", "ADE/FDE of the pedestrian predictors (ETH/UCY)"),
}


def load(target: str) -> Callable[[list[str]], int | None]:
    """The function ``"module:function"`` names (imports the module)."""
    module, _, function = target.partition(":")
    return getattr(importlib.import_module(module), function)


class _OneLineCommands(argparse.HelpFormatter):
    """argparse's help, with each subcommand and its help on one line (argparse measures the subcommand names
    without their extra indent, so that a long name starts its help on the next line)."""

    def add_argument(self, action: argparse.Action) -> None:
        super().add_argument(action)
        if isinstance(action, argparse._SubParsersAction):
            longest = max(map(len, action.choices), default=0)
            self._action_max_length = max(self._action_max_length, longest + self._current_indent + 4)


def parser() -> argparse.ArgumentParser:
    """The top-level parser: one subparser per ``COMMANDS`` entry, without options of its own (``-h`` and
    everything else after the subcommand go to the tool)."""
    top = argparse.ArgumentParser(prog="cagefree", description=__doc__.split("\n\n")[0],
                                  formatter_class=_OneLineCommands,
                                  epilog="Run 'cagefree COMMAND --help' for a command's options.")
    sub = top.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, (_, help_text) in COMMANDS.items():
        sub.add_parser(name, help=help_text, add_help=False)
    return top


def main(argv: list[str] | None = None) -> int:
    """Dispatch ``argv`` (default ``sys.argv[1:]``): ``COMMAND ARGS...`` -> that tool's ``main(ARGS)``; returns
    its exit status (0 where it returns None). No or an unknown command: usage and exit status 2."""
    argv = list(sys.argv[1:] if argv is None else argv)
    top = parser()
    if not argv or argv[0] not in COMMANDS:
        top.parse_args(argv[:1])  # prints help for -h/--help, usage and exit 2 otherwise
        top.error("a COMMAND is required")  # e.g. a lone option that parse_args accepted
    target = COMMANDS[argv[0]][0]
    try:
        tool = load(target)
    except ModuleNotFoundError as exc:
        if not target.startswith(f"{exc.name}:") and not target.startswith(f"{exc.name}."):
            raise  # a dependency of the tool is missing: its own error is the useful one
        top.error(f"'{argv[0]}' needs {target}, which this version of cagefree does not have ({exc})")
    return int(tool(argv[1:]) or 0)
