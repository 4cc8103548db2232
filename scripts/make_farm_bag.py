#!/usr/bin/env python3
"""Generate a synthetic ZED 2i farm run: OUT/bag (rosbag2), OUT/ground_truth.json, OUT/farm.

Deterministic for a seed; does nothing if OUT already holds a complete run for the same arguments,
regenerates it if the arguments changed, and refuses (exit 2) to replace a run of another farm profile
without --force.
Example: scripts/make_farm_bag.py --profile config/farms/demo.yaml --out /tmp/demo --compressed
"""

import argparse
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from osiris_ros.sim.dataset import ExistingRunError, make_farm_bag


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--profile", required=True, help="farm profile YAML (config/farms/<name>.yaml)")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--seed", type=int, default=None, help="random seed (default: the profile's)")
    ap.add_argument("--compressed", action="store_true", help="CompressedImage jpeg instead of raw bgra8")
    ap.add_argument("--storage", choices=("mcap", "sqlite3"), default="mcap")
    ap.add_argument("--resolution", choices=("vga", "hd720"), default=None, help="default: the profile's")
    ap.add_argument("--duration", type=float, default=None, help="seconds of drive (default: the profile's)")
    ap.add_argument("--force", action="store_true", help="regenerate even if OUT is complete")
    a = ap.parse_args()
    try:
        make_farm_bag(
            a.profile,
            a.out,
            seed=a.seed,
            compressed=a.compressed,
            storage=a.storage,
            resolution=a.resolution,
            duration=a.duration,
            force=a.force,
        )
    except ExistingRunError as e:
        print(f"make_farm_bag: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
