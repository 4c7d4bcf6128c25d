"""``sweep``: run an experiment file's variants in one process (see :mod:`taravln_local.commands.sweep_command`).

- :mod:`.experiment` -- the file format: shared keys, one ``[[variant]]`` table per row;
- :mod:`.models` -- the pool that loads each distinct model once and shares answers between variants;
- :mod:`.run` -- :class:`SweepConfig` and :func:`run_sweep`.
"""
