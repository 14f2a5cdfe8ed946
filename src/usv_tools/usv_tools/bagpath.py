"""Where a bag is: the one ``resolve_bag`` of the bag tools (analyze, export, replay, compare).

Pure file-system checks (no MCAP parsing): only the first bytes of each ``.mcap`` file are read.
"""

from __future__ import annotations

from pathlib import Path

#: First bytes of every MCAP file.
MCAP_MAGIC = b"\x89MCAP0\r\n"
#: The rosbag2 metadata file of a bag directory.
METADATA_FILE = "metadata.yaml"


class NotABagError(FileNotFoundError, ValueError):
    """No rosbag2 MCAP bag at the path: nothing there, no .mcap file, or a file without the MCAP magic.

    A FileNotFoundError (no bag found there) and a ValueError (the input is wrong), so callers that
    catch either keep working."""


def resolve_bag(path: Path | str) -> Path:
    """The bag of ``path``: a bag directory, a ``.mcap`` file, or a run directory holding ``bag/``.

    A directory with .mcap files of its own is a bag directory; otherwise its ``bag/`` is taken.
    Raises :class:`NotABagError` (a FileNotFoundError) when there is no such path, no .mcap file,
    or a file that does not start with the MCAP magic.
    """
    p = Path(path)
    if not p.exists():
        raise NotABagError(f"no bag at {path}: no such file or directory")
    if p.is_dir():
        if not any(p.glob("*.mcap")) and (p / "bag").is_dir():
            p = p / "bag"
        files = sorted(p.glob("*.mcap"))
        if not files:
            raise NotABagError(f"{path}: no .mcap file (want a bag directory, a .mcap file "
                               "or a run directory with bag/)")
        for f in files:
            _check_magic(f)
        return p
    _check_magic(p)
    return p


def _check_magic(f: Path) -> None:
    try:
        with f.open("rb") as fh:
            head = fh.read(len(MCAP_MAGIC))
    except OSError as exc:
        raise NotABagError(f"{f}: unreadable ({exc})") from exc
    if head != MCAP_MAGIC:
        what = "empty" if not head else f"starts with {head[:8]!r}"
        raise NotABagError(f"{f}: not an MCAP file ({what}, not the MCAP magic)")


def run_dir_of(bag: Path) -> Path | None:
    """The run directory of a bag (``RUN/bag`` with ``RUN/run.json``), else None."""
    d = bag if bag.is_dir() else bag.parent
    parent = d.parent
    return parent if d.name == "bag" and (parent / "run.json").is_file() else None


__all__ = ["MCAP_MAGIC", "METADATA_FILE", "NotABagError", "resolve_bag", "run_dir_of"]
