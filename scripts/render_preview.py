#!/usr/bin/env python3
"""Save left image | ground-truth depth | ground-truth semantics of one frame of a farm run as a PNG.

Example: scripts/render_preview.py --farm /tmp/demo --frame 60 --out /tmp/preview.png
(--farm is the run directory OUT or its OUT/farm model directory.)
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np

from osiris_ros.semantics import CLASSES
from osiris_ros.sim.farm import load_farm, load_trajectory
from osiris_ros.sim.renderer import StereoRenderer

# BGR colours per class id: unknown, soil, path, plant, fruit, post, sky, grass
PALETTE = np.array(
    [
        [90, 90, 90],
        [40, 80, 140],
        [150, 190, 220],
        [40, 160, 40],
        [200, 40, 200],
        [20, 60, 100],
        [235, 206, 135],
        [60, 230, 150],
    ],
    np.uint8,
)


def depth_colormap(depth: np.ndarray, near: float = 0.5, far: float = 60.0) -> np.ndarray:
    """TURBO colours on log depth (red near, blue far), black where there is no surface."""
    d = np.clip(np.nan_to_num(depth, nan=far), near, far)
    scaled = 255 * (1 - np.log(d / near) / np.log(far / near))
    img = cv2.applyColorMap(scaled.astype(np.uint8), cv2.COLORMAP_TURBO)
    img[~np.isfinite(depth)] = 0
    return img


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--farm", required=True)
    ap.add_argument("--frame", type=int, default=0)
    ap.add_argument("--out", required=True)
    ap.add_argument("--right", action="store_true", help="add the right image as a fourth panel")
    a = ap.parse_args()
    farm_dir = Path(a.farm)
    if (farm_dir / "farm").is_dir():
        farm_dir = farm_dir / "farm"
    farm = load_farm(farm_dir)
    traj = load_trajectory(farm_dir)
    if not 0 <= a.frame < len(traj.times):
        raise SystemExit(f"--frame {a.frame}: the drive has frames 0..{len(traj.times) - 1}")
    frame = StereoRenderer(farm).render(traj.T[a.frame] @ farm.T_base_camera)
    panels = [frame.left, depth_colormap(frame.depth), PALETTE[frame.labels]]
    if a.right:
        panels.insert(1, frame.right)
    img = np.concatenate(panels, axis=1)
    y = 18
    for c in CLASSES:
        cv2.putText(
            img,
            c.name,
            (img.shape[1] - 90, y),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.45,
            tuple(int(v) for v in PALETTE[c.id]),
            1,
            cv2.LINE_AA,
        )
        y += 16
    cv2.imwrite(a.out, img)
    print(f"wrote {a.out}  frame {a.frame} t={traj.times[a.frame]:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
