"""Settings: every option of every command, declared once, read from flags and files, checked, written and hashed.

- :mod:`.run_config` -- ``RunConfig`` (``run``), the argparse flags and ``--config`` files of every command;
- :mod:`.fields` -- how one option is declared (:class:`~.fields.Option`) and read;
- :mod:`.sections` -- the options several commands share, each declared once;
- :mod:`.gen_kwargs`, :mod:`.sampling_presets` -- one role's generation settings and the named sets of them;
- :mod:`.methods` -- ``--method tara|agrivln|imac``;
- :mod:`.model_args`, :mod:`.secret_args` -- ``--model_args`` read without a backend, and no credential in it;
- :mod:`.identity` -- which settings make a run's identity, its hash and the diff of two configs.

The names importers used when this was one module are still here, loaded on first use, so importing a light
part (``config.gen_kwargs``) never imports the whole run config:

    from taravln_local.config import RunConfig, load_config_file
    from taravln_local.config.gen_kwargs import GenKwargs
"""

from __future__ import annotations

import importlib
from typing import Any

_RUN_CONFIG = "taravln_local.config.run_config"


def __getattr__(name: str) -> Any:
    """``taravln_local.config.RunConfig`` and the other names of :mod:`.run_config`, imported when first asked for."""
    if name.startswith("__"):
        raise AttributeError(name)
    module = importlib.import_module(_RUN_CONFIG)
    try:
        return getattr(module, name)
    except AttributeError:
        raise AttributeError(f"module 'taravln_local.config' has no attribute {name!r}") from None
