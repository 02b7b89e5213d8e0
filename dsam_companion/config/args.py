"""Command-line values, checked where they are parsed: the one home of the argument parser and
the argument types every console script uses (``dsam-companion``, ``dsam-sim``, ``dsam-sitl``,
``dsam-mocap-bridge``), so that each refuses a bad argument the same way: one line on stderr,
``prog: error: what (see prog --help)``, exit status 2, before anything is created or flown.

It lives with the parameters (``config`` imports nothing of the project) so that every layer
may use it: the flight package's runtime and io, the SITL, the experiments.

Use::

    from dsam_companion.config.args import ArgumentParser, output_dir_arg, positive_seconds_arg

    ap = ArgumentParser(prog="dsam-x")
    ap.add_argument("--out", type=output_dir_arg)
    ap.add_argument("--duration", type=positive_seconds_arg)
"""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path


class ArgumentParser(argparse.ArgumentParser):
    """argparse's parser with a refusal in one line on stderr, ``prog: error: what (see prog
    --help)``, exit status 2 (argparse's own prints the whole usage first). Its subcommands'
    parsers are of this class too."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def positive_seconds_arg(text: str) -> float:
    """argparse type of a duration in seconds: a finite number > 0."""
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f"a finite number of seconds > 0 is needed, got {text!r}")
    return v


def output_dir_arg(text: str) -> str:
    """argparse type of an output directory: an existing directory, or one that can be created
    (checked before anything is flown, so that no run is lost to a bad path)."""
    p = Path(text)
    if p.exists():
        if not p.is_dir():
            raise argparse.ArgumentTypeError(f"{text} exists and is not a directory")
        if not os.access(p, os.W_OK | os.X_OK):
            raise argparse.ArgumentTypeError(f"{text} is not writable")
        return text
    parent = p.absolute().parent
    while not parent.exists():
        parent = parent.parent
    if not parent.is_dir() or not os.access(parent, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(f"cannot create {text}: {parent} is not a writable directory")
    return text
