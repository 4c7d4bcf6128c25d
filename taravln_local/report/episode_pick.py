"""Which episodes get a timeline, and which two runs each one compares.

The paper's Figure 4 puts the baseline and T-araVLN side by side on an episode where they part ways.
Without ``--episodes``, the report looks for those episodes itself: for every episode and every pair
of runs that scored it, the disagreement is ``(|ΔSR|, |ΔNE|, share of decision times with different
actions)``, compared in that order; the episodes with the largest disagreement win. Pairs of
language-model runs are preferred over pairs with a Random / Fixed policy (a random walk disagrees
with everything and explains nothing), and among equals a pair of one translating and one
non-translating run (Figure 4's comparison), then the order of ``--inputs``.

With a single run there is nothing to compare: its worst episodes (lowest SR, then highest NE) are shown.

    picks = pick_episodes(runs, None)          # [("farm_2", [baseline_run, tara_run]), ...]
    picks = pick_episodes(runs, ["farm_1"])    # the given ids, each with its most-disagreeing pair
"""

from __future__ import annotations

from itertools import combinations

from taravln_local.data.load import episode_sort_key
from taravln_local.errors import UsageError
from taravln_local.record import EpisodeRecord
from taravln_local.report import names
from taravln_local.report.inputs import RunInput

DEFAULT_COUNT = 3


def _num(value: object) -> float:
    return float(value) if isinstance(value, (int, float)) and not isinstance(value, bool) else 0.0


def disagreement(a: EpisodeRecord, b: EpisodeRecord) -> tuple[float, float, float]:
    """``(|ΔSR|, |ΔNE|, share of shared decision times where the actions differ)``."""
    acts_a = {s.time: s.action for s in a.steps}
    acts_b = {s.time: s.action for s in b.steps}
    shared = set(acts_a) & set(acts_b)
    differ = sum(1 for t in shared if acts_a[t] != acts_b[t]) + len(set(acts_a) ^ set(acts_b))
    total = len(set(acts_a) | set(acts_b))
    return (abs(_num(a.SR) - _num(b.SR)), abs(_num(a.NE) - _num(b.NE)), differ / total if total else 0.0)


def _pair_preference(a: RunInput, b: RunInput, order: dict[int, int]) -> tuple[int, int, int, int]:
    """Smaller is better: policies last, one-translates-one-not first, then input order."""
    policies = names.is_policy(a.model_config) + names.is_policy(b.model_config)
    mixed = names.translates(a.model_config) != names.translates(b.model_config)
    return (policies, 0 if mixed else 1, order[id(a)], order[id(b)])


def best_pair(eid: str, runs: list[RunInput]) -> list[RunInput]:
    """The two runs that disagree most on ``eid`` (one run when only one has it scored; [] when none)."""
    order = {id(r): i for i, r in enumerate(runs)}
    having = [r for r in runs if eid in r.by_id and r.by_id[eid].steps]
    if len(having) < 2:
        return having
    ok = [r for r in having if r.by_id[eid].ok] or having
    pairs = list(combinations(ok, 2)) or [(having[0], having[1])]

    def key(pair: tuple[RunInput, RunInput]):
        a, b = pair
        d = disagreement(a.by_id[eid], b.by_id[eid])
        pref = _pair_preference(a, b, order)
        return (pref[0], tuple(-x for x in d), pref[1:])

    return list(min(pairs, key=key))


def pick_episodes(runs: list[RunInput], episodes: list[str] | None,
                  count: int = DEFAULT_COUNT) -> list[tuple[str, list[RunInput]]]:
    if episodes:
        out = []
        for eid in episodes:
            pair = best_pair(eid, runs)
            if not pair:
                raise UsageError(f"--episodes: {eid} has no decisions in any of the inputs")
            out.append((eid, pair))
        return out
    ids = sorted({e for r in runs for e, rec in r.by_id.items() if rec.ok and rec.steps}, key=episode_sort_key)
    if len(runs) == 1:
        run = runs[0]
        worst = sorted(ids, key=lambda e: (_num(run.by_id[e].SR), -_num(run.by_id[e].NE)))
        return [(e, [run]) for e in worst[:count]]
    order = {id(r): i for i, r in enumerate(runs)}
    scored = []
    for pos, eid in enumerate(ids):
        pair = best_pair(eid, runs)
        if len(pair) == 2:
            pref = _pair_preference(pair[0], pair[1], order)
            d = disagreement(pair[0].by_id[eid], pair[1].by_id[eid])
            scored.append(((pref[0], tuple(-x for x in d), pos), eid, pair))
    scored.sort(key=lambda item: item[0])
    return [(eid, pair) for _, eid, pair in scored[:count]]
