"""Render poses drawn around a BOP dataset's ground-truth poses, for `hvnet synth poses.file=...`.

PVNet renders its synthetic training images at poses sampled from the training
set's pose distribution; this does the same in the simplest faithful way: every
ground-truth pose of ``--obj-id`` in the chosen images, ``--variants`` times, each
rotated by at most ``--rot-deg`` about a random camera-frame axis and moved
``--dist-frac`` in depth along its viewing ray (the object's origin keeps its
image position): :func:`hvnet.data.synth.scenes.jitter_poses`.

Only training images may feed it: ``--hold-out-every N`` drops the image ids that
`hvnet train data.val.val_every=N` holds out (index % N == 0 of the sorted ids), so
the renders never copy a validation pose.

    python scripts/poses_from_bop.py ../shared/data/lmo --split test --scene 2 --obj-id 8 \\
        --hold-out-every 3 --variants 6 --out runs/driller_poses.json
    hvnet synth object=../shared/data/lmo/models/obj_000008.ply poses.file=runs/driller_poses.json ...
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from hvnet.data.synth.scenes import jitter_poses


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("root", type=Path)
    p.add_argument("--split", default="test")
    p.add_argument("--scene", type=int, required=True)
    p.add_argument("--obj-id", type=int, required=True)
    p.add_argument("--hold-out-every", type=int, default=0, help="drop index %% N == 0 of the sorted image ids")
    p.add_argument("--variants", type=int, default=6)
    p.add_argument("--rot-deg", type=float, default=15.0)
    p.add_argument("--dist-frac", type=float, default=0.15)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    path = a.root / a.split / f"{a.scene:06d}" / "scene_gt.json"
    if not path.is_file():
        raise FileNotFoundError(f"root/split/scene: no {path}")
    gt = json.loads(path.read_text())
    ids = sorted(int(k) for k in gt)
    if a.hold_out_every:
        ids = [im for i, im in enumerate(ids) if i % a.hold_out_every != 0]
    base = [(e["cam_R_m2c"], e["cam_t_m2c"]) for im in ids for e in gt[str(im)] if int(e["obj_id"]) == a.obj_id]
    if not base:
        raise ValueError(f"obj-id: object {a.obj_id} is in none of the {len(ids)} images of {path}")
    poses = [
        {"R_m2c": R.ravel().tolist(), "t_m2c": t.tolist()}
        for R, t in jitter_poses(base, a.variants, a.rot_deg, a.dist_frac, a.seed)
    ]
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(poses))
    print(f"{len(poses)} poses from {len(ids)} images of {path} → {a.out}")


if __name__ == "__main__":
    main()
