"""``python -m taravln_local.eval``: the command line (:mod:`taravln_local.eval.cli`)."""

from taravln_local.data_parallel import leave
from taravln_local.eval.cli import main

raise SystemExit(leave(main()))
