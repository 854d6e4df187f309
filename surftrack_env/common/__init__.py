"""Helpers every room uses, one module per job (as SB3's ``common/``):

- :mod:`.files`: atomic writes (:func:`~.files.atomic_path`, ``atomic_write_bytes/text``), the
  checksum of a file (:func:`~.files.sha256_file`);
- :mod:`.jsonio`: :func:`~.jsonio.to_jsonable`, :func:`~.jsonio.read_json`,
  :func:`~.jsonio.json_field`;
- :mod:`.config_text`: YAML and ``key:value`` items (:func:`~.config_text.parse_key_values`,
  :class:`~.config_text.ConfigValueError`);
- :mod:`.limits`: checks of configured numbers (:func:`~.limits.positive_number`,
  :class:`~.limits.Interval`, :class:`~.limits.LimitedConfig`);
- :mod:`.logs`: :func:`~.logs.configure_logging`.

Import from the module that does the job (``from surftrack_env.common.files import
atomic_write_text``); ``surftrack_env.util`` re-exports all of them for older imports.
"""
