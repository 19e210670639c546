"""onnxruntime side of `vservo bench infer`: the same model files, the same per-frame work, the same threads.

Per frame (target cached): normalise the u8 model-size image, run encoder.onnx on it, run head.onnx on
the current and cached target features, poses and forces. Full: full.onnx on both images. Prints one
JSON object: {"per_frame": {"p50_ms", "p99_ms", "mean_ms", "n"}, "full": {...}, "threads": N,
"onnxruntime": version}; with --profile also "ops": [{"graph", "op", "nodes", "mean_us"}], onnxruntime's
own profiler's kernel times per operator kind of the encoder and the head (profiled sessions of their
own, after the timed runs, so profiling does not slow the figures above).

    .venv/bin/python training/ort_bench.py --model models/NAME --threads 2 --iters 500 --warmup 50
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import tempfile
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
    ap.add_argument("--profile", action="store_true")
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

    def x_of(u8):
        return ((u8.astype(np.float32) / 255.0 - mean) / std).reshape(1, 1, h, w)

    def per_frame():
        x = x_of(cur_u8)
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
    if a.profile:
        out["ops"] = profile(a, so, prov, {"encoder": {"image": x_of(cur_u8)}, "head": None}, f_tgt, poses, forces, use_ft)
    print(json.dumps(out))


def profile(a, so, prov, feeds, f_tgt, poses, forces, use_ft) -> list:
    """Kernel time per operator kind of encoder.onnx and head.onnx, from onnxruntime's profiler."""
    ops = []
    with tempfile.TemporaryDirectory() as tmp:
        enc_so = ort.SessionOptions()
        enc_so.intra_op_num_threads = so.intra_op_num_threads
        enc_so.inter_op_num_threads = 1
        enc_so.execution_mode = so.execution_mode
        enc_so.graph_optimization_level = so.graph_optimization_level
        enc_so.enable_profiling = True
        sessions = {}
        for graph in ("encoder", "head"):
            enc_so.profile_file_prefix = os.path.join(tmp, graph)
            sessions[graph] = ort.InferenceSession(os.path.join(a.model, graph + ".onnx"), enc_so, providers=prov)
        f = sessions["encoder"].run(None, feeds["encoder"])[0]
        head_feeds = {"features_current": f, "features_target": f_tgt, "poses": poses}
        if use_ft:
            head_feeds["forces"] = forces
        all_feeds = {"encoder": feeds["encoder"], "head": head_feeds}
        warm = a.iters // 10 + 1
        for graph, sess in sessions.items():
            for _ in range(warm + a.iters):
                sess.run(None, all_feeds[graph])
            events = json.load(open(sess.end_profiling()))
            per_node: dict = collections.defaultdict(list)
            for e in events:
                if e.get("cat") == "Node" and e["name"].endswith("_kernel_time"):
                    per_node[(e["args"]["op_name"], e["name"])].append(e["dur"])
            by_op: dict = collections.defaultdict(lambda: [0, 0.0])
            for (op, _), durs in per_node.items():
                timed = durs[warm:] or durs
                by_op[op][0] += 1
                by_op[op][1] += sum(timed) / len(timed)
            for op, (nodes, us) in by_op.items():
                ops.append({"graph": graph, "op": op, "nodes": nodes, "mean_us": us})
    ops.sort(key=lambda o: (o["graph"], -o["mean_us"]))
    return ops


if __name__ == "__main__":
    main()
