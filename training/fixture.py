"""Records the reference outputs of a model folder for the Rust parity test.

Writes MODEL/fixture/{current.png, target.png, fixture.json}: two model-size images, poses and
forces in SI units, and the outputs of PyTorch (the checkpoint) and of onnxruntime (encoder + head,
and the full graph), both as the raw network output `y` and denormalised to SI `delta`.
perception/tests/parity.rs runs tract on the same inputs and compares within 1e-4.

    python training/fixture.py models/NAME
"""

from __future__ import annotations

import json
import math
import os
import sys

import numpy as np
import torch
from PIL import Image

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def _inputs(spec: dict, rng: np.random.Generator):
    import synth

    h, w = spec["image"]["shape"][2:]
    off_t = np.zeros((2, 3))
    off_c = np.array([[2e-3, -1.5e-3, math.radians(2.0)], [-3e-3, 1e-3, math.radians(-1.0)]])
    if (h, w) == (synth.SIZE, synth.SIZE):
        tgt = synth.render(off_t, rng)
        cur = synth.render(off_c, rng)
    else:
        tgt = rng.integers(0, 256, size=(h, w), dtype=np.uint8)
        cur = rng.integers(0, 256, size=(h, w), dtype=np.uint8)
    ref = np.array(spec["poses"]["reference"])
    poses = ref.copy()
    poses[:, 0] -= off_c[:, 0]
    poses[:, 1] -= off_c[:, 1]
    poses[:, 5] -= off_c[:, 2]
    forces = np.array([[1.5, -0.4, -6.0, 0.02, -0.01, 0.003], [-1.2, 0.3, -5.5, -0.015, 0.012, -0.002]])
    if spec.get("target_ft"):  # the target capture's wrench after the current one, per arm
        forces = np.concatenate([forces, 0.9 * forces], axis=-1)
    return cur, tgt, poses, forces


def write(model_dir: str, sample=None) -> dict:
    """sample: optional (current u8 [H, W], target u8 [H, W], poses [2, 6], forces [2, 6], label [2, 6])
    from the validation split; otherwise synthetic inputs."""
    import onnxruntime as ort

    import definet

    net, spec, _cfg, use_ft = definet.load_checkpoint(model_dir)
    mask = None
    if "roi_mask_rle" in spec.get("preprocess", {}):
        h, w = spec["image"]["shape"][2:]
        mask = unrle(spec["preprocess"]["roi_mask_rle"], h, w)
    rng = np.random.default_rng(1234)
    label = None
    if sample is not None:
        cur, tgt, poses, forces, label = sample
        cur, tgt = np.ascontiguousarray(cur), np.ascontiguousarray(tgt)
    else:
        cur, tgt, poses, forces = _inputs(spec, rng)
    if mask is not None:  # the images as the camera path delivers them: ROI already applied
        cur, tgt = cur * mask, tgt * mask
    xc = definet.norm_images(cur[None], spec, mask)
    xt = definet.norm_images(tgt[None], spec, mask)
    xp = definet.norm_poses(poses[None], spec)
    xf = definet.norm_forces(forces[None], spec) if use_ft else None
    with torch.no_grad():
        fc = net.encoder(xc)
        ft = net.encoder(xt)
        y_torch = net.head(fc, ft, xp, xf).numpy()[0]
    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    enc = ort.InferenceSession(os.path.join(model_dir, "encoder.onnx"), so, providers=["CPUExecutionProvider"])
    head = ort.InferenceSession(os.path.join(model_dir, "head.onnx"), so, providers=["CPUExecutionProvider"])
    full = ort.InferenceSession(os.path.join(model_dir, "full.onnx"), so, providers=["CPUExecutionProvider"])
    f_cur = enc.run(None, {"image": xc.numpy()})[0]
    f_tgt = enc.run(None, {"image": xt.numpy()})[0]
    feeds = {"features_current": f_cur, "features_target": f_tgt, "poses": xp.numpy()}
    ffeeds = {"image_current": xc.numpy(), "image_target": xt.numpy(), "poses": xp.numpy()}
    if use_ft:
        feeds["forces"] = xf.numpy()
        ffeeds["forces"] = xf.numpy()
    y_ort = head.run(None, feeds)[0][0]
    y_full = full.run(None, ffeeds)[0][0]
    fdir = os.path.join(model_dir, "fixture")
    os.makedirs(fdir, exist_ok=True)
    Image.fromarray(cur).save(os.path.join(fdir, "current.png"))
    Image.fromarray(tgt).save(os.path.join(fdir, "target.png"))
    out = {
        "about": "inputs and reference outputs for perception/tests/parity.rs; written by training/fixture.py",
        "current": "current.png",
        "target": "target.png",
        "poses": poses.tolist(),
        "forces": forces.tolist(),
        "features_current_ort": f_cur[0].tolist(),
        "y_torch": y_torch.tolist(),
        "y_ort_split": y_ort.tolist(),
        "y_ort_full": y_full.tolist(),
        "delta_torch": definet.denorm_delta(y_torch, spec).tolist(),
        "delta_ort_split": definet.denorm_delta(y_ort, spec).tolist(),
        "label": None if label is None else np.asarray(label).tolist(),
        "max_abs_torch_vs_ort": float(np.abs(y_torch - y_ort).max()),
        "max_abs_split_vs_full": float(np.abs(y_ort - y_full).max()),
    }
    with open(os.path.join(fdir, "fixture.json"), "w") as f:
        json.dump(out, f, indent=1)
    print(f"fixture: torch vs ort {out['max_abs_torch_vs_ort']:.2e}, split vs full {out['max_abs_split_vs_full']:.2e}")
    return out


def unrle(runs: list[int], h: int, w: int) -> np.ndarray:
    flat = np.zeros(h * w, dtype=np.uint8)
    pos, val = 0, 0
    for r in runs:
        flat[pos : pos + r] = val
        pos += r
        val ^= 1
    return flat.reshape(h, w)


if __name__ == "__main__":
    write(sys.argv[1])
