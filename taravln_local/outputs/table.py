"""The readable results table printed at the end of ``run`` and ``score``.

    protocol faithful (tara) | complexity from label | 12 episodes, 0 aborted
    group        n    SR      NE(m)   ISR     BERTScore
    all         12    0.083   2.417   0.250   -
    ...
"""

from __future__ import annotations

from typing import Any

from taravln_local.protocol.aggregate import FIXED_GROUPS


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def format_table(results: dict[str, Any]) -> str:
    cfg = results.get("config", {})
    ns = results.get("n-samples", {})
    groups = results.get("results", {})
    lines = [
        f"protocol {cfg.get('protocol')} ({cfg.get('protocol_variant')}) | complexity from "
        f"{results.get('complexity_source')} | {ns.get('effective')} scored, {ns.get('aborted')} aborted"
        + (f" | LIMITED to {ns['limit']} episodes" if ns.get("limit") else ""),
        f"{'group':<11} {'n':>4} {'abrt':>4}  {'SR':>6}  {'NE(m)':>6}  {'ISR':>6}  {'BERTScore':>9}",
    ]
    whole, *halves = FIXED_GROUPS
    order = [whole] + [k for k in groups if k not in FIXED_GROUPS] + halves
    for name in order:
        g = groups.get(name)
        if g is None:
            continue
        lines.append(f"{name:<11} {g['n']:>4} {g.get('aborted', 0):>4}  {_fmt(g['SR']):>6}  {_fmt(g['NE']):>6}  "
                     f"{_fmt(g['ISR']):>6}  {_fmt(g.get('bertscore_f1'), 4):>9}")
    lines += profile_lines(results.get("profile"))
    calls = results.get("calls") or {}
    line = savings_line(calls)
    if line:
        lines.append(line)
    cut = {stage: n for stage, n in (calls.get("n_answers_cut_at_token_limit") or {}).items() if n}
    if cut:
        lines.append("answers cut at the token limit (raise the max_new_tokens budget): "
                     + ", ".join(f"{stage} {n}" for stage, n in cut.items()))
    failed = {stage: n for stage, n in (calls.get("parse_failures") or {}).items() if n}
    if failed:
        guided = "on" if cfg.get("guided") == "on" else "off"
        lines.append("answers the parsers could not use: " + ", ".join(f"{stage} {n}" for stage, n in failed.items())
                     + f" (--guided {guided}" + ("" if guided == "on" else "; on constrains every answer to its format")
                     + ")")
    bert = results.get("bertscore") or {}
    if bert.get("enabled") is False and bert.get("reason"):
        lines.append(f"BERTScore not computed: {bert['reason']}")
    if calls.get("n_stl_fallbacks"):
        lines.append(f"unusable subtask lists replaced by one subtask (--stl_fallback single): {calls['n_stl_fallbacks']}")
    for item in (results.get("aborted") or [])[:10]:
        kind = "internal error" if item.get("kind") == "internal" else "aborted"
        lines.append(f"{kind} ({item.get('stage') or '?'}) {item['reason']}")
    if len(results.get("aborted") or []) > 10:
        lines.append(f"... and {len(results['aborted']) - 10} more aborted (see results.json)")
    return "\n".join(lines)


def savings_line(calls: dict[str, Any]) -> str | None:
    """What early termination saved against the authors' loop (horizon, cut after the third STOP).

    Exact when every scored episode ran to where that loop ends; otherwise a range, since the loop's
    length after an early stop depends on answers nobody asked for.
    """
    made = calls.get("n_decision_calls_ok")
    lo, hi = calls.get("n_decision_calls_upstream_range") or (None, None)
    if not made or lo is None:
        return None
    if lo == hi:
        saved = lo - made
        if saved == 0:
            return f"decision calls: {made} made, as many as the authors' loop makes (nothing saved)"
        return f"decision calls: {made} made vs {lo} in the authors' loop ({100.0 * saved / lo:.1f}% saved)"
    return (f"decision calls: {made} made vs {lo}-{hi} in the authors' loop (early termination saved "
            f"{lo - made}-{hi - made}, {100.0 * (lo - made) / lo:.1f}-{100.0 * (hi - made) / hi:.1f}%)")


PAPER_TRANSLATION_S = (0.8, 2.5)  # the paper's GPT-4.1 translator, seconds per instruction over the API


def profile_lines(profile: dict[str, Any] | None) -> list[str]:
    """Per stage: calls, batch wall, the amortized time per call (named so), prefill/decode, throughput."""
    if not profile:
        return []
    out = [f"{'stage':<10} {'calls':>5} {'batches':>7} {'wall_s':>8} {'per_call_s':>10} {'batch_p50':>9} "
           f"{'prefill_s':>9} {'decode_s':>8} {'tok/s':>7} {'cached_tok':>10}"]
    for stage in ("translate", "stl", "decide"):
        st = profile.get(stage) or {}
        if not st.get("calls"):
            continue
        out.append(f"{stage:<10} {st['calls']:>5} {st['batches']:>7} {st['batch_seconds']:>8.2f} "
                   f"{_fmt(st.get('amortized_per_call_s')):>10} {_fmt((st.get('batch_wall_s') or {}).get('p50')):>9} "
                   f"{_fmt(st.get('prefill_s'), 2):>9} {_fmt(st.get('decode_s'), 2):>8} "
                   f"{_fmt(st.get('tokens_per_s'), 1):>7} {st.get('prefix_cached_tokens', 0):>10}")
    tr = profile.get("translate") or {}
    if tr.get("calls"):
        lo, hi = PAPER_TRANSLATION_S
        out.append(f"translation: {tr['amortized_per_call_s']:.3f} s per instruction, amortized over its batches "
                   f"(the paper's API translator: {lo}-{hi} s each); per_call_s is batch wall / calls")
    return out
