"""Run an exported tuner policy with onnxruntime — no torch, no Stable-Baselines3.

:func:`agents.export.export_onnx` writes two files:

- ``<stem>.onnx``: the deterministic actor graph, input ``"obs"`` float32 (batch, obs_dim), output
  ``"action"`` float32 (batch, act_dim) — the *raw* action: the Gaussian mean for PPO/A2C (may
  exceed [−1, 1]), tanh-squashed for SAC/TD3. The graph holds neither the observation
  normalisation nor the clipping nor the gain mapping.
- ``<stem>.json`` (schema ``surftrack-onnx-policy/1``): everything around the graph —

  ``onnx`` {file, sha256, opset, input, output}; ``algo``; ``observation`` {shape, dtype};
  ``action`` {shape, low, high, raw_output}; ``normalization`` {enabled, mean, var, epsilon,
  clip_obs (null = none)} (VecNormalize ``obs_rms``); ``postprocess`` {clip: [−1, 1]}; ``tuning`` {mode,
  limits, base_gains}; ``env_kwargs`` (training's); ``tuner_env_kwargs`` (what an env running the
  policy must use); ``profile`` {name, sha256} (export target); ``source`` {model_sha256,
  export_command, …}.

  A **recurrent** policy (sb3-contrib's RecurrentPPO, an LSTM) has schema
  ``surftrack-onnx-policy/2``: the same document plus ``recurrent`` {kind ("lstm"),
  state_inputs, state_outputs (the graph's extra inputs and outputs, in order: h, c),
  state_shapes ([n_layers, hidden] each; the graph's tensors are (n_layers, batch, hidden)),
  reset ("zeros": the state at the start of each run), advance ("decision": one graph call per
  decision)}. A ``/2`` document with ``recurrent: null`` is a feed-forward policy; the exporter
  still writes ``/1`` for those, so an older reader reads every feed-forward export.

:class:`OnnxPolicy` applies, per observation: obs_n = clip((obs − mean)/√(var + epsilon),
−clip_obs, clip_obs) (float64 arithmetic, then float32, as SB3's VecNormalize), the graph, clip to
[−1, 1], and :class:`~surftrack_env.tuning.TuningSpace` (mode, limits, base gains) for the gains.
A recurrent policy keeps its state between calls: :meth:`OnnxPolicy.reset` zeroes it (the
tuner's ``reset`` at each episode start, the driver's gain source at the start of each run),
and every :meth:`OnnxPolicy.predict` / ``__call__`` — one decision — advances it once.

This module must not import torch (directly or through what it imports): a cell PC needs only
numpy and onnxruntime. A test checks ``sys.modules`` in a fresh interpreter.
"""

from __future__ import annotations

import functools
import hashlib
import logging
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..common.files import sha256_file
from ..common.jsonio import json_field, read_json
from ..controller import ControllerGains
from ..observation import (
    LEGACY_OBS_VERSION,
    ObservationError,
    check_observation_version,
)
from ..tuning import ACTION_MODES, TuningSpace, recorded_limits

log = logging.getLogger(__name__)

__all__ = [
    "RECURRENT_SIDECAR_SCHEMA",
    "SIDECAR_SCHEMA",
    "SIDECAR_SCHEMAS",
    "ObsNormalization",
    "OnnxPolicy",
    "OnnxPolicyError",
    "OnnxPolicyTuner",
    "RecurrentState",
    "parse_sidecar",
    "sha256_file",
]

SIDECAR_SCHEMA = "surftrack-onnx-policy/1"
#: the schema of a policy with a state (``recurrent``); it reads a feed-forward one too
RECURRENT_SIDECAR_SCHEMA = "surftrack-onnx-policy/2"
#: every schema this reader understands
SIDECAR_SCHEMAS: tuple[str, ...] = (SIDECAR_SCHEMA, RECURRENT_SIDECAR_SCHEMA)
#: the state's names in an exported recurrent graph (an LSTM's hidden and cell state)
STATE_INPUT_NAMES: tuple[str, ...] = ("state_h", "state_c")
STATE_OUTPUT_NAMES: tuple[str, ...] = ("state_h_out", "state_c_out")
INPUT_NAME = "obs"
OUTPUT_NAME = "action"
MIN_OPSET = 17


