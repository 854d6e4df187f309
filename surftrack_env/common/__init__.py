"""Helpers every room uses, one module per job (as SB3's ``common/``):

- :mod:`.files`: atomic writes (:func:`~.files.atomic_path`, ``atomic_write_bytes/text``), the
  checksum of a file (:func:`~.files.sha256_file`), a file-name-safe name (:func:`~.files.slug`);
- :mod:`.jsonio`: :func:`~.jsonio.to_jsonable`, :func:`~.jsonio.read_json`,
  :func:`~.jsonio.json_field`;
- :mod:`.config_text`: YAML and ``key:value`` items (:func:`~.config_text.parse_key_values`,
  :class:`~.config_text.ConfigValueError`);
- :mod:`.limits`: the one validation of a configuration (:class:`~.limits.LimitedConfig` with
  :class:`~.limits.Interval`, :class:`~.limits.Choice` and :class:`~.limits.Span` limits;
  :func:`~.limits.positive_number`);
- :mod:`.logs`: :func:`~.logs.configure_logging`;
- :mod:`.cli`: the commands' convention (:func:`~.cli.command_parser`: each default once in
  ``--help``, ``--log-level``/``-v``; :func:`~.cli.configure_logging_from`; a value checked
  when parsed, :func:`~.cli.checked_number`; a renamed flag's old spelling,
  :func:`~.cli.add_deprecated_alias`).

Import from the module that does the job (``from surftrack_env.common.files import
atomic_write_text``).
"""
