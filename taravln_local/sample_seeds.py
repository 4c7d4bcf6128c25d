"""The seed of one sampled request, from what the request is -- never from where or when it ran.

Why: a sampled answer must depend only on (seed, episode, stage, step). ``generate``'s global RNG is
shared by the rows of a batch, so the batch size, the other episodes in it, a resume or the data-parallel
rank would change what each row draws. Instead every request gets its own seed, hashed from the run's (or
the role's) seed and the conversation's identity (``Conversation.meta``: episode id, stage, step time).
The hf backend seeds one generator per row with it; a server gets it as the request's ``seed``.

    request_seed(3, {"episode_id": "farm_1", "stage": "decide", "time": "0'4"})   # 31-bit int, stable
"""

from __future__ import annotations

import hashlib
from typing import Mapping

#: 31 bits: llama.cpp takes a uint32 with -1 meaning "random", other servers an int32 or int64
SEED_BITS = 31


def sample_key(meta: Mapping[str, object]) -> str:
    """What identifies a request within a run: episode, stage and (for the navigator) the step time."""
    return "|".join(str(meta.get(k, "")) for k in ("episode_id", "stage", "time"))


def request_seed(seed: int, meta: Mapping[str, object]) -> int:
    """A seed for one request, the same wherever and however often the request is made."""
    digest = hashlib.sha256(f"{seed}|{sample_key(meta)}".encode()).digest()
    return int.from_bytes(digest[:8], "big") % (1 << SEED_BITS)
