"""A tiny synthetic dataset in the layout `dataset.py` reads, for testing the pipeline without the simulator.

The images are a checker pattern warped by a displacement field that each arm's offset from its
reference pose drives (left half by arm A, right half by arm B), with a shading bump where the pads
compress the cloth. It is learnable, not physical: use it for plumbing, never for a shipped model.

    python training/synth.py --pairs 64 --seed 0 --out OUT/synth
"""

from __future__ import annotations

import argparse
import json
import math
import os

import numpy as np
from PIL import Image

REF = np.array(
    [
        [-0.32020, 0.37977, -0.89964, math.pi, 0.0, -math.pi],
        [0.27670, 0.36406, -0.88809, math.pi, 0.0, -math.pi],
    ]
)
SIZE = 128


def render(off: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """off: [2, 3] offsets (dx m, dy m, drz rad) of each arm from its reference pose."""
    v, u = np.mgrid[0:SIZE, 0:SIZE].astype(np.float64)
    wa = 1.0 / (1.0 + np.exp((u - 64.0) / 12.0))
    wb = 1.0 - wa
    px_per_m = 400.0  # 0.4 px per mm
    du = np.zeros_like(u)
    dv = np.zeros_like(v)
    for w, (dx, dy, drz), cu in ((wa, off[0], 32.0), (wb, off[1], 96.0)):
        du += w * (dx * px_per_m - drz * (v - 64.0))
        dv += w * (dy * px_per_m + drz * (u - cu))
    comp = (off[1, 0] - off[0, 0]) * px_per_m  # pads moving apart (+) or together (-)
    bump = np.exp(-((u - 64.0) ** 2) / 200.0) * max(0.0, -comp) * 0.08
    cu_, cv_ = u - du, v - dv
    cell = 5.0
    checker = ((np.floor(cu_ / cell) + np.floor(cv_ / cell)) % 2).astype(np.float64)
    shade = 0.75 + 0.25 * np.tanh(bump * np.cos(u / 3.0))
    img = (40.0 + 170.0 * checker) * shade + rng.normal(0.0, 3.0, size=u.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=64)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    os.makedirs(os.path.join(a.out, "images"), exist_ok=True)
    mask = np.ones((SIZE, SIZE), dtype=np.uint8)
    mask[:10, :] = 0
    mask[-8:, :] = 0
    Image.fromarray(mask * 255).save(os.path.join(a.out, "roi_mask.png"))
    pairs = []
    n_img = 0
    episode = 0
    while len(pairs) < a.pairs:
        prev = None
        for _ in range(5):
            off = np.stack([rng.uniform([-5e-3, -5e-3, -math.radians(5)], [5e-3, 5e-3, math.radians(5)]) for _ in range(2)])
            img = render(off, rng) * mask
            name = f"images/{n_img:06d}.png"
            Image.fromarray(img).save(os.path.join(a.out, name))
            n_img += 1
            pose = REF.copy()
            pose[:, 0] += off[:, 0]
            pose[:, 1] += off[:, 1]
            pose[:, 5] += off[:, 2]
            wrench = np.zeros((2, 6))
            wrench[0, 0] = (off[1, 0] - off[0, 0]) * 2000.0 + rng.normal(0, 0.1)
            wrench[1, 0] = -wrench[0, 0] + rng.normal(0, 0.1)
            wrench[:, 2] = -5.0 + rng.normal(0, 0.1, size=2)
            if prev is not None and len(pairs) < a.pairs:
                p_name, p_pose, p_wrench = prev
                delta = pose - p_pose
                delta[:, 3:] = (delta[:, 3:] + math.pi) % (2 * math.pi) - math.pi
                pairs.append(
                    {
                        "target": name,
                        "current": p_name,
                        "current_pose": p_pose.tolist(),
                        "current_wrench": p_wrench.tolist(),
                        "delta": delta.tolist(),
                        "episode": episode,
                    }
                )
            prev = (name, pose, wrench)
        episode += 1
    meta = {
        "format": "vservo-synthetic",
        "units": {"pos": "m", "rot": "rad", "force": "N", "torque": "Nm"},
        "image_width": SIZE,
        "image_height": SIZE,
        "roi_mask": "roi_mask.png",
        "recipe": {"generator": "training/synth.py", "pairs": a.pairs, "seed": a.seed},
        "pairs": pairs,
    }
    with open(os.path.join(a.out, "labels.json"), "w") as f:
        json.dump(meta, f)
    print(f"wrote {len(pairs)} pairs, {n_img} images to {a.out}")


if __name__ == "__main__":
    main()
