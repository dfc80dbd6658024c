"""The ONNX drift-predictor runtime: contract checks, normalisation, fallbacks, an LSTM."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from companion.core.features import FEATURE_NAMES, N_FEATURES
from companion.core.fusion import FusionCycle
from companion.core.predictor import META_NAMES, Boost, DriftPredictor
from companion.errors import ModelError
from companion.predictor import open_predictor
from shared.config import AiConfig, FusionConfig
from tests.companion.helpers import pose, site, stamp, true_range, two_head_onnx, update
from tools.bench.companion_cycle import contract_metadata, linear_onnx, lstm_onnx

W = 10
RAW = FusionConfig(ai=AiConfig(max_abs_z=0.0))  # the contract tests feed values far from any mean


def feats(k: int) -> list[float]:
    return [float(k + i) for i in range(N_FEATURES)]


@pytest.fixture(scope="module")
def lstm_model() -> bytes:
    return lstm_onnx()


def test_lstm_two_layers_32_16_loads_and_predicts(lstm_model: bytes, tmp_path: Path) -> None:
    import onnx

    m = onnx.load_from_string(lstm_model)
    lstms = [n for n in m.graph.node if n.op_type == "LSTM"]
    assert [next(a.i for a in n.attribute if a.name == "hidden_size") for n in lstms] == [32, 16]
    path = tmp_path / "drift_predictor.onnx"
    path.write_bytes(lstm_model)
    p = open_predictor(path, RAW)
    assert p.available and p.info is not None and p.info.names == FEATURE_NAMES
    rng = np.random.default_rng(0)
    out = [p.step(list(rng.normal(size=N_FEATURES))) for _ in range(W + 5)]
    assert all(b == out[0] for b in out[: W - 1]) and out[0].source == "fallback:short_history"
    assert out[0].value == 1.0
    assert all(b.source == "model" and 0.3 <= b.value <= 2.0 for b in out[W - 1 :])
    assert len({b.value for b in out[W - 1 :]}) > 1  # it does respond to its input


def test_normalisation_and_order_are_applied() -> None:
    rng = np.random.default_rng(1)
    coef = rng.normal(size=(W, N_FEATURES)).astype(np.float32) * 0.01
    mean = list(rng.normal(size=N_FEATURES))
    std = list(rng.uniform(0.5, 2.0, size=N_FEATURES))
    model = linear_onnx(coef, 1.0, metadata=contract_metadata(mean=mean, std=std))
    p = open_predictor(model, RAW)
    hist = [feats(k) for k in range(W + 3)]
    for f in hist:
        b = p.step(f)
    window = (np.array(hist[-W:]) - np.array(mean)) / np.array(std)  # newest row last
    expected = float((coef * window).sum() + 1.0)
    assert b.source == "model" and b.value == pytest.approx(expected, rel=1e-4)


def test_output_is_clipped() -> None:
    coef = np.zeros((W, N_FEATURES), np.float32)
    for bias, want in ((50.0, 2.0), (-3.0, 0.3), (1.2, 1.2)):
        p = open_predictor(linear_onnx(coef, bias), RAW)
        for k in range(W):
            b = p.step(feats(k))
        assert b.value == pytest.approx(want) and b.source == "model"


def test_nan_output_falls_back() -> None:
    p = open_predictor(linear_onnx(np.zeros((W, N_FEATURES), np.float32), math.nan), RAW)
    for k in range(W):
        b = p.step(feats(k))
    assert (b.value, b.source) == (1.0, "fallback:nan_output")


def test_nan_input_falls_back() -> None:
    p = open_predictor(linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.0), RAW)
    for k in range(W):
        p.push(feats(k))
    p.push([math.nan] * N_FEATURES)
    assert p.predict().source == "fallback:nan_input"


def test_inputs_far_outside_the_training_set_fall_back() -> None:
    model = linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.5)  # mean 0, std 1
    p = open_predictor(model)  # the default guard: 4 standard deviations
    for _ in range(W):
        p.push([0.5] * N_FEATURES)
    assert p.predict() == p.predict() and p.predict().source == "model"
    p.push([0.5] * (N_FEATURES - 1) + [4.5])  # one feature of the newest cycle out of range
    assert (p.predict().value, p.predict().source) == (1.0, "fallback:out_of_range")
    for _ in range(W - 1):
        p.push([0.5] * N_FEATURES)
    assert p.predict().source == "fallback:out_of_range"  # still inside the window
    p.push([0.5] * N_FEATURES)
    assert p.predict().value == pytest.approx(1.5)  # it left the window
    off = open_predictor(model, RAW)
    for _ in range(W):
        off.push([40.0] * N_FEATURES)
    assert off.predict().source == "model"


def test_a_dropout_is_not_out_of_range_but_a_low_confidence_is() -> None:
    # Confidences cluster near 1, so the "no usable range" marker (confidence 0) lies
    # ~5 standard deviations below the training mean; the model saw it in training.
    ci = FEATURE_NAMES.index("confidence")
    mean = [0.0] * N_FEATURES
    std = [1.0] * N_FEATURES
    mean[ci], std[ci] = 0.955, 0.194
    model = linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.5,
                        metadata=contract_metadata(mean=mean, std=std))
    p = open_predictor(model)

    def cycle(conf: float) -> list[float]:
        f = [0.5] * N_FEATURES
        f[ci] = conf
        return f

    for _ in range(W):
        p.push(cycle(0.95))
    assert p.predict().source == "model"
    p.push(cycle(0.0))  # a dropout: the model goes on
    assert p.predict().source == "model"
    p.push(cycle(0.1))  # a real confidence far below any in training: out of range
    assert p.predict().source == "fallback:out_of_range"
    for _ in range(W):
        p.push(cycle(0.0 if _ % 2 else 0.95))
    assert p.predict().source == "model"


def test_missing_model_falls_back(tmp_path: Path) -> None:
    p = open_predictor(tmp_path / "nope.onnx")
    assert not p.available
    for k in range(W + 1):
        b = p.step(feats(k))
    assert (b.value, b.source) == (1.0, "fallback:no_model")
    assert open_predictor(None).predict().source == "fallback:no_model"


def test_reset_and_bad_length() -> None:
    p = open_predictor(linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.0), RAW)
    for k in range(W):
        p.push(feats(k))
    p.reset()
    assert p.predict().source == "fallback:short_history"
    with pytest.raises(ValueError, match="features"):
        p.push([1.0, 2.0])


def _meta(**kw: object) -> dict[str, str]:
    return contract_metadata(**kw)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("meta", "match"),
    [
        (_meta(names=list(reversed(FEATURE_NAMES))), "names/order"),
        (_meta(names=[*FEATURE_NAMES[:-1], "heading"]), "heading"),
        (_meta(schema="uwb-carto-features/0"), "feature schema"),
        (_meta(window=5), "window 5"),
        (_meta(std=[1.0] * (N_FEATURES - 1) + [0.0]), "> 0"),
        (_meta(mean=[0.0] * 3), "list of 10 numbers"),
        ({k: v for k, v in _meta().items() if k != META_NAMES}, "lacks"),
        ({**_meta(), META_NAMES: "not json"}, "not JSON"),
    ],
)
def test_mismatched_metadata_is_a_model_error(meta: dict[str, str], match: str) -> None:
    model = lstm_onnx(metadata=meta)
    with pytest.raises(ModelError, match=match):
        open_predictor(model)


def test_lstm_with_wrong_feature_count_rejected() -> None:
    # metadata right, graph for 11 features: the input shape check catches it
    with pytest.raises(ModelError, match="input shape"):
        open_predictor(lstm_onnx(n_features=N_FEATURES + 1))


def test_wrong_output_size_rejected() -> None:
    with pytest.raises(ModelError, match="one value"):
        open_predictor(linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.0, output_width=3))


def test_wrong_window_in_config_rejected(lstm_model: bytes) -> None:
    with pytest.raises(ModelError, match=r"ai\.window"):
        open_predictor(lstm_model, FusionConfig(ai=AiConfig(window=8)))


def test_garbage_file_is_a_model_error(tmp_path: Path) -> None:
    p = tmp_path / "bad.onnx"
    p.write_bytes(b"\x00not a model")
    with pytest.raises(ModelError, match="cannot load"):
        open_predictor(p)


def test_metadata_is_json_lists() -> None:
    meta = contract_metadata()
    assert json.loads(meta[META_NAMES]) == list(FEATURE_NAMES)


def test_fusion_ai_mode_uses_model(lstm_model: bytes) -> None:
    s = site(ai={"max_abs_z": 0.0})  # the test model's statistics are not these features
    fc = FusionCycle(s, "ai", open_predictor(lstm_model, s.fusion))
    for k in range(12):
        x = 10.0 + 0.05 * k
        fc.on_ranges(update(stamp(k), {"B": true_range(s, "B", x, 1.27)}))
        out = fc.step(pose(k, x))
        if k < W - 1:
            assert out.status.ai_source == "fallback:short_history"
    assert out.status.ai_source == "model" and out.status.factors is not None
    assert 0.3 <= out.status.factors.ai_boost <= 2.0
    assert out.status.factors.ai_boost != 1.0


def test_fusion_rejects_predictor_with_other_window() -> None:
    from shared.errors import ConfigError

    p = open_predictor(None, FusionConfig(ai=AiConfig(window=8)))
    with pytest.raises(ConfigError, match=r"ai\.window"):
        FusionCycle(site(), "ai", p)


# ----------------------------------------------------------------- the refuse head
def _warm(p: DriftPredictor) -> None:
    for k in range(W):
        p.push(feats(k))


def test_one_output_model_has_no_refuse_head() -> None:
    p = open_predictor(linear_onnx(np.zeros((W, N_FEATURES), np.float32), 1.2), RAW)
    assert not p.has_refuse_head
    _warm(p)
    b = p.predict()
    assert (b.source, b.refuse) == ("model", None) and b.value == pytest.approx(1.2)


@pytest.mark.parametrize("double", [False, True])
@pytest.mark.parametrize(("raw", "want"), [(0.8, 0.8), (7.0, 1.0), (-2.0, 0.0)])
def test_refuse_output_is_read_and_clipped(double: bool, raw: float, want: float) -> None:
    p = open_predictor(two_head_onnx(1.5, raw, double=double), RAW)
    assert p.has_refuse_head
    assert p.predict() == Boost(1.0, "fallback:short_history")
    _warm(p)
    b = p.predict()
    assert b.source == "model" and b.value == pytest.approx(1.5)
    assert b.refuse == pytest.approx(want)


def test_refuse_is_none_on_every_fallback() -> None:
    p = open_predictor(two_head_onnx(1.5, 0.9), RAW)
    assert p.predict().refuse is None  # short history
    _warm(p)
    p.push([math.nan] * N_FEATURES)
    assert (p.predict().source, p.predict().refuse) == ("fallback:nan_input", None)
    guarded = open_predictor(two_head_onnx(1.5, 0.9))  # the default 4-sigma guard
    for _ in range(W):
        guarded.push([40.0] * N_FEATURES)
    assert guarded.predict() == Boost(1.0, "fallback:out_of_range", None)


def test_non_finite_refuse_falls_back_whole() -> None:
    # The safer choice (module docstring): no boost from a network that gave a NaN.
    p = open_predictor(two_head_onnx(1.5, math.nan), RAW)
    _warm(p)
    assert p.predict() == Boost(1.0, "fallback:nan_output", None)


@pytest.mark.parametrize(
    ("kw", "match"),
    [
        ({"name": "refuse_p"}, r"outputs \['ai_boost', 'refuse_p'\].*'refuse'"),
        ({"name": "ai_boost2"}, "recognised by its name"),
        ({"width": 2}, r"output 'refuse' has shape \(1, 2\), expected one value"),
    ],
)
def test_bad_second_output_is_a_model_error(kw: dict[str, object], match: str) -> None:
    with pytest.raises(ModelError, match=match):
        open_predictor(two_head_onnx(1.5, 0.2, **kw), RAW)  # type: ignore[arg-type]
