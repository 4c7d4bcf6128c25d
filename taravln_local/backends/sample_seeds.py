"""The seed of one sampled request, from what the request is -- never from where or when it ran.

Why: a sampled answer must depend only on (seed, episode, stage, step). ``generate``'s global RNG is
shared by the rows of a batch, so the batch size, the other episodes in it, a resume or the data-parallel
rank would change what each row draws. Instead every request gets its own seed, hashed from the run's (or
the role's) seed and the conversation's identity (``Conversation.meta``: episode id, stage, step time).
The hf backend seeds one generator per row with it; a server gets it as the request's ``seed``.

    request_seed(3, {"episode_id": "farm_1", "stage": "decide", "time": "0'4"})   # 31-bit int, stable

A greedy request samples nothing, but a server still gets the run's seed (OpenAI's API uses it for its best
effort at repeatable answers, temperature 0 included), folded into the same 31 bits: a run's seed may be any
integer in ``[0, 2^63-1]`` (:data:`~taravln_local.config.ranges.SEED`), which llama.cpp's uint32 or an int32
cannot hold. Below 2**31 -- every seed a run used before seeds were ranged -- it is the seed itself, so the
request bodies recorded for those runs are unchanged.

    greedy_request_seed(7), greedy_request_seed(2**40 + 7)   # (7, 7)
"""

from __future__ import annotations

import hashlib
from typing import Mapping

#: 31 bits: llama.cpp takes a uint32 with -1 meaning "random", other servers an int32 or int64
SEED_BITS = 31


def greedy_request_seed(seed: int | None) -> int | None:
    """What a greedy request carries as its ``seed``: the run's, modulo 2**31 (see the module docstring)."""
    return None if seed is None else seed % (1 << SEED_BITS)


def sample_key(meta: Mapping[str, object]) -> str:
    """What identifies a request within a run: episode, stage and (for the navigator) the step time."""
    return "|".join(str(meta.get(k, "")) for k in ("episode_id", "stage", "time"))


def request_seed(seed: int, meta: Mapping[str, object]) -> int:
    """A seed for one request, the same wherever and however often the request is made."""
    digest = hashlib.sha256(f"{seed}|{sample_key(meta)}".encode()).digest()
    return int.from_bytes(digest[:8], "big") % (1 << SEED_BITS)
