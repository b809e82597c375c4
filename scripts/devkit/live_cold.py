"""Research helper (issue 13, dev-only): where the live step's time goes when samples arrive 1/60 s apart.

    .venv/bin/python -m scripts.devkit.live_cold [--samples 400]

Back to back the live step meets its budget; paced as a stream delivers samples it is several times slower
(``benchmark.py --only live``: ``paced_step_*``). This prints p50 / p99 (ms), back to back and paced, of:
the step's parts (streaming network, Kalman step, pelvis product, root step); onnxruntime's call alone with
each session option that might matter; the same three matrix products in numpy (the model's weights, read
with ``onnx``); and the whole step after a spinning wait instead of a sleep (is it the idle core?).
"""
from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse  # noqa: E402
import time  # noqa: E402
from typing import Callable  # noqa: E402

import numpy as np  # noqa: E402

from addon.core import rotations_fast as rf  # noqa: E402
from addon.core.grounding import RootStep  # noqa: E402
from addon.core.network import DEFAULT_MODEL, Model  # noqa: E402
from addon.live.estimator import NetworkEstimator  # noqa: E402
from scripts.devkit import synthetic  # noqa: E402

PACE_S = 1.0 / 60.0


def _wait(pace: str) -> None:
    if pace == "sleep":
        time.sleep(PACE_S)
    elif pace == "spin":
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < PACE_S:
            pass


def timed(parts: Callable[[int], list[float]], n: int, pace: str) -> np.ndarray:
    """``[n - 20, k]`` ms: ``parts(i)`` returns the k part times (s) of sample ``i``; the first 20 dropped."""
    rows = []
    for i in range(n):
        _wait(pace)
        rows.append(parts(i))
    return np.asarray(rows[20:]) * 1e3


def _pcts(ms: np.ndarray) -> str:
    return " ".join(f"{np.percentile(c, 50):.3f}/{np.percentile(c, 99):.3f}" for c in np.atleast_2d(ms.T))


def step_parts(model: Model, n: int) -> None:
    take = synthetic.walking_take(n / 60.0 + 2.0)
    s, v = take.sensors()
    for pace in ("none", "sleep", "spin"):
        est, root = NetworkEstimator(model, "kalman"), RootStep(take.offsets(), model.fps)

        def parts(i: int, est=est, root=root) -> list[float]:
            t0 = time.perf_counter()
            rel, var, ok = est._net.step(s[i], v[i])
            t1 = time.perf_counter()
            rel = est._smooth(rel, var, ok)
            t2 = time.perf_counter()
            q = rf.multiply_rows(s[i][0], rel)
            t3 = time.perf_counter()
            root.step(q, ok)
            t4 = time.perf_counter()
            return [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t4 - t0]

        print(f"step, pace {pace:5s}: network / Kalman / pelvis / root / whole (p50/p99 ms): {_pcts(timed(parts, n, pace))}")


def onnxruntime_options(n: int) -> None:
    import onnxruntime as ort

    x = np.random.default_rng(0).normal(size=(1, 39)).astype(np.float32)
    variants: dict[str, Callable] = {
        "default": lambda o: None,
        "no memory arena": lambda o: setattr(o, "enable_cpu_mem_arena", False),
        "no memory pattern": lambda o: setattr(o, "enable_mem_pattern", False),
        "basic graph optimisation": lambda o: setattr(o, "graph_optimization_level",
                                                      ort.GraphOptimizationLevel.ORT_ENABLE_BASIC),
        "no spinning": lambda o: o.add_session_config_entry("session.intra_op.allow_spinning", "0"),
        "denormals as zero": lambda o: o.add_session_config_entry("session.set_denormal_as_zero", "1"),
    }
    for name, change in variants.items():
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = opts.inter_op_num_threads = 1
        opts.log_severity_level = 3
        change(opts)
        sess = ort.InferenceSession(str(DEFAULT_MODEL), opts, providers=["CPUExecutionProvider"])
        names = [o.name for o in sess.get_outputs()]

        def call(i: int, sess=sess, names=names) -> list[float]:
            t0 = time.perf_counter()
            sess.run(names, {"features": x})
            return [time.perf_counter() - t0]

        print(f"onnxruntime, {name:24s}: back to back {_pcts(timed(call, n, 'none'))}, paced {_pcts(timed(call, n, 'sleep'))} ms")


def numpy_products(n: int) -> None:
    import onnx
    from onnx import numpy_helper

    graph = onnx.load(str(DEFAULT_MODEL)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in graph.initializer}
    layers = []
    for node in (nd for nd in graph.node if nd.op_type == "Gemm"):
        w = inits[node.input[1]]
        layers.append((np.ascontiguousarray(w.T) if any(a.name == "transB" and a.i for a in node.attribute) else w,
                       inits[node.input[2]]))
    x = np.random.default_rng(0).normal(size=(1, layers[0][0].shape[0])).astype(np.float32)
    size = sum(w.nbytes + b.nbytes for w, b in layers)

    def call(i: int) -> list[float]:
        t0 = time.perf_counter()
        h = x
        for k, (w, b) in enumerate(layers):
            h = h @ w + b
            if k < len(layers) - 1:
                h = np.maximum(h, 0.0)
        return [time.perf_counter() - t0]

    print(f"numpy, the {len(layers)} matrix products ({size / 1e6:.2f} MB of weights): back to back "
          f"{_pcts(timed(call, n, 'none'))}, paced {_pcts(timed(call, n, 'sleep'))} ms")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--samples", type=int, default=400)
    a = ap.parse_args(argv)
    step_parts(Model.load(), a.samples)
    onnxruntime_options(a.samples)
    numpy_products(a.samples)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
