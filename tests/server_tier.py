"""The real-server tier: the tests that start llama.cpp's server or vLLM (served and in-process), on one switch.

Building that tier costs a fresh machine some 25 minutes (llama-cpp-python from source, ~15; ``.venv-vllm``, ~12)
before its first test, so it is off unless asked for: ``TARAVLN_SERVER_TESTS=1 bash scripts/test.sh`` builds both
and runs their tests (``.ci/run`` sets it), and without it those tests skip with this module's reason, which
names that command. With the tier on, a server that could not be built is a failure in CI and a skip elsewhere.

    reason = tier_off()      # None when the tier is on, else why its tests skip (printed by pytest -rs)
"""

from __future__ import annotations

import os

SWITCH = "TARAVLN_SERVER_TESTS"
RUN_IT = f"{SWITCH}=1 bash scripts/test.sh"


def tier_on() -> bool:
    return os.environ.get(SWITCH, "").strip() == "1"


def tier_off() -> str | None:
    """Why the real-server tests skip here, or None when the tier is switched on."""
    if tier_on():
        return None
    return (f"the real-server tier (llama.cpp's server, vLLM served and in-process) is off; {RUN_IT} builds and "
            "runs it, as CI does")