class OnnxPolicyError(ValueError):
    """An exported policy (graph or sidecar) is invalid or does not fit the env it runs on.

    Attributes:
        field: the offending sidecar field (``"normalization.var"``) or ``"onnx"``/``"obs"``.
    """

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


@dataclass(frozen=True, eq=False)
class ObsNormalization:
    """VecNormalize's observation transform: clip((obs − mean)/√(var + epsilon), ±clip_obs).

    Attributes:
        mean, var: running mean and variance per observation entry (float64, var ≥ 0).
        epsilon: added to var (> 0).
        clip_obs: symmetric clip of the normalised observation (> 0).
    """

    mean: np.ndarray
    var: np.ndarray
    epsilon: float
    clip_obs: float

    def apply(self, obs: np.ndarray) -> np.ndarray:
        """Normalise ``obs`` (…, obs_dim) → float32 (same arithmetic as SB3's VecNormalize)."""
        z = (np.asarray(obs) - self.mean) / np.sqrt(self.var + self.epsilon)
        return np.clip(z, -self.clip_obs, self.clip_obs).astype(np.float32)


@dataclass(frozen=True)
class RecurrentState:
    """The state a recurrent graph carries from one decision to the next (sidecar ``recurrent``).

    Attributes:
        kind: what the state is (``"lstm"``: hidden and cell state), for reports.
        inputs, outputs: the graph's state inputs and outputs, in the same order.
        shapes: (n_layers, hidden) of each; the graph's tensor is (n_layers, batch, hidden).
    """

    kind: str
    inputs: tuple[str, ...]
    outputs: tuple[str, ...]
    shapes: tuple[tuple[int, int], ...]

    def zeros(self, batch: int = 1) -> list[np.ndarray]:
        """The state at the start of a run: zeros (float32), ``batch`` sequences."""
        return [np.zeros((n, int(batch), h), dtype=np.float32) for n, h in self.shapes]

    def describe(self) -> dict[str, Any]:
        """JSON-able, for the driver's log header."""
        return {
            "kind": self.kind,
            "state_inputs": list(self.inputs),
            "state_outputs": list(self.outputs),
            "state_shapes": [list(s) for s in self.shapes],
        }


# ---------------------------------------------------------------------------------------------
# sidecar validation
# ---------------------------------------------------------------------------------------------


def _get(d: Any, key: str, types: type | tuple[type, ...], where: str) -> Any:
    return json_field(d, key, types, where, OnnxPolicyError, "re-export the policy")


def _vector(d: dict, key: str, n: int, where: str) -> np.ndarray:
    name = f"{where}.{key}"
    v = _get(d, key, list, where)
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise OnnxPolicyError(name, "must be a list of numbers") from None
    if a.shape != (n,):
        raise OnnxPolicyError(name, f"must have {n} entries (the obs/action size), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise OnnxPolicyError(name, f"entry {int(np.argmax(~np.isfinite(a)))} is NaN/inf")
    return a


def _shape(d: dict, where: str) -> tuple[int, ...]:
    s = _get(d, "shape", list, where)
    if len(s) != 1 or not all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in s):
        raise OnnxPolicyError(f"{where}.shape", f"must be [n] with n ≥ 1 (a flat Box), got {s}")
    return tuple(s)


