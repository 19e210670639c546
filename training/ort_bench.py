"""onnxruntime side of `vservo bench infer`: the same model files, the same per-frame work, the same threads.

Per frame (target cached): normalise the u8 model-size image, run encoder.onnx on it, run head.onnx on
the current and cached target features, poses and forces. Full: full.onnx on both images. Prints one
JSON object: {"per_frame": {"p50_ms", "p99_ms", "mean_ms", "n"}, "full": {...}, "threads": N,
"onnxruntime": version}.

    .venv/bin/python training/ort_bench.py --model models/NAME --threads 2 --iters 500 --warmup 50
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np
import onnxruntime as ort


def stats(ts: list[float]) -> dict:
    a = np.array(ts) * 1e3
    return {"p50_ms": float(np.percentile(a, 50)), "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()), "n": len(ts)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--model", required=True)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--iters", type=int, default=500)
    ap.add_argument("--warmup", type=int, default=50)
    a = ap.parse_args()
    so = ort.SessionOptions()
    so.intra_op_num_threads = a.threads
    so.inter_op_num_threads = 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    prov = ["CPUExecutionProvider"]
    enc = ort.InferenceSession(os.path.join(a.model, "encoder.onnx"), so, providers=prov)
    head = ort.InferenceSession(os.path.join(a.model, "head.onnx"), so, providers=prov)
    full_path = os.path.join(a.model, "full.onnx")
    full = ort.InferenceSession(full_path, so, providers=prov) if os.path.exists(full_path) else None
    spec = json.loads(enc.get_modelmeta().custom_metadata_map["vservo.spec"])
    h, w = spec["image"]["shape"][2:]
    mean, std = spec["image"]["mean"], spec["image"]["std"]
    use_ft = spec["uses_force_torque"]
    rng = np.random.default_rng(0)
    cur_u8 = rng.integers(0, 256, size=(h, w), dtype=np.uint8)
    tgt = ((rng.integers(0, 256, size=(h, w)).astype(np.float32) / 255.0 - mean) / std).reshape(1, 1, h, w)
    poses = np.zeros((1, 2, 6), np.float32)
    forces = np.zeros((1, 2, 12 if spec.get("target_ft") else 6), np.float32)
    f_tgt = enc.run(None, {"image": tgt})[0]

    def per_frame():
        x = ((cur_u8.astype(np.float32) / 255.0 - mean) / std).reshape(1, 1, h, w)
        f = enc.run(None, {"image": x})[0]
        feeds = {"features_current": f, "features_target": f_tgt, "poses": poses}
        if use_ft:
            feeds["forces"] = forces
        return head.run(None, feeds)[0]

    def full_frame():
        x = ((cur_u8.astype(np.float32) / 255.0 - mean) / std).reshape(1, 1, h, w)
        feeds = {"image_current": x, "image_target": tgt, "poses": poses}
        if use_ft:
            feeds["forces"] = forces
        return full.run(None, feeds)[0]

    out = {"threads": a.threads, "onnxruntime": ort.__version__}
    for name, fn in (("per_frame", per_frame), ("full", full_frame if full is not None else None)):
        if fn is None:
            continue
        for _ in range(a.warmup):
            fn()
        ts = []
        for _ in range(a.iters):
            t0 = time.perf_counter()
            fn()
            ts.append(time.perf_counter() - t0)
        out[name] = stats(ts)
    print(json.dumps(out))


if __name__ == "__main__":
    main()
