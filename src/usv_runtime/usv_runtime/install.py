"""Where the installed parts of the packages are: executables and share files, through the ament index.

Works the same in the three installs of the project: the ``./setup.sh`` venv (its prefix holds the
ament index, nothing sourced), a colcon workspace (``install/<pkg>`` prefixes on
AMENT_PREFIX_PATH, console scripts in ``lib/<pkg>``) and a ROS install. The prefixes searched are
those of AMENT_PREFIX_PATH, then the interpreter's own prefix (the venv's, where ./setup.sh
installs every package and nothing needs sourcing). No rclpy import.
"""

from __future__ import annotations

import os
import shutil
import sys
from pathlib import Path

__all__ = ["prefixes", "package_prefix", "executable", "share_file"]


def prefixes() -> list[Path]:
    """Install prefixes in search order: AMENT_PREFIX_PATH, then ``sys.prefix`` (each once)."""
    out: list[Path] = []
    for p in [*os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep), sys.prefix]:
        if p and Path(p) not in out:
            out.append(Path(p))
    return out


def package_prefix(package: str) -> Path:
    """The prefix whose ament index registers ``package`` (FileNotFoundError naming the prefixes searched)."""
    for p in prefixes():
        if (p / "share" / "ament_index" / "resource_index" / "packages" / package).is_file():
            return p
    raise FileNotFoundError(f"package {package!r} is not in the ament index of any of "
                            f"{', '.join(map(str, prefixes()))} (run ./setup.sh, or source a colcon install)")


def executable(package: str, name: str) -> Path:
    """An executable of ``package`` where ``ros2 run`` finds it (``<prefix>/lib/<package>/<name>``), else on PATH."""
    try:
        p = package_prefix(package) / "lib" / package / name
        if os.access(p, os.X_OK):
            return p
    except FileNotFoundError:
        pass
    found = shutil.which(name) or shutil.which(name, path=str(Path(sys.executable).parent))
    if found:
        return Path(found)
    raise FileNotFoundError(f"executable {name!r} of package {package!r}: not in lib/{package} of its ament "
                            f"prefix nor on PATH")


def share_file(package: str, *parts: str) -> Path:
    """``<prefix>/share/<package>/<parts...>`` of the package's prefix (e.g. ``msg/VesselState.msg``)."""
    return package_prefix(package).joinpath("share", package, *parts)