def parse_sidecar(doc: Any) -> dict[str, Any]:
    """Validate a sidecar document; returns the parsed parts (:class:`OnnxPolicyError` on error)."""
    if not isinstance(doc, dict):
        raise OnnxPolicyError("(document)", "must be a JSON object")
    schema = _get(doc, "schema", str, "")
    if schema not in SIDECAR_SCHEMAS:
        raise OnnxPolicyError(
            "schema",
            f"is {schema!r}; this reader understands {', '.join(map(repr, SIDECAR_SCHEMAS))} — "
            "re-export",
        )
    recurrent = _recurrent(doc, schema)
    onnx_doc = _get(doc, "onnx", dict, "")
    _get(onnx_doc, "file", str, "onnx")
    sha = _get(onnx_doc, "sha256", str, "onnx")
    if len(sha) != 64:
        raise OnnxPolicyError("onnx.sha256", f"must be 64 hex digits, got {sha!r}")
    opset = _get(onnx_doc, "opset", int, "onnx")
    if opset < MIN_OPSET:
        raise OnnxPolicyError("onnx.opset", f"must be ≥ {MIN_OPSET}, got {opset}")
    for key, want in (("input", INPUT_NAME), ("output", OUTPUT_NAME)):
        if _get(onnx_doc, key, str, "onnx") != want:
            raise OnnxPolicyError(f"onnx.{key}", f"must be {want!r}")
    obs_shape = _shape(_get(doc, "observation", dict, ""), "observation")
    act_doc = _get(doc, "action", dict, "")
    act_shape = _shape(act_doc, "action")
    low = _vector(act_doc, "low", act_shape[0], "action")
    high = _vector(act_doc, "high", act_shape[0], "action")
    if not (np.all(low == -1.0) and np.all(high == 1.0)):
        raise OnnxPolicyError(
            "action.low", f"SurfTrack actions live in [-1, 1]; got low {low}, high {high}"
        )
    norm_doc = _get(doc, "normalization", dict, "")
    norm = None
    if _get(norm_doc, "enabled", bool, "normalization"):
        n = obs_shape[0]
        mean = _vector(norm_doc, "mean", n, "normalization")
        var = _vector(norm_doc, "var", n, "normalization")
        if (var < 0).any():
            raise OnnxPolicyError("normalization.var", "variances must be ≥ 0")
        eps = float(_get(norm_doc, "epsilon", (int, float), "normalization"))
        clip_v = _get(norm_doc, "clip_obs", (int, float, type(None)), "normalization")
        clip = math.inf if clip_v is None else float(clip_v)  # null: no clipping
        if not (math.isfinite(eps) and eps > 0):
            raise OnnxPolicyError("normalization.epsilon", f"must be > 0, got {eps}")
        if not (clip > 0):  # inf allowed (no clipping)
            raise OnnxPolicyError("normalization.clip_obs", f"must be > 0, got {clip}")
        norm = ObsNormalization(mean, var, eps, clip)
    post = _get(doc, "postprocess", dict, "")
    clip_a = _get(post, "clip", list, "postprocess")
    if clip_a != [-1.0, 1.0]:
        raise OnnxPolicyError("postprocess.clip", f"must be [-1.0, 1.0], got {clip_a}")
    tun = _get(doc, "tuning", dict, "")
    mode = _get(tun, "mode", str, "tuning")
    if mode not in ACTION_MODES:
        raise OnnxPolicyError("tuning.mode", f"must be one of {ACTION_MODES}, got {mode!r}")
    try:
        limits = recorded_limits(_get(tun, "limits", dict, "tuning"))  # missing: the legacy
    except (TypeError, ValueError) as exc:
        raise OnnxPolicyError("tuning.limits", str(exc)) from None
    bd = _get(tun, "base_gains", dict, "tuning")
    try:
        base = ControllerGains(
            0.0,
            *(float(_get(bd, g, (int, float), "tuning.base_gains")) for g in ("kp", "ki", "kd")),
        )
    except ValueError as exc:
        raise OnnxPolicyError("tuning.base_gains", str(exc)) from None
    tuning = TuningSpace(mode, base, limits)
    if tuning.dim != act_shape[0]:
        raise OnnxPolicyError(
            "action.shape",
            f"mode {mode!r} has {tuning.dim} action entries, sidecar says {act_shape}",
        )
    env_kwargs = _get(doc, "env_kwargs", dict, "")
    if env_kwargs.get("action_mode", mode) != mode:
        raise OnnxPolicyError(
            "env_kwargs.action_mode", f"{env_kwargs['action_mode']!r} differs from tuning.mode"
        )
    tuner_kw = _get(doc, "tuner_env_kwargs", dict, "")
    # a sidecar written before observation versions existed is a version-1 policy
    try:
        check_observation_version(tuner_kw.setdefault("observation_version", LEGACY_OBS_VERSION))
    except ObservationError as exc:
        raise OnnxPolicyError("tuner_env_kwargs.observation_version", str(exc)) from None
    for k in ("profile", "action_mode"):
        if k in tuner_kw:
            raise OnnxPolicyError(
                f"tuner_env_kwargs.{k}", "is chosen by the evaluation, not by the policy; remove it"
            )
    return {
        "onnx_file": onnx_doc["file"],
        "onnx_sha256": sha,
        "obs_shape": obs_shape,
        "act_shape": act_shape,
        "normalization": norm,
        "tuning": tuning,
        "env_kwargs": env_kwargs,
        "tuner_env_kwargs": tuner_kw,
        "recurrent": recurrent,
    }


