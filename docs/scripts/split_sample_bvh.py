"""Split the sample BVH into a training (first 70 %) and a test (last 30 %) container.

Used for the sample-BVH figures in docs/results.md:
    .venv/bin/python docs/scripts/split_sample_bvh.py [OUT_DIR]   (default build/bvh)
"""

import sys
from pathlib import Path

import numpy as np

from model_export.container import save
from model_export.io import from_world_poses, load_any

BVH = Path(__file__).resolve().parents[2] / "tests/data/blender-rig-walk-24fps.bvh"
SEGMENTS = "body=pelvis,head=face,left_foot=foot.L,right_foot=foot.R"


def main(out_dir: Path) -> None:
    d = load_any(BVH, segments=SEGMENTS)
    k = int(0.7 * d.n_frames)
    valid = d.mask.reshape(d.n_frames, 4, 6).all(axis=2)
    out_dir.mkdir(parents=True, exist_ok=True)
    for name, sl in (("train", slice(0, k)), ("test", slice(k, d.n_frames))):
        part = from_world_poses(d.world_pos_mm[sl], d.world_rot[sl], valid[sl], d.fps,
                                np.array([0]), f"{d.source}[{sl.start}:{sl.stop}]")
        save(out_dir / f"{name}.npz", part)
        print(name, part.n_frames, "frames ->", out_dir / f"{name}.npz")


if __name__ == "__main__":
    main(Path(sys.argv[1]) if len(sys.argv) > 1 else Path("build/bvh"))
