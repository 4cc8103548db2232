"""Where the package's shared files (config/, models/) live: colcon install or source tree."""

from __future__ import annotations

from pathlib import Path

PACKAGE = "osiris_ros"


def share_dir() -> Path:
    """``share/osiris_ros`` of a colcon install, else the source checkout's root."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        return Path(__file__).resolve().parents[1]
    try:
        return Path(get_package_share_directory(PACKAGE))
    except (PackageNotFoundError, OSError):  # OSError: no AMENT_PREFIX_PATH (no ROS environment)
        return Path(__file__).resolve().parents[1]


def config_path(name: str = "osiris.yaml") -> Path:
    return share_dir() / "config" / name
