"""Stop a server started in a process group of its own: ``vllm serve`` forks its engine, so the tests'
server fixture and ``bench/server_vs_inprocess.py`` start it with ``start_new_session=True`` and stop the
whole group by the leader's PID -- never by name, so nothing else on the machine is touched.

    proc = subprocess.Popen(cmd, start_new_session=True)
    ...
    stop_process_group(proc)   # SIGTERM, 30 s to exit; then SIGKILL, 15 s more
"""

from __future__ import annotations

import os
import signal
import subprocess

STEPS = ((signal.SIGTERM, 30.0), (signal.SIGKILL, 15.0))  # (signal, seconds to wait for the leader after it)


def stop_process_group(proc: subprocess.Popen) -> None:
    """Signal ``proc``'s process group, politely first; returns once the leader exited or both steps were tried."""
    for sig, wait_s in STEPS:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue
