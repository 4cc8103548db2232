"""Our stand-in for `colcon build` + `ros2 run osiris_ros <node>` on a real Jazzy install.

colcon-core, colcon-ros and colcon-python-setup-py go into a throwaway venv; the package is copied
into a temporary workspace and built; every node's executable and the ament index marker must be
installed, and an installed executable must run (``--help``) with the install space on its path.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import venv
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _node_executables() -> list[str]:
    import ast

    tree = ast.parse((ROOT / "setup.py").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "NODES":
            return sorted(ast.literal_eval(node.value))
    raise AssertionError("setup.py has no NODES table")


@pytest.fixture(scope="module")
def colcon_install(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("colcon")
    env_dir = tmp / "colcon-venv"
    venv.create(env_dir, with_pip=True)
    pip = [str(env_dir / "bin" / "python"), "-m", "pip", "install", "--quiet"]
    subprocess.run(
        [*pip, "colcon-core", "colcon-ros", "colcon-python-setup-py", "setuptools"], check=True, timeout=600
    )
    src = tmp / "ws" / "src" / "osiris_ros"
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=ROOT, check=True, capture_output=True, text=True,
    ).stdout.split()
    for rel in files:
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    colcon = str(env_dir / "bin" / "colcon")
    result = subprocess.run([colcon, "build"], cwd=tmp / "ws", capture_output=True, text=True, timeout=600)
    assert result.returncode == 0, result.stdout + result.stderr
    return tmp / "ws" / "install" / "osiris_ros"


def test_every_node_executable_is_installed(colcon_install: Path) -> None:
    installed = sorted(p.name for p in (colcon_install / "lib" / "osiris_ros").iterdir())
    print("installed executables:", " ".join(installed))
    assert installed == _node_executables()
    assert (colcon_install / "share" / "ament_index" / "resource_index" / "packages" / "osiris_ros").is_file()
    share = colcon_install / "share" / "osiris_ros"
    assert (share / "package.xml").is_file()
    assert (share / "config" / "osiris.yaml").is_file()
    assert (share / "config" / "fastdds_localhost.xml").is_file()


@pytest.fixture(scope="module")
def install_env(colcon_install: Path) -> dict[str, str]:
    """The environment `source install/setup.bash` gives: install space first on the paths."""
    site = next((colcon_install / "lib").glob("python3*/site-packages"))
    return {**os.environ, "PYTHONPATH": str(site), "AMENT_PREFIX_PATH": str(colcon_install)}


def test_installed_executable_runs(colcon_install: Path, install_env: dict[str, str]) -> None:
    """What `ros2 run osiris_ros scene_graph_node --help` executes, with this venv's rclpy."""
    env = install_env
    exe = colcon_install / "lib" / "osiris_ros" / "scene_graph_node"
    result = subprocess.run(
        [sys.executable, str(exe), "--help"], env=env, capture_output=True, text=True, timeout=120, cwd="/"
    )
    assert result.returncode == 0, result.stderr
    assert "osiris/scene_graph" in result.stdout
    # The installed package, not the source tree, is what ran, and it finds its share directory.
    probe = subprocess.run(
        [sys.executable, "-c", "import osiris_ros.paths as p; print(p.config_path())"],
        env=env, capture_output=True, text=True, timeout=60, cwd="/",
    )
    assert probe.stdout.strip() == str(colcon_install / "share" / "osiris_ros" / "config" / "osiris.yaml")


def test_installed_node_rejects_a_bad_parameter_clearly(
    colcon_install: Path, install_env: dict[str, str]
) -> None:
    exe = colcon_install / "lib" / "osiris_ros" / "depth_node"
    result = subprocess.run(
        [sys.executable, str(exe), "--ros-args", "-p", "backend:=pydnet"],
        env=install_env, capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 2
    assert "backend='pydnet': expected one of ['sgbm', 'onnx', 'ground_truth']" in result.stderr
    assert "Traceback" not in result.stderr
