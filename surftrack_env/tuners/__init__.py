"""The tuners a cell runs — in the simulator or on the robot: fixed gains, a gain schedule, the
curvature rule, an exported ONNX policy — and :func:`load_tuner`, the one factory the driver, the
evaluation and the searches build them with.

numpy and onnxruntime only: no torch, Stable-Baselines3 or optuna (training is ``agents/``, in the
``[train]`` extra). One module per kind:

- :mod:`.fixed`: :class:`GainPoint` (ε and gain multipliers), :class:`FixedGainsTuner`;
- :mod:`.schedule`: :class:`GainSchedule` (ε, K_p, K_i, K_d against x_d [mm]; the
  ``surftrack-gain-schedule/1`` file), :class:`ScheduleTuner`;
- :mod:`.rule`: :class:`GainRule` (ε and multipliers from the CAD features of the observation;
  ``surftrack-gain-rule/1``), :class:`RuleTuner`, :class:`RulePolicy`;
- :mod:`.onnx_policy`: :class:`OnnxPolicy` (graph + ``surftrack-onnx-policy/1`` sidecar, ``/2`` for a
  recurrent policy with its state),
  :class:`OnnxPolicyTuner`;
- :mod:`.backoff`: :class:`BackoffRule` (a fixed setting with gain reduction on detected
  oscillation; ``surftrack-backoff-rule/1``), :class:`BackoffTuner`, :class:`BackoffPolicy`;
- :mod:`.loader`: :func:`load_tuner`, :data:`TUNER_KINDS`, :class:`TunerError`.
"""

from .backoff import BackoffError, BackoffPolicy, BackoffRule, BackoffTuner
from .fixed import ConstantGains, FixedGainsTuner, GainPoint, GridError
from .loader import (
    SPEC_FORMS,
    TUNER_KINDS,
    Tuner,
    TunerError,
    kind_of_file,
    load_tuner,
    parse_fixed,
)
from .onnx_policy import OnnxPolicy, OnnxPolicyError, OnnxPolicyTuner
from .rule import GainRule, RuleError, RulePolicy, RuleTuner
from .schedule import GainSchedule, ScheduleError, ScheduleTuner

__all__ = [
    "SPEC_FORMS",
    "TUNER_KINDS",
    "BackoffError",
    "BackoffPolicy",
    "BackoffRule",
    "BackoffTuner",
    "ConstantGains",
    "FixedGainsTuner",
    "GainPoint",
    "GainRule",
    "GainSchedule",
    "GridError",
    "OnnxPolicy",
    "OnnxPolicyError",
    "OnnxPolicyTuner",
    "RuleError",
    "RulePolicy",
    "RuleTuner",
    "ScheduleError",
    "ScheduleTuner",
    "Tuner",
    "TunerError",
    "kind_of_file",
    "load_tuner",
    "parse_fixed",
]
