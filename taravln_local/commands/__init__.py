"""The five commands of ``python -m taravln_local.eval``, one ``<verb>_command.py`` each.

- :mod:`.run_command` -- ``run``: one evaluation as four named steps (plan, claim, execute, finish);
- :mod:`.score_command` -- ``score``: records re-scored under another protocol or evaluator revision;
- :mod:`.report_command` -- ``report``: the paper's tables, charts and timelines from output folders;
- :mod:`.sweep_command` -- ``sweep``: an experiment file's variants in one process;
- :mod:`.prepare_command` -- ``prepare``: your own videos and labels made into A2A episodes.

The parser that dispatches to them is :mod:`taravln_local.eval.cli`.
"""
