"""Compatibility: the helpers of :mod:`surftrack_env.common`, one module per job, re-exported
under their old home. New code imports from the module that does the job:
:mod:`~surftrack_env.common.files` (atomic writes, checksums), :mod:`~surftrack_env.common.jsonio`
(JSON), :mod:`~surftrack_env.common.config_text` (YAML, ``key:value`` items),
:mod:`~surftrack_env.common.limits` (configured numbers), :mod:`~surftrack_env.common.logs`.
"""

from __future__ import annotations

from .common.config_text import (
    ConfigValueError,
    add_key_value_option,
    load_yaml,
    parse_key_values,
    parse_value,
)
from .common.files import atomic_path, atomic_write_bytes, atomic_write_text, sha256_file
from .common.jsonio import json_field, read_json, to_jsonable
from .common.limits import Interval, Limit, LimitedConfig, check_limits, positive_number
from .common.logs import configure_logging

__all__ = [
    "ConfigValueError",
    "Interval",
    "Limit",
    "LimitedConfig",
    "add_key_value_option",
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "check_limits",
    "configure_logging",
    "json_field",
    "load_yaml",
    "parse_key_values",
    "parse_value",
    "positive_number",
    "read_json",
    "sha256_file",
    "to_jsonable",
]
