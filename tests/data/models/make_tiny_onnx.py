#!/usr/bin/python3
"""Writes the tiny ONNX models used by the tests (Debian's python3-onnx; no download).

tiny_place_encoder.onnx: input "bev" [1,1,64,64] -> AveragePool 4x4 -> Flatten -> MatMul with a
fixed pseudo-random 256x32 matrix -> output "feature" [1,32]. Not a trained model: it exercises
the ONNX contract of core/place/learned_encoder.h.

tiny_change_detector.onnx: input "images" [1,6,H,W] (prior HSV + session HSV, float in [0,1]) ->
per-pixel |prior - session| summed over channels by a 1x1 convolution with weights
[+1,+1,+1,-1,-1,-1] followed by Abs -> output "change" [1,1,H,W]. Also not trained: a contract
test for the change detector's learned path.
"""
import random
import sys

import onnx
from onnx import TensorProto, helper


def place_encoder(path):
    rng = random.Random(42)
    w = [rng.uniform(-1.0, 1.0) for _ in range(256 * 32)]
    nodes = [
        helper.make_node("AveragePool", ["bev"], ["pooled"], kernel_shape=[4, 4], strides=[4, 4]),
        helper.make_node("Flatten", ["pooled"], ["flat"], axis=1),
        helper.make_node("MatMul", ["flat", "W"], ["feature"]),
    ]
    graph = helper.make_graph(
        nodes, "tiny_place_encoder",
        [helper.make_tensor_value_info("bev", TensorProto.FLOAT, [1, 1, 64, 64])],
        [helper.make_tensor_value_info("feature", TensorProto.FLOAT, [1, 32])],
        [helper.make_tensor("W", TensorProto.FLOAT, [256, 32], w)])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])
    model.ir_version = 6
    onnx.checker.check_model(model)
    onnx.save(model, path)


def change_detector(path):
    w = [1.0, 1.0, 1.0, -1.0, -1.0, -1.0]
    nodes = [
        helper.make_node("Conv", ["images", "W"], ["diff"], kernel_shape=[1, 1]),
        helper.make_node("Abs", ["diff"], ["change"]),
    ]
    graph = helper.make_graph(
        nodes, "tiny_change_detector",
        [helper.make_tensor_value_info("images", TensorProto.FLOAT, [1, 6, "H", "W"])],
        [helper.make_tensor_value_info("change", TensorProto.FLOAT, [1, 1, "H", "W"])],
        [helper.make_tensor("W", TensorProto.FLOAT, [1, 6, 1, 1], w)])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 11)])
    model.ir_version = 6
    onnx.checker.check_model(model)
    onnx.save(model, path)


if __name__ == "__main__":
    out = sys.argv[1] if len(sys.argv) > 1 else "."
    place_encoder(out + "/tiny_place_encoder.onnx")
    change_detector(out + "/tiny_change_detector.onnx")
