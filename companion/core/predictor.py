"""The drift predictor: ai_boost (and refuse) from the last features, through a model session.

Model I/O contract (what the training export must produce):

* **one input** named ``features``, element type float32, shape
  ``[batch, window, n_features]`` (``batch`` may be symbolic; the runtime always feeds
  1), where ``n_features == len(companion.core.features.FEATURE_NAMES)`` and ``window`` is the
  metadata window (``fusion.ai.window``, 10). Static dims must match these values.
  Row ``window − 1`` is the newest cycle. Values are **normalised by the runtime** with
  the metadata mean/std: ``(x − mean) / std`` per feature;
* **the first output**: float32 (or float64), one value, shape ``[1, 1]`` or ``[1]``:
  the raw ai_boost. The runtime clips it to ``[fusion.ai.boost_min, fusion.ai.boost_max]``
  (0.3..2.0); bake any range mapping (e.g. ``0.3 + 1.7 · sigmoid``) into the graph.
  Its name is free (the shipped model calls it ``ai_boost``);
* **an optional second output** named ``refuse`` (the head is recognised by that name):
  float32 (or float64), one value, shape ``[1, 1]`` or ``[1]``: the probability that the
  active anchor's current range is off by more than 0.3 m (NLOS), sigmoid baked into
  the graph. The runtime clips it to ``[0, 1]``; in ``ai`` mode a value above
  ``fusion.ai.refuse_above`` drops the zone anchor's landmark (``companion.core.fusion``,
  reason ``ai_refused``). A model with one output has no refuse head (``Boost.refuse``
  is None); a second output with another name, any third output, or a ``refuse`` that
  is not one float value is a ``ModelError``;
* **metadata** (``ModelProto.metadata_props``, string values):

  ======================== ==============================================================
  ``uwbcarto.feature_schema``  ``companion.core.features.FEATURE_SCHEMA``
  ``uwbcarto.feature_names``   JSON list of the feature names in input order; must equal
                               ``FEATURE_NAMES`` exactly
  ``uwbcarto.window``          window length as a decimal integer
  ``uwbcarto.norm_mean``       JSON list of ``n_features`` finite numbers
  ``uwbcarto.norm_std``        JSON list of ``n_features`` finite numbers > 0
  ======================== ==============================================================

Everything is checked at load, and one dry run on zeros checks the output sizes (both
outputs when the refuse head exists); any mismatch raises ``ModelError`` saying what
differs. A *missing* model file is not an
error: the predictor then returns 1.0 with ``source = "fallback:no_model"``, so the
``ai`` mode degrades to the ``uwb`` mode and says so. At run time a short history
(fewer than ``window`` vectors), a non-finite input or output, or a runtime failure also
give 1.0 with ``fallback:short_history``, ``fallback:nan_input``, ``fallback:nan_output``
or ``fallback:runtime_error``; so does an input window with a value farther than
``fusion.ai.max_abs_z`` training standard deviations from the training mean
(``fallback:out_of_range``, default 4; 0 turns it off): on generated corridors unlike the
training's (longer, anchors farther apart) the network's extrapolations made ``ai`` worse
than ``uwb`` (``tools/evaluate/RESULTS.md``, "Never worse"). A cycle without a fresh
usable range carries ``confidence = 0`` (``companion.core.features``): a marker the
training set holds too (a few per cent of its cycles), several deviations below the
mean only because confidences cluster near 1, so that one entry is not an extrapolation
and is left out of the check (otherwise every dropout would switch the model off for the
next ``window`` cycles). Every fallback has
``refuse = None``: nothing is refused without a usable prediction. Both outputs come
from one ``session.run``, and a non-finite value in *either* is ``fallback:nan_output``
(ai_boost 1.0, no refusal) rather than keeping the other head's value: the heads share
the network's state, so a NaN in one means the network is not to be trusted this cycle,
and the fallback shows in the status (``ai_source``) where a silently missing refusal
would not.

Pure: the model comes in as a ``ModelSession`` (what an ONNX Runtime ``InferenceSession``
offers); opening a file with ONNX Runtime is the shell's (``companion.predictor``:
``open_predictor``, ``load_predictor``, ``MODEL_PATH``), so the core never imports it.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Final, Protocol

import numpy as np
import numpy.typing as npt

from companion.core.features import FEATURE_NAMES, FEATURE_SCHEMA
from companion.core.weights import clip_ai_boost
from companion.errors import ModelError
from shared.config import FusionConfig

# The ``confidence`` column: 0 there marks a cycle without a usable range (not judged).
_CONFIDENCE: Final = FEATURE_NAMES.index("confidence")

_log = logging.getLogger(__name__)

INPUT_NAME: Final = "features"
REFUSE_NAME: Final = "refuse"
"""Name of the optional second output, the refuse head (module docstring)."""
META_SCHEMA: Final = "uwbcarto.feature_schema"
META_NAMES: Final = "uwbcarto.feature_names"
META_WINDOW: Final = "uwbcarto.window"
META_MEAN: Final = "uwbcarto.norm_mean"
META_STD: Final = "uwbcarto.norm_std"
META_KEYS: Final = (META_SCHEMA, META_NAMES, META_WINDOW, META_MEAN, META_STD)


@dataclass(frozen=True)
class Boost:
    """One prediction.

    Attributes:
        value: ai_boost, clipped (1.0 on fallback).
        source: ``model`` or ``fallback:<why>``.
        refuse: The refuse head's probability that the current range is bad, clipped to
            [0, 1]; None when the model has no refuse head and on every fallback.
    """

    value: float
    source: str
    refuse: float | None = None


@dataclass(frozen=True)
class ModelInfo:
    """What the model's metadata declares (checked against this runtime).

    Attributes:
        path: Where it was loaded from (``<bytes>`` for in-memory models).
        schema: Feature schema version.
        names: Feature names in input order.
        window: Window length.
        mean: Normalisation mean per feature.
        std: Normalisation std per feature.
    """

    path: str
    schema: str
    names: tuple[str, ...]
    window: int
    mean: tuple[float, ...]
    std: tuple[float, ...]


def _json_floats(meta: dict[str, str], key: str, n: int, where: str) -> tuple[float, ...]:
    try:
        values = json.loads(meta[key])
    except json.JSONDecodeError as err:
        raise ModelError(f"{where}: metadata {key} is not JSON: {err}") from err
    if (
        not isinstance(values, list)
        or len(values) != n
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in values)
    ):
        raise ModelError(f"{where}: metadata {key} must be a list of {n} numbers, got {values!r}")
    out = tuple(float(v) for v in values)
    if not all(math.isfinite(v) for v in out):
        raise ModelError(f"{where}: metadata {key} has non-finite values")
    return out


def check_metadata(meta: dict[str, str], window: int, where: str = "<model>") -> ModelInfo:
    """Validate a model's metadata against ``FEATURE_NAMES`` and the configured window.

    Args:
        meta: ``metadata_props`` as a dict.
        window: The window length the runtime is configured for (``fusion.ai.window``).
        where: Model name for messages.

    Raises:
        ModelError: a key is missing or any value disagrees, naming it.
    """
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise ModelError(
            f"{where}: metadata lacks {missing}; a drift predictor model must carry "
            f"{list(META_KEYS)} (see companion.core.predictor)"
        )
    schema = meta[META_SCHEMA]
    if schema != FEATURE_SCHEMA:
        raise ModelError(
            f"{where}: feature schema {schema!r}, this runtime computes {FEATURE_SCHEMA!r}"
        )
    try:
        names_raw = json.loads(meta[META_NAMES])
    except json.JSONDecodeError as err:
        raise ModelError(f"{where}: metadata {META_NAMES} is not JSON: {err}") from err
    if not isinstance(names_raw, list) or not all(isinstance(n, str) for n in names_raw):
        raise ModelError(f"{where}: metadata {META_NAMES} must be a JSON list of strings")
    names = tuple(names_raw)
    if names != FEATURE_NAMES:
        diff = [
            f"#{i}: model {m!r} vs runtime {r!r}"
            for i, (m, r) in enumerate(zip(names, FEATURE_NAMES, strict=False))
            if m != r
        ]
        raise ModelError(
            f"{where}: feature names/order differ from the runtime's "
            f"({len(names)} vs {len(FEATURE_NAMES)} features; {'; '.join(diff) or 'length'})"
        )
    try:
        win = int(meta[META_WINDOW])
    except ValueError as err:
        raise ModelError(f"{where}: metadata {META_WINDOW} is not an integer") from err
    if win != window:
        raise ModelError(f"{where}: model window {win}, fusion.ai.window is {window}")
    n = len(FEATURE_NAMES)
    mean = _json_floats(meta, META_MEAN, n, where)
    std = _json_floats(meta, META_STD, n, where)
    if not all(s > 0 for s in std):
        raise ModelError(f"{where}: metadata {META_STD} must be > 0 for every feature")
    return ModelInfo(where, schema, names, win, mean, std)


class ModelSession(Protocol):
    """What the predictor needs of a loaded model (an ONNX Runtime ``InferenceSession``)."""

    def get_modelmeta(self) -> Any:
        """The model's metadata (``custom_metadata_map``: the ``META_KEYS``)."""
        ...

    def get_inputs(self) -> Any:
        """The graph inputs (``name``, ``type``, ``shape`` each)."""
        ...

    def get_outputs(self) -> Any:
        """The graph outputs (``name``, ``type`` each)."""
        ...

    def run(self, output_names: list[str], input_feed: dict[str, Any]) -> Any:
        """The named outputs for one input feed."""
        ...


