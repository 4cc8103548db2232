"""A picture of a rerun recording, made by the rerun viewer itself (``rerun --screenshot-to``).

The viewer renders with wgpu; on a machine without a GPU or a display that works with a software
Vulkan driver (Mesa's lavapipe, Debian/Ubuntu package ``mesa-vulkan-drivers``) on a virtual X server
(``xvfb``). wgpu's OpenGL backend does not work on Mesa's llvmpipe (no R32Float render target), and a
capture of the viewer's window on Xvfb (``import -window root``) stays black, so the viewer's own
screenshot is what is used. With a display (``DISPLAY`` set) the viewer uses it.
"""

from __future__ import annotations

import glob
import os
import shutil
import subprocess
import sys
from pathlib import Path

LAVAPIPE_ICDS = ("/usr/share/vulkan/icd.d/lvp_icd.*.json",)


def software_vulkan_icd() -> str | None:
    """Mesa lavapipe's Vulkan ICD file, if installed."""
    for pattern in LAVAPIPE_ICDS:
        found = sorted(glob.glob(pattern))
        if found:
            return found[0]
    return None


def missing_for_headless() -> list[str]:
    """What a screenshot without a display would need and this machine lacks (package names)."""
    missing = []
    if not shutil.which("Xvfb"):
        missing.append("xvfb")
    if software_vulkan_icd() is None:
        missing.append("mesa-vulkan-drivers")
    return missing


def rerun_screenshot(rrd: str | Path, png: str | Path, size: tuple[int, int] = (1600, 900),
                     timeout: float = 300.0) -> Path:
    """Open ``rrd`` in the rerun viewer (its default blueprint) and save what it shows to ``png``.
    Raises RuntimeError naming what is missing or what the viewer said."""
    png = Path(png)
    png.unlink(missing_ok=True)
    env = dict(os.environ)
    xvfb = None
    if not env.get("DISPLAY"):
        missing = missing_for_headless()
        if missing:
            raise RuntimeError(f"no display, and no software rendering: install {' '.join(missing)}")
        read, write = os.pipe()
        xvfb = subprocess.Popen(["Xvfb", "-displayfd", str(write), "-screen", "0",
                                 f"{size[0]}x{size[1]}x24", "-nolisten", "tcp"],
                                pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        os.close(write)
        with os.fdopen(read) as f:
            display = f.readline().strip()
        if not display:
            xvfb.kill()
            raise RuntimeError("Xvfb did not start")
        env["DISPLAY"] = f":{display}"
        env["VK_ICD_FILENAMES"] = software_vulkan_icd()
        env["WGPU_BACKEND"] = "vulkan"
    try:
        cmd = [sys.executable, "-m", "rerun", str(rrd), "--window-size", f"{size[0]}x{size[1]}",
               "--screenshot-to", str(png)]
        run = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    finally:
        if xvfb is not None:
            xvfb.terminate()
            xvfb.wait(timeout=10)
    if run.returncode or not png.is_file():
        tail = "\n".join((run.stdout + run.stderr).splitlines()[-5:])
        raise RuntimeError(f"rerun viewer made no screenshot (status {run.returncode}): {tail}")
    return png
