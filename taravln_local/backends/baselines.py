"""The paper's Random and Fixed baselines (Table 1, rows 1-2) as action policies.

They need no LLM: the runner skips the translator and the subtask list for backends whose
``needs_language`` is False, and the navigator parses the policy's answer like any model output.

Random draws uniformly from the four actions with a generator seeded by (seed, episode, time), so an
episode's actions do not depend on batch size, episode order or resuming.
"""

from __future__ import annotations

import hashlib
import random
from typing import Any

from taravln_local.actions import ACTIONS, FORWARD
from taravln_local.backends.base import BackendError, Generation, GenerationConfig
from taravln_local.messages import Conversation
from taravln_local.config.ranges import SEED, NumberError, read_number
from taravln_local.stages import DECIDE, VLM_STAGES


def _answer(action: str) -> str:
    return f"<thought> baseline policy </thought>\n<action> {action} </action>\n<state> keep </state>"


class _Policy:
    needs_language = False
    name = "policy"

    def action(self, conv: Conversation) -> str:
        raise NotImplementedError

    def chat(self, conversations: list[Conversation], generation: GenerationConfig) -> list[Generation]:
        for conv in conversations:
            if conv.meta.get("stage") != DECIDE:
                raise BackendError(f"{self.name}: is an action policy and cannot answer {conv.meta.get('stage')!r}")
        return [Generation(text=_answer(self.action(c))) for c in conversations]

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name}

    def close(self) -> None:
        pass


class RandomPolicy(_Policy):
    name = "random"

    def __init__(self, seed: int = 0):
        self.seed = seed

    def action(self, conv: Conversation) -> str:
        key = f"{self.seed}|{conv.meta.get('episode_id')}|{conv.meta.get('time')}".encode()
        rng = random.Random(int.from_bytes(hashlib.sha256(key).digest()[:8], "big"))
        return rng.choice(ACTIONS)

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "seed": self.seed}


class FixedPolicy(_Policy):
    name = "fixed"

    def __init__(self, action: str = FORWARD):
        if action not in ACTIONS:
            raise BackendError(f"fixed: action must be one of {ACTIONS}, got {action!r}")
        self.fixed = action

    def action(self, conv: Conversation) -> str:
        return self.fixed

    def describe(self) -> dict[str, Any]:
        return {"backend": self.name, "action": self.fixed}


def _random_seed(args: dict[str, str]) -> int:
    unknown = set(args) - {"seed"}
    if unknown:
        raise BackendError(f"random: unknown model_args {sorted(unknown)}; expected seed=N")
    try:
        return int(read_number(args.get("seed", "0"), SEED))
    except NumberError as exc:
        raise BackendError(f"random: seed {exc}") from None


def check_args_random(args: dict[str, str], generation: object = None) -> None:
    """``random``'s model_args checked before a run writes anything (``registry.check_args``)."""
    _random_seed(args)


def create_random(args: dict[str, str], stages: frozenset[str],
                  vision_stages: frozenset[str] = VLM_STAGES) -> RandomPolicy:
    return RandomPolicy(_random_seed(args))


def create_fixed(args: dict[str, str], stages: frozenset[str],
                 vision_stages: frozenset[str] = VLM_STAGES) -> FixedPolicy:
    unknown = set(args) - {"action"}
    if unknown:
        raise BackendError(f"fixed: unknown model_args {sorted(unknown)}; expected action=[FORWARD]")
    return FixedPolicy(args.get("action", FORWARD))