def _names(d: dict, key: str) -> tuple[str, ...]:
    v = _get(d, key, list, "recurrent")
    if not v or not all(isinstance(x, str) and x for x in v) or len(set(v)) != len(v):
        raise OnnxPolicyError(f"recurrent.{key}", f"must be distinct non-empty names, got {v!r}")
    return tuple(v)


def _recurrent(doc: dict, schema: str) -> RecurrentState | None:
    """The sidecar's ``recurrent`` block: none in ``/1``; an object or null in ``/2``."""
    if schema == SIDECAR_SCHEMA:
        if doc.get("recurrent") is not None:
            raise OnnxPolicyError(
                "recurrent",
                f"a {SIDECAR_SCHEMA!r} policy has no state; a recurrent policy is "
                f"{RECURRENT_SIDECAR_SCHEMA!r} — re-export",
            )
        return None
    if "recurrent" not in doc:
        raise OnnxPolicyError(
            "recurrent", f"missing: a {schema!r} sidecar says whether the graph has a state"
        )
    rec = _get(doc, "recurrent", (dict, type(None)), "")
    if rec is None:
        return None
    kind = _get(rec, "kind", str, "recurrent")
    ins, outs = _names(rec, "state_inputs"), _names(rec, "state_outputs")
    if len(ins) != len(outs):
        raise OnnxPolicyError(
            "recurrent.state_outputs", f"{len(outs)} outputs for {len(ins)} state inputs"
        )
    if {INPUT_NAME, OUTPUT_NAME} & (set(ins) | set(outs)):
        raise OnnxPolicyError(
            "recurrent.state_inputs", f"must not reuse {INPUT_NAME!r} or {OUTPUT_NAME!r}"
        )
    shapes = _get(rec, "state_shapes", list, "recurrent")
    ok = len(shapes) == len(ins) and all(
        isinstance(s, list)
        and len(s) == 2
        and all(isinstance(v, int) and not isinstance(v, bool) and v > 0 for v in s)
        for s in shapes
    )
    if not ok:
        raise OnnxPolicyError(
            "recurrent.state_shapes",
            f"must be one [n_layers, hidden] (positive integers) per state input, got {shapes!r}",
        )
    for key, want in (("reset", "zeros"), ("advance", "decision")):
        got = _get(rec, key, str, "recurrent")
        if got != want:
            raise OnnxPolicyError(
                f"recurrent.{key}", f"must be {want!r} (what this reader does), got {got!r}"
            )
    return RecurrentState(kind, ins, outs, tuple((int(a), int(b)) for a, b in shapes))


# ---------------------------------------------------------------------------------------------
# the policy
# ---------------------------------------------------------------------------------------------


