"""``python -m taravln_local.eval``: the command line (:mod:`taravln_local.eval.cli`)."""

from taravln_local.eval.cli import main

raise SystemExit(main())