class DriftPredictor:
    """ai_boost from a model over the last ``window`` feature vectors."""

    def __init__(
        self,
        session: ModelSession | None = None,
        cfg: FusionConfig | None = None,
        *,
        where: str = "<model>",
        fallback_reason: str = "no_model",
    ) -> None:
        """Check the model against the contract (or enter fallback without one).

        Args:
            session: The loaded model, or None for no model (fallback).
            cfg: Fusion tuning (window, ai_boost clip); defaults to ``FusionConfig()``.
            where: The model's name for messages (its path).
            fallback_reason: Why there is no model (``fallback:<reason>`` in the status).

        Raises:
            ModelError: the model breaks the contract (module docstring).
        """
        self._cfg = cfg or FusionConfig()
        self._window = self._cfg.ai.window
        self._n = len(FEATURE_NAMES)
        self._hist: npt.NDArray[np.float32] = np.zeros((self._window, self._n), np.float32)
        self._buf: npt.NDArray[np.float32] = np.zeros((1, self._window, self._n), np.float32)
        # Rows of the window whose cycle had no usable range (raw confidence 0).
        self._absent: npt.NDArray[np.bool_] = np.zeros(self._window, np.bool_)
        self._count = 0
        self._session: Any = None
        self._outputs: list[str] = []
        self.info: ModelInfo | None = None
        self.fallback_reason: str | None = None
        self._mean: npt.NDArray[np.float32] = np.zeros(self._n, np.float32)
        self._inv_std: npt.NDArray[np.float32] = np.ones(self._n, np.float32)
        if session is None:
            self.fallback_reason = fallback_reason
            return
        self._check(session, where)

    def _check(self, sess: ModelSession, where: str) -> None:
        meta = dict(sess.get_modelmeta().custom_metadata_map)
        info = check_metadata(meta, self._window, where)

        inputs = sess.get_inputs()
        if len(inputs) != 1 or inputs[0].name != INPUT_NAME:
            got = [i.name for i in inputs]
            raise ModelError(f"{where}: expected exactly one input {INPUT_NAME!r}, got {got}")
        inp = inputs[0]
        if inp.type != "tensor(float)":
            raise ModelError(f"{where}: input {INPUT_NAME!r} is {inp.type}, expected float32")
        shape = list(inp.shape)
        want = [1, self._window, self._n]
        # Symbolic dims (strings/None) are allowed; static ones must match the contract.
        if len(shape) != 3 or any(
            isinstance(d, int) and d != w for d, w in zip(shape, want, strict=True)
        ):
            raise ModelError(
                f"{where}: input shape {shape}, expected [1, {self._window}, {self._n}]"
            )
        outputs = sess.get_outputs()
        floats = ("tensor(float)", "tensor(double)")
        if not outputs or outputs[0].type not in floats:
            raise ModelError(f"{where}: the first output must be a float tensor")
        if len(outputs) > 2 or (len(outputs) == 2 and outputs[1].name != REFUSE_NAME):
            got = [o.name for o in outputs]
            raise ModelError(
                f"{where}: outputs {got}; expected ai_boost alone or ai_boost and "
                f"{REFUSE_NAME!r} (the refuse head is recognised by its name)"
            )
        if len(outputs) == 2 and outputs[1].type not in floats:
            raise ModelError(
                f"{where}: output {REFUSE_NAME!r} is {outputs[1].type}, expected a float tensor"
            )
        names = [o.name for o in outputs]
        try:
            dry = sess.run(names, {INPUT_NAME: self._buf})
        except Exception as err:
            raise ModelError(f"{where}: dry run on zeros failed: {err}") from err
        for name, value in zip(names, dry, strict=True):
            if np.asarray(value).size != 1:
                raise ModelError(
                    f"{where}: output {name!r} has shape {np.asarray(value).shape}, "
                    "expected one value ([1, 1] or [1])"
                )
        self._session = sess
        self._outputs = names
        self.info = info
        self._mean = np.asarray(info.mean, np.float32)
        self._inv_std = (1.0 / np.asarray(info.std, np.float64)).astype(np.float32)
        _log.info(
            "drift predictor loaded from %s (window %d%s)", where, self._window,
            ", refuse head" if self.has_refuse_head else "",
        )

    @property
    def available(self) -> bool:
        """Whether a model is loaded."""
        return self._session is not None

    @property
    def has_refuse_head(self) -> bool:
        """Whether the loaded model has the ``refuse`` output."""
        return len(self._outputs) == 2

    @property
    def window(self) -> int:
        """Feature vectors per prediction."""
        return self._window

    def reset(self) -> None:
        """Forget the history (a new run)."""
        self._count = 0
        self._hist[:] = 0.0
        self._absent[:] = False

    def push(self, features: Sequence[float]) -> None:
        """Append one cycle's feature vector (``FEATURE_NAMES`` order).

        Raises:
            ValueError: wrong length.
        """
        if len(features) != self._n:
            raise ValueError(f"expected {self._n} features, got {len(features)}")
        h = self._hist
        h[:-1] = h[1:]
        h[-1] = (np.asarray(features, np.float32) - self._mean) * self._inv_std
        a = self._absent
        a[:-1] = a[1:]
        a[-1] = features[_CONFIDENCE] == 0.0
        self._count += 1

    def predict(self) -> Boost:
        """ai_boost from the current history (1.0 with the reason when it cannot)."""
        if self._session is None:
            return Boost(1.0, "fallback:" + (self.fallback_reason or "no_model"))
        if self._count < self._window:
            return Boost(1.0, "fallback:short_history")
        if not np.isfinite(self._hist).all():
            return Boost(1.0, "fallback:nan_input")
        zmax = self._cfg.ai.max_abs_z
        if zmax > 0.0 and self._max_abs_z() > zmax:
            # An input far outside the training set (a corridor longer than any it saw,
            # anchors farther apart): the network's answer there is an extrapolation,
            # worse than ai_boost = 1 on corridors unlike the training's.
            return Boost(1.0, "fallback:out_of_range")
        self._buf[0] = self._hist
        try:
            outs = self._session.run(self._outputs, {INPUT_NAME: self._buf})
        except Exception as err:  # never let a runtime hiccup kill the 20 Hz loop
            _log.warning("drift predictor run failed: %s", err)
            return Boost(1.0, "fallback:runtime_error")
        value = float(np.asarray(outs[0]).reshape(-1)[0])
        refuse = float(np.asarray(outs[1]).reshape(-1)[0]) if len(outs) > 1 else None
        if not math.isfinite(value) or (refuse is not None and not math.isfinite(refuse)):
            # Either head non-finite: the whole prediction is untrusted (module docstring).
            return Boost(1.0, "fallback:nan_output")
        return Boost(
            clip_ai_boost(value, self._cfg.ai.boost_min, self._cfg.ai.boost_max), "model",
            None if refuse is None else min(max(refuse, 0.0), 1.0),
        )

    def _max_abs_z(self) -> float:
        """Largest |normalised input| of the window, absent-range markers left out."""
        z = np.abs(self._hist)
        if self._absent.any():
            z[self._absent, _CONFIDENCE] = 0.0
        return float(z.max())

    def step(self, features: Sequence[float]) -> Boost:
        """``push`` then ``predict``."""
        self.push(features)
        return self.predict()
