"""Starting and stopping node processes without ROS's `launch` package (not on PyPI).

Used by the demo runner and by the tests: each node runs as ``python -m osiris_ros.nodes.<node>`` in
its own process with its output in a log file, and is stopped with SIGINT (the signal `ros2 launch`
sends first), then killed if it does not exit in time.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path
from types import TracebackType


class NodeProcess(subprocess.Popen):
    """A node's process; ``log_path`` holds its stdout and stderr."""

    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")


class NodeGroup:
    """Processes started together and stopped together (a context manager)."""

    def __init__(self, log_dir: Path, env: dict[str, str] | None = None, cwd: Path | None = None) -> None:
        self.log_dir = Path(log_dir)
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.env = dict(os.environ if env is None else env)
        self.cwd = cwd
        self.processes: list[NodeProcess] = []

    def start(self, module: str, args: list[str] | None = None, name: str | None = None) -> NodeProcess:
        """Run ``python -m module args``; its log is ``log_dir/<name>.log``."""
        name = name or f"{module.rsplit('.', 1)[-1]}_{len(self.processes)}"
        log_path = self.log_dir / f"{name}.log"
        with log_path.open("w") as log:
            proc = NodeProcess(
                [sys.executable, "-m", module, *(args or [])],
                stdout=log, stderr=subprocess.STDOUT, cwd=self.cwd, env=self.env,
            )
        proc.log_path = log_path
        self.processes.append(proc)
        return proc

    def stop(self, timeout: float = 10.0) -> None:
        """SIGINT every running process, wait up to ``timeout`` s each, kill what is left."""
        for proc in self.processes:
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        for proc in self.processes:
            try:
                proc.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()

    def __enter__(self) -> NodeGroup:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