class OnnxPolicy:
    """An exported policy: sidecar normalisation → ONNX graph → clip → gains.

    Build with :meth:`load`. ``intra_op_threads`` = 1 by default: the actor is a small MLP, and a
    control PC should not spin a thread pool for it.

    Attributes:
        obs_shape, act_shape: as in the sidecar.
        tuning: the action ↔ gains mapping of the training env.
        normalization: the observation transform (``None`` when the model used none).
        env_kwargs: the training env kwargs (as in config.yml).
        tuner_env_kwargs: the subset the policy needs in any env it runs in (what its actions
            and observations mean: decision interval, tuning limits, initial ε).
        recurrent: the state a recurrent graph carries (``None``: a feed-forward policy).
        sidecar: the sidecar document as read.
    """

    def __init__(self, onnx_path: str | Path, sidecar: dict[str, Any], intra_op_threads: int = 1):
        import onnxruntime as ort

        self.path = Path(onnx_path)
        parsed = parse_sidecar(sidecar)
        self.sidecar = sidecar
        self.obs_shape: tuple[int, ...] = parsed["obs_shape"]
        self.act_shape: tuple[int, ...] = parsed["act_shape"]
        self.normalization: ObsNormalization | None = parsed["normalization"]
        self.tuning: TuningSpace = parsed["tuning"]
        self.env_kwargs: dict[str, Any] = parsed["env_kwargs"]
        self.tuner_env_kwargs: dict[str, Any] = parsed["tuner_env_kwargs"]
        self.recurrent: RecurrentState | None = parsed["recurrent"]
        self.action_mode: str = self.tuning.mode
        self._state: list[np.ndarray] = self.recurrent.zeros() if self.recurrent else []
        try:
            data = self.path.read_bytes()
        except OSError as exc:
            raise OnnxPolicyError("onnx.file", f"cannot read {self.path}: {exc}") from None
        digest = hashlib.sha256(data).hexdigest()
        if digest != parsed["onnx_sha256"]:
            raise OnnxPolicyError(
                "onnx.sha256",
                f"{self.path.name} has sha256 {digest[:12]}…, the sidecar expects "
                f"{parsed['onnx_sha256'][:12]}…; the graph and sidecar are from different exports",
            )
        opts = ort.SessionOptions()
        opts.intra_op_num_threads = int(intra_op_threads)
        opts.inter_op_num_threads = 1
        try:
            self._session = ort.InferenceSession(data, opts, providers=["CPUExecutionProvider"])
        except Exception as exc:  # onnxruntime raises its own exception types
            raise OnnxPolicyError(
                "onnx.file", f"onnxruntime cannot load {self.path}: {exc}"
            ) from None
        self._check_graph()

    def _check_graph(self) -> None:
        ins, outs = self._session.get_inputs(), self._session.get_outputs()
        rec = self.recurrent
        want_in = [INPUT_NAME, *(rec.inputs if rec else ())]
        want_out = [OUTPUT_NAME, *(rec.outputs if rec else ())]
        if [i.name for i in ins] != want_in or [o.name for o in outs] != want_out:
            hint = (
                "the sidecar's recurrent block names the state inputs and outputs"
                if rec
                else "a graph with a state needs a surftrack-onnx-policy/2 sidecar with recurrent"
            )
            raise OnnxPolicyError(
                "onnx",
                f"graph must have inputs {want_in} and outputs {want_out}, has "
                f"{[i.name for i in ins]} → {[o.name for o in outs]} ({hint}); graph and "
                "sidecar are from different exports — re-export",
            )
        if rec is not None:
            for port, (n_layers, hidden) in [
                *zip(ins[1:], rec.shapes, strict=True),
                *zip(outs[1:], rec.shapes, strict=True),
            ]:
                dims = port.shape
                bad = len(dims) != 3 or any(
                    isinstance(dims[d], int) and dims[d] != w
                    for d, w in ((0, n_layers), (2, hidden))
                )
                if port.type != "tensor(float)" or bad:
                    raise OnnxPolicyError(
                        "recurrent.state_shapes",
                        f"graph {port.name} is {port.type} {dims}, the sidecar says float32 "
                        f"({n_layers}, batch, {hidden})",
                    )
        for port, want, what in (
            (ins[0], self.obs_shape, "observation"),
            (outs[0], self.act_shape, "action"),
        ):
            if port.type != "tensor(float)":
                raise OnnxPolicyError("onnx", f"{port.name} must be float32, is {port.type}")
            dims = port.shape
            if len(dims) != 2 or (isinstance(dims[1], int) and dims[1] != want[0]):
                raise OnnxPolicyError(
                    f"{what}.shape",
                    f"graph {port.name} has shape {dims}, the sidecar says (batch, {want[0]})",
                )

    @classmethod
    def load(
        cls, path: str | Path, sidecar: str | Path | None = None, intra_op_threads: int = 1
    ) -> OnnxPolicy:
        """Load ``path`` (.onnx) with its sidecar (default: same stem, ``.json``).

        Raises:
            OnnxPolicyError: ``onnx.file`` when ``path`` is no file (checked first, so that a
                missing policy is reported as a missing ONNX file, not as its missing sidecar);
                ``(sidecar)`` when the sidecar cannot be read; a field of either that is invalid.
        """
        path = Path(path)
        if not path.is_file():
            what = "is a folder, not" if path.is_dir() else "does not exist: no"
            raise OnnxPolicyError(
                "onnx.file",
                f"{path} {what} ONNX policy file (surftrack-export writes policy.onnx beside "
                "its sidecar policy.json)",
            )
        side = Path(sidecar) if sidecar is not None else path.with_suffix(".json")
        doc = read_json(side, functools.partial(OnnxPolicyError, "(sidecar)"))
        try:
            return cls(path, doc, intra_op_threads=intra_op_threads)
        except OnnxPolicyError as exc:
            raise OnnxPolicyError(exc.field, f"{exc.detail} (in {side})") from None

    # -- inference -------------------------------------------------------------------------------

    def _batch(self, obs: np.ndarray) -> np.ndarray:
        o = np.asarray(obs)
        n = self.obs_shape[0]
        if o.ndim == 1:
            o = o[None, :]
        if o.ndim != 2 or o.shape[1] != n:
            raise OnnxPolicyError(
                "obs", f"expected shape ({n},) or (batch, {n}), got {np.asarray(obs).shape}"
            )
        if not np.all(np.isfinite(o)):
            raise OnnxPolicyError("obs", "observation contains NaN/inf")
        return o

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        """Observation(s) → the network input (float32, normalised when the model was)."""
        o = self._batch(obs)
        if self.normalization is None:
            return o.astype(np.float32)
        return self.normalization.apply(o)

    # -- the state of a recurrent policy -------------------------------------------------------

    def reset(self) -> None:
        """The start of a run: a recurrent policy's state back to zeros (a feed-forward one has
        none)."""
        if self.recurrent is not None:
            self._state = self.recurrent.zeros()

    @property
    def state(self) -> list[np.ndarray]:
        """A copy of the current state (each (n_layers, 1, hidden); empty: feed-forward)."""
        return [s.copy() for s in self._state]

    def step(
        self, obs: np.ndarray, state: list[np.ndarray] | None = None
    ) -> tuple[np.ndarray, list[np.ndarray]]:
        """One decision of each of a batch of sequences, without touching the policy's own
        state: (raw action (batch, act_dim), the next state). ``state`` default: zeros (the
        start of a run); a feed-forward policy takes and returns ``[]``.

        Raises:
            OnnxPolicyError: ``obs`` of the wrong shape or not finite, or a state of the wrong
                number or shape of tensors.
        """
        x = self.normalize(obs)
        rec = self.recurrent
        if rec is None:
            return self._session.run([OUTPUT_NAME], {INPUT_NAME: x})[0], []
        if state is None:
            state = rec.zeros(len(x))
        want = [(n, len(x), h) for n, h in rec.shapes]
        got = [tuple(np.shape(s)) for s in state]
        if got != want:
            raise OnnxPolicyError(
                "recurrent.state_shapes", f"state of shapes {got}, the graph takes {want}"
            )
        feed = {INPUT_NAME: x}
        feed.update(
            {n: np.asarray(s, dtype=np.float32) for n, s in zip(rec.inputs, state, strict=True)}
        )
        out = self._session.run([OUTPUT_NAME, *rec.outputs], feed)
        return out[0], list(out[1:])

    def raw_action(self, obs: np.ndarray) -> np.ndarray:
        """The graph's output for raw observation(s): (batch, act_dim), before clipping.

        A recurrent policy decides on one observation from its own state and advances it (one
        call = one decision; :meth:`reset` at the start of a run)."""
        if self.recurrent is None:
            return self.step(obs)[0]
        if len(self._batch(obs)) != 1:
            raise OnnxPolicyError(
                "obs",
                "a recurrent policy decides one observation at a time from its own state; "
                "use step(obs, state) for a batch of sequences",
            )
        raw, self._state = self.step(obs, self._state)
        return raw

    def predict(self, obs: np.ndarray) -> np.ndarray:
        """Action(s) in [−1, 1] for raw observation(s): (act_dim,) for one, (batch, act_dim)
        (a recurrent policy: one observation, advancing its state, see :meth:`raw_action`)."""
        a = np.clip(self.raw_action(obs), -1.0, 1.0)
        return a[0] if np.asarray(obs).ndim == 1 else a

    def gains(self, action: np.ndarray) -> ControllerGains:
        """Controller gains of one action in [−1, 1] (the sidecar's :class:`TuningSpace`)."""
        return self.tuning.gains(action)

    def __call__(self, obs: np.ndarray) -> tuple[np.ndarray, ControllerGains]:
        """One raw observation → (action in [−1, 1], controller gains)."""
        a = self.predict(np.asarray(obs).reshape(-1))
        return a, self.gains(a)

    def check_spaces(self, observation_space: Any, action_space: Any) -> None:
        """Raise :class:`OnnxPolicyError` unless the env's Box spaces match the sidecar's."""
        if tuple(observation_space.shape) != self.obs_shape:
            raise OnnxPolicyError(
                "observation.shape",
                f"the policy takes {self.obs_shape}, the env gives {observation_space.shape}; "
                "export from a model trained on this env version",
            )
        if tuple(action_space.shape) != self.act_shape:
            raise OnnxPolicyError(
                "action.shape",
                f"the policy gives {self.act_shape}, the env takes {action_space.shape}; make the "
                f"env with action_mode={self.action_mode!r}",
            )


