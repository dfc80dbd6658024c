"""Benchmark of the companion's fusion cycle with the ONNX LSTM in the loop, vs PyTorch eager.

Measures (one core, after warm-up):

* ``cycle``: one ``FusionCycle.step`` in ``ai`` mode (zone, selection, drift, features,
  the ONNX LSTM, weight, landmark, status) on a simulated out-and-back drive with
  ranges at the pose rate; p50 and p99;
* ``cycle_uwb``: the same drive in ``uwb`` mode (everything but the model);
* ``onnx_step``: one ``InferenceSession.run`` of the LSTM on a [1, 10, n] window;
* ``torch_eager_step``: the *same* LSTM (the ONNX graph is built from the torch module's
  weights and checked to give the same output) run by PyTorch eager under
  ``torch.inference_mode()`` with one thread, if torch is installed.

Uses ``companion/models/drift_predictor.onnx`` when it exists, otherwise builds a
two-layer LSTM (32 and 16 units, Gemm + sigmoid scaled to [0.3, 2]) that follows the
runtime's contract (``companion.core.predictor``). The builders here are also used by the
tests to make models in-test.

Wall-clock percentiles are the headline figures; on a shared machine the p99 is set by
preemption from other processes, so the per-cycle CPU time of this thread is printed (and
``cycle_p99_cpu_ms`` reported) beside it, with the load average.

Run: ``.venv/bin/python tools/bench/companion_cycle.py [--cycles N]``. The last line is
a JSON object with units in its key names.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

if __package__ in (None, ""):  # run as a script: make the repo importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from companion.core.features import FEATURE_NAMES, FEATURE_SCHEMA
from companion.core.predictor import (
    INPUT_NAME,
    META_MEAN,
    META_NAMES,
    META_SCHEMA,
    META_STD,
    META_WINDOW,
)
from companion.predictor import MODEL_PATH

# ONNX LSTM gate order is (i, o, f, c); torch's is (i, f, g, o).
_TORCH_TO_ONNX_GATES = (0, 3, 1, 2)


def contract_metadata(
    names: Sequence[str] = FEATURE_NAMES,
    window: int = 10,
    mean: Sequence[float] | None = None,
    std: Sequence[float] | None = None,
    schema: str = FEATURE_SCHEMA,
) -> dict[str, str]:
    """The metadata_props a model must carry (defaults: identity normalisation)."""
    n = len(names)
    return {
        META_SCHEMA: schema,
        META_NAMES: json.dumps(list(names)),
        META_WINDOW: str(window),
        META_MEAN: json.dumps(list(mean) if mean is not None else [0.0] * n),
        META_STD: json.dumps(list(std) if std is not None else [1.0] * n),
    }


def _finish(graph: Any, metadata: Mapping[str, str] | None, opset: int) -> bytes:
    import onnx
    from onnx import helper

    model = helper.make_model(
        graph, opset_imports=[helper.make_opsetid("", opset)], producer_name="uwb-carto-bench"
    )
    model.ir_version = min(model.ir_version, 9)
    if metadata:
        helper.set_model_props(model, dict(metadata))
    onnx.checker.check_model(model)
    return bytes(model.SerializeToString())


def random_lstm_weights(
    n_features: int, hidden: tuple[int, int] = (32, 16), seed: int = 0
) -> dict[str, np.ndarray]:
    """Random ONNX-layout weights for ``lstm_onnx`` (uniform like torch's init)."""
    rng = np.random.default_rng(seed)
    h1, h2 = hidden

    def u(shape: tuple[int, ...], h: int) -> np.ndarray:
        k = 1.0 / math.sqrt(h)
        return rng.uniform(-k, k, shape).astype(np.float32)

    return {
        "W1": u((1, 4 * h1, n_features), h1),
        "R1": u((1, 4 * h1, h1), h1),
        "B1": u((1, 8 * h1), h1),
        "W2": u((1, 4 * h2, h1), h2),
        "R2": u((1, 4 * h2, h2), h2),
        "B2": u((1, 8 * h2), h2),
        "Wd": u((h2, 1), h2),
        "bd": u((1,), h2),
    }


def lstm_onnx(
    n_features: int = len(FEATURE_NAMES),
    window: int = 10,
    hidden: tuple[int, int] = (32, 16),
    weights: Mapping[str, np.ndarray] | None = None,
    metadata: Mapping[str, str] | None = None,
    seed: int = 0,
    opset: int = 17,
) -> bytes:
    """A two-layer LSTM drift predictor as ONNX bytes, following the runtime contract.

    ``features [batch, window, n]`` → Transpose → LSTM(h1) → LSTM(h2) → last hidden state →
    Gemm → sigmoid → ``0.3 + 1.7·s`` → ``ai_boost [batch, 1]``.

    Args:
        n_features: Features per step.
        window: Steps per input.
        hidden: Units of the two LSTM layers.
        weights: ONNX-layout weights (see ``random_lstm_weights``); random when None.
        metadata: metadata_props; ``contract_metadata(window=window)`` when None.
        seed: Seed of the random weights.
        opset: ONNX opset.
    """
    from onnx import TensorProto, helper, numpy_helper

    h1, h2 = hidden
    w = dict(weights) if weights is not None else random_lstm_weights(n_features, hidden, seed)
    inits = [numpy_helper.from_array(np.asarray(v, np.float32), k) for k, v in w.items()]
    inits += [
        numpy_helper.from_array(np.array([1], np.int64), "ax1"),
        numpy_helper.from_array(np.array([0], np.int64), "ax0"),
        numpy_helper.from_array(np.array([1.7], np.float32), "scale"),
        numpy_helper.from_array(np.array([0.3], np.float32), "offset"),
    ]
    nodes = [
        helper.make_node("Transpose", [INPUT_NAME], ["xt"], perm=[1, 0, 2]),
        helper.make_node("LSTM", ["xt", "W1", "R1", "B1"], ["y1"], hidden_size=h1),
        helper.make_node("Squeeze", ["y1", "ax1"], ["y1s"]),
        helper.make_node("LSTM", ["y1s", "W2", "R2", "B2"], ["", "h2"], hidden_size=h2),
        helper.make_node("Squeeze", ["h2", "ax0"], ["h2s"]),
        helper.make_node("Gemm", ["h2s", "Wd", "bd"], ["logit"]),
        helper.make_node("Sigmoid", ["logit"], ["sig"]),
        helper.make_node("Mul", ["sig", "scale"], ["scaled"]),
        helper.make_node("Add", ["scaled", "offset"], ["ai_boost"]),
    ]
    graph = helper.make_graph(
        nodes,
        "drift_predictor_lstm",
        [
            helper.make_tensor_value_info(
                INPUT_NAME, TensorProto.FLOAT, ["batch", window, n_features]
            )
        ],
        [helper.make_tensor_value_info("ai_boost", TensorProto.FLOAT, ["batch", 1])],
        inits,
    )
    meta = contract_metadata(window=window) if metadata is None else metadata
    return _finish(graph, meta, opset)


def linear_onnx(
    coef: np.ndarray,
    bias: float,
    metadata: Mapping[str, str] | None = None,
    input_shape: Sequence[int | str] | None = None,
    output_width: int = 1,
) -> bytes:
    """``ai_boost = coef · flatten(features) + bias``: a model whose output is checkable.

    Args:
        coef: Coefficients of shape ``[window, n_features]``.
        bias: Added to the output (NaN makes a NaN-output model).
        metadata: metadata_props; the contract's for ``coef``'s window when None.
        input_shape: Declared input shape (default ``[1, window, n]``).
        output_width: Output columns (1 per the contract; other values break it).
    """
    from onnx import TensorProto, helper, numpy_helper

    window, n = coef.shape
    shape = list(input_shape) if input_shape is not None else [1, window, n]
    flat = int(np.prod([d for d in shape[1:] if isinstance(d, int)]))
    wmat = np.zeros((flat, output_width), np.float32)
    wmat[: coef.size, 0] = coef.reshape(-1)
    inits = [
        numpy_helper.from_array(np.array([1, -1], np.int64), "shape"),
        numpy_helper.from_array(wmat, "W"),
        numpy_helper.from_array(np.full((output_width,), bias, np.float32), "b"),
    ]
    nodes = [
        helper.make_node("Reshape", [INPUT_NAME, "shape"], ["flat"]),
        helper.make_node("Gemm", ["flat", "W", "b"], ["ai_boost"]),
    ]
    graph = helper.make_graph(
        nodes,
        "drift_predictor_linear",
        [helper.make_tensor_value_info(INPUT_NAME, TensorProto.FLOAT, shape)],
        [helper.make_tensor_value_info("ai_boost", TensorProto.FLOAT, [1, output_width])],
        inits,
    )
    meta = contract_metadata(window=window) if metadata is None else metadata
    return _finish(graph, meta, 17)


# ----------------------------------------------------------------------------- torch
def torch_lstm(n_features: int, hidden: tuple[int, int] = (32, 16), seed: int = 0) -> Any:
    """The same architecture as ``lstm_onnx`` as a torch module (eval mode)."""
    import torch
    from torch import nn

    class DriftLSTM(nn.Module):  # type: ignore[misc]
        def __init__(self) -> None:
            super().__init__()
            self.l1 = nn.LSTM(n_features, hidden[0], batch_first=True)
            self.l2 = nn.LSTM(hidden[0], hidden[1], batch_first=True)
            self.head = nn.Linear(hidden[1], 1)

        def forward(self, x: Any) -> Any:
            y, _ = self.l1(x)
            _, (h, _) = self.l2(y)
            return 0.3 + 1.7 * torch.sigmoid(self.head(h[-1]))

    torch.manual_seed(seed)
    return DriftLSTM().eval()


def onnx_weights_from_torch(module: Any) -> dict[str, np.ndarray]:
    """ONNX-layout LSTM weights from a ``torch_lstm`` module (gate reorder i,f,g,o → i,o,f,c)."""

    def gates(t: Any, h: int) -> np.ndarray:
        a = t.detach().numpy().astype(np.float32)
        return np.concatenate([a[g * h : (g + 1) * h] for g in _TORCH_TO_ONNX_GATES])

    out: dict[str, np.ndarray] = {}
    for i, layer in ((1, module.l1), (2, module.l2)):
        h = layer.hidden_size
        out[f"W{i}"] = gates(layer.weight_ih_l0, h)[None]
        out[f"R{i}"] = gates(layer.weight_hh_l0, h)[None]
        out[f"B{i}"] = np.concatenate([gates(layer.bias_ih_l0, h), gates(layer.bias_hh_l0, h)])[
            None
        ]
    out["Wd"] = module.head.weight.detach().numpy().astype(np.float32).T.copy()
    out["bd"] = module.head.bias.detach().numpy().astype(np.float32).copy()
    return out


# ----------------------------------------------------------------------------- bench
def _percentile(xs: Sequence[float], q: float) -> float:
    s = sorted(xs)
    return s[min(len(s) - 1, max(0, math.ceil(q / 100.0 * len(s)) - 1))]


def _drive_inputs(site: Any, n: int) -> list[tuple[Any, Any]]:
    """Poses and range updates of an out-and-back drive at 20 Hz (deterministic)."""
    from companion.core.fusion import Pose2D
    from shared.records import SCHEMA_VERSION, AnchorRange, RangeUpdate

    rng = np.random.default_rng(1)
    length = site.corridor.length_m
    t0 = 1_700_000_000_000_000_000
    out = []
    for k in range(n):
        phase = (k * 0.05) % (2 * length)  # 1 m/s out and back
        x = phase if phase < length else 2 * length - phase
        yaw = 0.0 if phase < length else math.pi
        t = t0 + k * 50_000_000
        ranges = []
        for a in site.anchors:
            d = math.sqrt((a.x - x) ** 2 + (a.y - 1.27) ** 2 + (a.z - site.robot.tag_height_m) ** 2)
            mm = round((d + rng.normal(0.0, 0.05)) * 1000)
            ranges.append(AnchorRange(a.device_id or a.id, mm, mm, 950))
        upd = RangeUpdate(SCHEMA_VERSION, t - 5_000_000, k, tuple(ranges))
        out.append((Pose2D(t, x, 1.27, yaw), upd))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=20000, help="timed fusion cycles")
    ap.add_argument("--steps", type=int, default=5000, help="timed single model steps")
    args = ap.parse_args(argv)

    import onnxruntime as ort

    from companion.core.fusion import FusionCycle
    from companion.predictor import load_predictor
    from shared.config import load_site

    site = load_site(Path(__file__).resolve().parents[2] / "deploy" / "site.example.toml")
    n = len(FEATURE_NAMES)
    window = site.fusion.ai.window

    torch_mod = None
    try:
        import torch

        torch.set_num_threads(1)
        torch_mod = torch_lstm(n)
    except ImportError:
        torch = None  # type: ignore[assignment]

    with tempfile.TemporaryDirectory() as tmp:
        if MODEL_PATH.is_file():
            model_path = MODEL_PATH
            print(f"model: shipped {MODEL_PATH.name}")
        else:
            model_path = Path(tmp) / "lstm.onnx"
            w = onnx_weights_from_torch(torch_mod) if torch_mod is not None else None
            model_path.write_bytes(lstm_onnx(n, window, weights=w))
            print("model: built in-bench LSTM 32/16 (no shipped model yet)"
                  + (" from the torch module's weights" if w is not None else ""))

        # --- full cycle
        pred = load_predictor(site.fusion, model_path)
        fc = FusionCycle(site, "ai", pred)
        inputs = _drive_inputs(site, args.cycles + 200)
        sources: dict[str, int] = {}
        lat: list[float] = []
        cpu: list[float] = []
        perf = time.perf_counter_ns
        thread = time.thread_time_ns
        for i, (pose, upd) in enumerate(inputs):
            fc.on_ranges(upd)
            c_a = thread()
            t_a = perf()
            out = fc.step(pose)
            t_b = perf()
            c_b = thread()
            if i >= 200:
                lat.append((t_b - t_a) / 1e6)
                cpu.append((c_b - c_a) / 1e6)
                sources[out.status.ai_source] = sources.get(out.status.ai_source, 0) + 1
        cycle_p50 = statistics.median(lat)
        cycle_p99 = _percentile(lat, 99.0)
        cpu_p99 = _percentile(cpu, 99.0)

        # The same drive in ``uwb`` mode: the fusion without the model, side by side.
        fu = FusionCycle(site, "uwb", None)
        lat_uwb: list[float] = []
        for i, (pose, upd) in enumerate(inputs):
            fu.on_ranges(upd)
            t_a = perf()
            fu.step(pose)
            t_b = perf()
            if i >= 200:
                lat_uwb.append((t_b - t_a) / 1e6)
        uwb_p50 = statistics.median(lat_uwb)
        uwb_p99 = _percentile(lat_uwb, 99.0)
        print(f"cycle (ai mode, ONNX in the loop): wall p50 {cycle_p50 * 1e3:.1f} us, "
              f"p99 {cycle_p99 * 1e3:.1f} us over {len(lat)} cycles; ai_source {sources}")
        print(f"cycle (uwb mode, no model): wall p50 {uwb_p50 * 1e3:.1f} us, "
              f"p99 {uwb_p99 * 1e3:.1f} us")
        print(f"cycle CPU time (this thread only, excludes preemption by other processes): "
              f"p50 {statistics.median(cpu) * 1e3:.1f} us, p99 {cpu_p99 * 1e3:.1f} us; "
              f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")

        # --- one ONNX step: the shipped model, and (for the torch comparison) an
        # in-bench LSTM of the same shape whose weights the torch module shares.
        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        x = np.random.default_rng(2).normal(size=(1, window, n)).astype(np.float32)

        def onnx_steps(path: Path) -> tuple[list[float], Any]:
            sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
            out_name = sess.get_outputs()[0].name
            for _ in range(200):
                sess.run([out_name], {INPUT_NAME: x})
            times = []
            y = None
            for _ in range(args.steps):
                t_a = perf()
                y = sess.run([out_name], {INPUT_NAME: x})[0]
                times.append((perf() - t_a) / 1e3)
            return times, y

        onnx_t, y_onnx = onnx_steps(model_path)
        onnx_p50 = statistics.median(onnx_t)
        print(f"onnx step ({model_path.name}): p50 {onnx_p50:.1f} us, "
              f"p99 {_percentile(onnx_t, 99.0):.1f} us")
        twin_p50 = onnx_p50
        if torch_mod is not None and model_path == MODEL_PATH:
            twin_path = Path(tmp) / "twin.onnx"
            twin_path.write_bytes(lstm_onnx(n, window, weights=onnx_weights_from_torch(torch_mod)))
            twin_t, y_onnx = onnx_steps(twin_path)
            twin_p50 = statistics.median(twin_t)
            print(f"onnx step (in-bench twin of the torch LSTM): p50 {twin_p50:.1f} us")

    torch_p50: float | None = None
    ratio: float | None = None
    if torch_mod is not None and torch is not None:
        xt = torch.from_numpy(x)
        with torch.inference_mode():
            y_torch = torch_mod(xt).numpy()
            diff = float(np.max(np.abs(y_torch.reshape(-1) - np.asarray(y_onnx).reshape(-1))))
            print(f"torch vs onnx output: max |diff| {diff:.2e} (same LSTM)")
            if diff > 1e-4:
                print("error: the torch module and the ONNX graph disagree", file=sys.stderr)
                return 1
            for _ in range(200):
                torch_mod(xt)
            tt = []
            for _ in range(args.steps):
                t_a = perf()
                torch_mod(xt)
                tt.append((perf() - t_a) / 1e3)
        torch_p50 = statistics.median(tt)
        ratio = torch_p50 / twin_p50
        print(f"torch eager step: p50 {torch_p50:.1f} us, p99 {_percentile(tt, 99.0):.1f} us "
              f"-> torch/onnx {ratio:.1f}x")
    else:
        print("torch not installed: no eager comparison")

    targets = {
        "cycle_p50<=0.1ms": cycle_p50 <= 0.1,
        "cycle_p99<=1ms": cycle_p99 <= 1.0,
        "onnx_step<=50us": onnx_p50 <= 50.0,
        "torch/onnx>=5x": ratio is not None and ratio >= 5.0,
    }
    print("targets: " + ", ".join(f"{k} {'ok' if v else 'MISSED'}" for k, v in targets.items()))
    print(json.dumps({
        "cycle_p50_ms": round(cycle_p50, 4),
        "cycle_p99_ms": round(cycle_p99, 4),
        "cycle_uwb_p50_ms": round(uwb_p50, 4),
        "cycle_uwb_p99_ms": round(uwb_p99, 4),
        "onnx_step_p50_us": round(onnx_p50, 2),
        "torch_eager_step_p50_us": None if torch_p50 is None else round(torch_p50, 2),
        "torch_eager_over_onnx_x": None if ratio is None else round(ratio, 2),
        "cycle_p99_cpu_ms": round(cpu_p99, 4),
        "loadavg_1min": round(os.getloadavg()[0], 2),
    }))
    return 0


if __name__ == "__main__":
    from tools.boundary import run_main

    raise SystemExit(run_main("python -m tools.bench.companion_cycle", main))
