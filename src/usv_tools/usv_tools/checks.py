"""Checks of ``usvf`` options made before anything starts or is written (exit 2 on failure).

* :func:`seconds`: an argparse ``type=`` for timeouts: a finite number in a range (argparse
  reports a failure as ``usvf run: error: argument --step-timeout: ...`` with exit 2);
* :func:`check_out_dir`: the output directory can be used: not a file, on a writable file
  system, and (unless ``--force``) empty or absent, the same rule for ``sim`` and ``run``.
"""

from __future__ import annotations

import argparse
import math
import os
import shutil
from pathlib import Path
from typing import Callable

__all__ = ["OptionError", "seconds", "positive_int", "check_out_dir", "clear_out_dir"]

#: Files and directories a ``usvf sim`` or ``usvf run`` writes into its output directory.
OUTPUTS = ("bag", "logs", "params", "figures", "run.json", "metrics.json", "timeseries.npz", "scenario.yaml",
           "run.key")


class OptionError(ValueError):
    """A bad command-line option or output path (``usvf`` exits 2 with this message)."""


def seconds(lo: float, hi: float, *, lo_open: bool = True) -> Callable[[str], float]:
    """argparse type: a finite number of seconds in ``(lo, hi]`` (``[lo, hi]`` if not ``lo_open``)."""
    rng = f"{'(' if lo_open else '['}{lo:g}, {hi:g}]"

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number of seconds in {rng}, got {text!r}") from None
        if not math.isfinite(x) or not ((x > lo) if lo_open else (x >= lo)) or x > hi:
            raise argparse.ArgumentTypeError(f"must be a finite number of seconds in {rng}, got {text!r}")
        return x

    parse.__name__ = "seconds"
    return parse


def fraction(text: str) -> float:
    """argparse type: a number in [0, 1]."""
    try:
        x = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {text!r}") from None
    if not 0.0 <= x <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a number in [0, 1], got {text!r}")
    return x


def positive_int(hi: int) -> Callable[[str], int]:
    """argparse type: an integer in ``[1, hi]``."""
    def parse(text: str) -> int:
        try:
            n = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer in [1, {hi}], got {text!r}") from None
        if not 1 <= n <= hi:
            raise argparse.ArgumentTypeError(f"must be an integer in [1, {hi}], got {text!r}")
        return n

    parse.__name__ = "integer"
    return parse


def check_out_dir(out: Path, *, force: bool, option: str = "--out") -> None:
    """Raise :class:`OptionError` if ``out`` cannot be the output directory of a new result.

    Refused: a path that exists and is not a directory; a directory that already holds a result
    (any of :data:`OUTPUTS`) unless ``force``; a directory (or its nearest existing parent) not
    writable, e.g. on a read-only file system. Nothing is created here.
    """
    try:
        exists = out.exists()
    except PermissionError:
        raise OptionError(f"{option} {out}: cannot be looked at (no permission on a parent directory)") from None
    if exists and not out.is_dir():
        raise OptionError(f"{option} {out}: exists and is not a directory")
    if out.is_dir():
        held = sorted(n for n in OUTPUTS if (out / n).exists())
        if held and not force:
            raise OptionError(f"{option} {out}: already holds a result ({', '.join(held)}); choose "
                              f"another {option} or pass --force to replace it")
    probe = out
    while not probe.exists():
        if probe.parent == probe:
            break
        probe = probe.parent
    if not probe.is_dir():
        raise OptionError(f"{option} {out}: {probe} is not a directory")
    if not os.access(probe, os.W_OK | os.X_OK):
        why = "read-only file system" if _read_only_fs(probe) else "no write permission"
        raise OptionError(f"{option} {out}: cannot write into {probe} ({why})")


def clear_out_dir(out: Path) -> None:
    """``--force``: remove the earlier result files of :data:`OUTPUTS` from ``out`` (nothing else)."""
    for name in OUTPUTS:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _read_only_fs(path: Path) -> bool:
    try:
        return bool(os.statvfs(path).f_flag & os.ST_RDONLY)
    except OSError:
        return False
