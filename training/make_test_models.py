"""Builds the tiny ONNX fixtures of perception's tests with `onnx.helper` (no training involved).

    python training/make_test_models.py perception/tests/fixtures

- `sqrt/`: a contract-conforming model (8x8 image, 2 features) whose head outputs
  delta = sqrt(poses_normalised) + 0 * forces + sum(f_cur - f_tgt): finite for non-negative poses,
  NaN for a negative one. Tests the valid path, the non-finite-output path and the frame-size check.
- `wrong_shape/`: the same, but the head declares its `poses` input as [1, 12] instead of [1, 2, 6]:
  the start-up contract check must name `poses`, the expected and the actual shape.
- `target_ft/`: spec `target_ft`, the head's `forces` input [1, 2, 12] (per arm the current wrench,
  then the target capture's); its head outputs delta = forces[..., 6:] - forces[..., :6] (normalised)
  + 0 * poses + sum(f_cur - f_tgt): tests that each wrench reaches its slots.
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np
import onnx
from onnx import TensorProto, helper, numpy_helper

H = W = 8
FEAT = 2


def spec(role: str, target_ft: bool = False) -> str:
    mask = np.ones((H, W), dtype=np.uint8)
    mask[0, :] = 0  # top row masked
    runs = [W, H * W - W]
    s = {
        "contract": 1,
        "role": role,
        "image": {"shape": [1, 1, H, W], "mean": 0.0, "std": 1.0},
        "poses": {"reference": [[0.0] * 6, [0.0] * 6], "std": [[1.0] * 6, [1.0] * 6]},
        "forces": {"mean": [[0.0] * 6, [0.0] * 6], "std": [[1.0] * 6, [1.0] * 6]},
        "output": {"mean": [[0.0] * 6, [0.0] * 6], "std": [[2.0] * 6, [2.0] * 6]},
        "feature_dim": FEAT,
        "uses_force_torque": True,
        **({"target_ft": True} if target_ft else {}),
        "preprocess": {
            "source_width": 32,
            "source_height": 24,
            "crop": [4, 0, 24, 24],
            "output_width": W,
            "output_height": H,
            "mask_fill": 0,
            "roi_mask_rle": runs,
        },
    }
    return json.dumps(s)


def with_meta(model: onnx.ModelProto, role: str, target_ft: bool = False) -> onnx.ModelProto:
    for k, v in (("vservo.spec", spec(role, target_ft)), ("vservo.role", role), ("vservo.contract", "1")):
        e = model.metadata_props.add()
        e.key, e.value = k, v
    onnx.checker.check_model(model)
    return model


def encoder(target_ft: bool = False) -> onnx.ModelProto:
    w = numpy_helper.from_array(np.array([1.0, -0.5], dtype=np.float32).reshape(FEAT, 1, 1, 1), "w")
    nodes = [
        helper.make_node("Conv", ["image", "w"], ["c"]),
        helper.make_node("GlobalAveragePool", ["c"], ["g"]),
        helper.make_node("Flatten", ["g"], ["features"], axis=1),
    ]
    g = helper.make_graph(
        nodes,
        "encoder",
        [helper.make_tensor_value_info("image", TensorProto.FLOAT, [1, 1, H, W])],
        [helper.make_tensor_value_info("features", TensorProto.FLOAT, [1, FEAT])],
        [w],
    )
    return with_meta(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), "encoder", target_ft)


def head(poses_shape) -> onnx.ModelProto:
    shape = numpy_helper.from_array(np.array([1, 2, 6], dtype=np.int64), "shape")
    shape1 = numpy_helper.from_array(np.array([1, 1, 1], dtype=np.int64), "shape1")
    zero = numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero")
    nodes = [
        helper.make_node("Reshape", ["poses", "shape"], ["p"]),
        helper.make_node("Sqrt", ["p"], ["s"]),
        helper.make_node("Mul", ["forces", "zero"], ["f0"]),
        helper.make_node("Sub", ["features_current", "features_target"], ["fd"]),
        helper.make_node("ReduceSum", ["fd"], ["fs"], keepdims=1),
        helper.make_node("Reshape", ["fs", "shape1"], ["fs3"]),
        helper.make_node("Add", ["s", "f0"], ["a"]),
        helper.make_node("Add", ["a", "fs3"], ["delta"]),
    ]
    return head_model(nodes, [shape, shape1, zero], poses_shape, [1, 2, 6], False)


def head_model(nodes, consts, poses_shape, forces_shape, target_ft: bool) -> onnx.ModelProto:
    """The head graph of `nodes` with the contract's inputs (poses and forces as given) and output."""
    g = helper.make_graph(
        nodes,
        "head",
        [
            helper.make_tensor_value_info("features_current", TensorProto.FLOAT, [1, FEAT]),
            helper.make_tensor_value_info("features_target", TensorProto.FLOAT, [1, FEAT]),
            helper.make_tensor_value_info("poses", TensorProto.FLOAT, poses_shape),
            helper.make_tensor_value_info("forces", TensorProto.FLOAT, forces_shape),
        ],
        [helper.make_tensor_value_info("delta", TensorProto.FLOAT, [1, 2, 6])],
        consts,
    )
    return with_meta(helper.make_model(g, opset_imports=[helper.make_opsetid("", 17)]), "head", target_ft)


def head_target_ft() -> onnx.ModelProto:
    consts = [
        numpy_helper.from_array(np.array([0], dtype=np.int64), "s0"),
        numpy_helper.from_array(np.array([6], dtype=np.int64), "s6"),
        numpy_helper.from_array(np.array([12], dtype=np.int64), "s12"),
        numpy_helper.from_array(np.array([2], dtype=np.int64), "ax"),
        numpy_helper.from_array(np.array([1, 1, 1], dtype=np.int64), "shape1"),
        numpy_helper.from_array(np.array(0.0, dtype=np.float32), "zero"),
    ]
    nodes = [
        helper.make_node("Slice", ["forces", "s0", "s6", "ax"], ["cur"]),
        helper.make_node("Slice", ["forces", "s6", "s12", "ax"], ["tgt"]),
        helper.make_node("Sub", ["tgt", "cur"], ["d"]),
        helper.make_node("Mul", ["poses", "zero"], ["p0"]),
        helper.make_node("Sub", ["features_current", "features_target"], ["fd"]),
        helper.make_node("ReduceSum", ["fd"], ["fs"], keepdims=1),
        helper.make_node("Reshape", ["fs", "shape1"], ["fs3"]),
        helper.make_node("Add", ["d", "p0"], ["a"]),
        helper.make_node("Add", ["a", "fs3"], ["delta"]),
    ]
    return head_model(nodes, consts, [1, 2, 6], [1, 2, 12], True)


def main(out: str) -> None:
    for name, ps in (("sqrt", [1, 2, 6]), ("wrong_shape", [1, 12])):
        d = os.path.join(out, name)
        os.makedirs(d, exist_ok=True)
        onnx.save(encoder(), os.path.join(d, "encoder.onnx"))
        onnx.save(head(ps), os.path.join(d, "head.onnx"))
        print(f"wrote {d}")
    d = os.path.join(out, "target_ft")
    os.makedirs(d, exist_ok=True)
    onnx.save(encoder(True), os.path.join(d, "encoder.onnx"))
    onnx.save(head_target_ft(), os.path.join(d, "head.onnx"))
    print(f"wrote {d}")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "perception/tests/fixtures")
