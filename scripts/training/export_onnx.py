"""Write a trained MLP as an ONNX graph: features → (x − mean)/std → Gemm/Relu … → pose (+ log_var)."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def export(path: Path, net, mean: np.ndarray, std: np.ndarray, var_head: tuple[np.ndarray, np.ndarray] | None,
           doc: str = "") -> None:
    """Save the network to ``path`` (written to a temporary name, then renamed)."""
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    inits = [numpy_helper.from_array(mean.astype(np.float32), "x_mean"),
             numpy_helper.from_array(std.astype(np.float32), "x_std")]
    nodes = [helper.make_node("Sub", ["features", "x_mean"], ["x_c"]),
             helper.make_node("Div", ["x_c", "x_std"], ["h0"])]
    h = "h0"
    last_hidden = h
    for i, (w, b) in enumerate(zip(net.W, net.b)):
        inits += [numpy_helper.from_array(w.astype(np.float32), f"W{i}"), numpy_helper.from_array(b.astype(np.float32), f"b{i}")]
        out = "pose" if i == len(net.W) - 1 else f"a{i + 1}"
        nodes.append(helper.make_node("Gemm", [h, f"W{i}", f"b{i}"], [out if i == len(net.W) - 1 else f"z{i + 1}"]))
        if i < len(net.W) - 1:
            nodes.append(helper.make_node("Relu", [f"z{i + 1}"], [out]))
            last_hidden = out
        h = out
    outputs = [helper.make_tensor_value_info("pose", TensorProto.FLOAT, ["N", int(net.W[-1].shape[1])])]
    if var_head is not None:
        wv, bv = var_head
        inits += [numpy_helper.from_array(wv.astype(np.float32), "Wv"), numpy_helper.from_array(bv.astype(np.float32), "bv")]
        nodes.append(helper.make_node("Gemm", [last_hidden, "Wv", "bv"], ["log_var"]))
        outputs.append(helper.make_tensor_value_info("log_var", TensorProto.FLOAT, ["N", int(wv.shape[1])]))
    graph = helper.make_graph(nodes, "sparsepose", [helper.make_tensor_value_info("features", TensorProto.FLOAT, ["N", int(mean.shape[0])])],
                              outputs, inits)
    model = helper.make_model(graph, producer_name="sparsepose-train", opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    model.doc_string = doc
    onnx.checker.check_model(model)
    tmp = Path(str(path) + ".tmp")
    tmp.write_bytes(model.SerializeToString())
    tmp.replace(path)