class OnnxPolicyTuner:
    """An :class:`OnnxPolicy` as a Tuner (docs/interfaces.md) for evaluate.py.

    Args:
        policy: the loaded policy.
        name: shown in reports (default ``"onnx:<file>"``).
    """

    kind = "onnx"

    def __init__(self, policy: OnnxPolicy, name: str | None = None) -> None:
        self.policy = policy
        self.name = name or f"onnx:{policy.path}"
        self.action_mode = policy.action_mode
        self.observation_shape = policy.obs_shape
        self.action_dim = policy.act_shape[0]
        self.env_kwargs: dict[str, Any] = dict(policy.tuner_env_kwargs)

    @classmethod
    def load(
        cls, path: str | Path, sidecar: str | Path | None = None, **kw: Any
    ) -> OnnxPolicyTuner:
        """:meth:`OnnxPolicy.load` then wrap (``kw`` go to the constructor)."""
        return cls(OnnxPolicy.load(path, sidecar), **kw)

    def reset(self, env: Any) -> None:
        """A new episode: a recurrent policy's state back to zeros; check the env (unwrapped
        SurfTrackEnv after reset): spaces, mode and tuning limits."""
        p = self.policy
        p.reset()
        p.check_spaces(env.observation_space, env.action_space)
        tuning = getattr(env, "tuning", None)
        if tuning is None:
            return
        if tuning.mode != p.tuning.mode:
            raise OnnxPolicyError(
                "tuning.mode", f"policy mode {p.tuning.mode!r}, env mode {tuning.mode!r}"
            )
        if tuning.limits != p.tuning.limits:
            raise OnnxPolicyError(
                "tuning.limits",
                f"env limits {tuning.limits} differ from the training's {p.tuning.limits}: the "
                "policy's actions would mean other gains; pass tuner.env_kwargs to gym.make",
            )
        b, pb = tuning.base, p.tuning.base
        if not all(math.isclose(getattr(b, g), getattr(pb, g)) for g in ("kp", "ki", "kd")):
            log.warning(
                "env base gains %s differ from the sidecar's %s: the env maps the policy's "
                "actions onto its own base gains",
                b,
                pb,
            )

    def act(self, obs: np.ndarray) -> np.ndarray:
        """Action in [−1, 1] (float32) for one raw observation (one decision: a recurrent
        policy's state advances once)."""
        return self.policy.predict(np.asarray(obs).reshape(-1)).astype(np.float32)

    def cell_policy(self, base: ControllerGains) -> OnnxPolicy:
        """What a cell without the env runs (``surftrack-drive``): the policy, deciding on the
        driver's observation (the driver's gain source calls its ``reset`` at the start of each
        run); ``base`` is unused (the sidecar's tuning holds its base gains)."""
        return self.policy
