"""The ``ground_truth`` perception backend: exact depth and semantics of a simulated farm.

The simulator writes its farm model beside each bag (``OUT/farm``); rendering it where the camera
was when it took a keyframe gives the depth and class images a perfect depth network and segmenter
would give for that keyframe's image, so that mapping and reasoning can be tested on perfect inputs
(issue 3). Where the camera was is the simulator's true pose (its ``/ground_truth/odom``, kept by
``perception/true_poses.py``), not the VO's estimate: at the estimate, the truth would describe a scene
displaced from the image by the VO's drift, and labels rendered there would miss the plants that a
real depth image of the same keyframe shows.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from osiris_ros.sim.farm import load_farm
from osiris_ros.sim.renderer import render_ground_truth


class SimulatorTruth:
    """Renders ground-truth (depth [m] float32 NaN = sky, class ids uint8) at any camera pose."""

    def __init__(self, farm_dir: str | Path) -> None:
        path = Path(farm_dir) if farm_dir else None
        if path is None or not path.is_dir():
            raise ValueError(
                f"farm_dir={str(farm_dir)!r}: expected the farm model directory that "
                "scripts/make_farm_bag.py writes beside the bag (OUT/farm)"
            )
        self.farm = load_farm(path)

    @property
    def T_base_camera(self) -> np.ndarray:  # noqa: N802
        """4x4 left optical frame in the robot's base frame (the simulated rig)."""
        return self.farm.T_base_camera

    def render(self, T_odom_cam: np.ndarray, camera: Any) -> tuple[np.ndarray, np.ndarray]:  # noqa: N803
        """``camera``: anything with width, height and K (e.g. ``msg_adapters.camera_info.CameraModel``)."""
        return render_ground_truth(self.farm, T_odom_cam, camera)
