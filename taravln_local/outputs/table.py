"""The readable results table printed at the end of ``run`` and ``score``.

Each metric is its point value with its 95% interval in brackets (``intervals`` of results.json; an
older file without them prints the points alone), and a line under the table says how they were made:

    protocol faithful (tara) | complexity from label | 12 scored, 0 aborted
    group          n abrt  SR                     NE(m)                  ISR                    BERTScore
    all           12    0  0.083 [0.015, 0.354]   2.417 [1.333, 3.500]   0.250 [0.100, 0.417]   -
    ...
    95% intervals in brackets: SR wilson; NE, ISR, BERTScore bootstrap-percentile over episodes (2000 resamples, seed 0)
"""

from __future__ import annotations

from taravln_local.outputs.results import (OVERALL, SPLITS, CallTotals, GroupMetrics, GroupSpans, IntervalMethod,
                                           MetricSpan, Profile, RunResults)
from taravln_local.guided_budget import budget_line, over_budget, stage_budgets
from taravln_local.config.methods import IMAC
from taravln_local.stages import ALL_STAGES, IMAC_STAGES

MAX_ABORTS_LISTED = 10

from taravln_local.protocol.aggregate import FIXED_GROUPS


def _fmt(value: object, digits: int = 3) -> str:
    if value is None:
        return "-"
    if isinstance(value, float):
        return f"{value:.{digits}f}"
    return str(value)


def span_text(value: float | None, span: MetricSpan | None, digits: int = 3) -> str:
    """``0.630 [0.606, 0.654]``: a point and its 95% interval, as the table and ``report`` print them."""
    if value is None:
        return "-"
    if span is None or span.low is None or span.high is None:
        return _fmt(value, digits)
    return f"{_fmt(value, digits)} [{_fmt(span.low, digits)}, {_fmt(span.high, digits)}]"


def method_text(method: IntervalMethod) -> str:
    """How the intervals were made, in one phrase (the table's last line, the report's captions)."""
    return (f"SR {method.SR}; NE, ISR, BERTScore {method.others} over episodes "
            f"({method.resamples} resamples, seed {method.seed})")


def format_table(results: RunResults) -> str:
    cfg, ns = results.config, results.n_samples
    width = 22 if results.intervals is not None else 6
    lines = [
        f"protocol {cfg.protocol} ({cfg.protocol_variant}) | complexity from "
        f"{results.complexity_source} | {ns.effective} scored, {ns.aborted} aborted"
        + (f" | LIMITED to {ns.limit} episodes" if ns.limit else ""),
        f"{'group':<11} {'n':>4} {'abrt':>4}  " + "  ".join(f"{h:<{width}}" for h in ("SR", "NE(m)", "ISR"))
        + "  BERTScore",
    ]
    for name in [OVERALL, *results.scene_names(), *SPLITS]:
        g = results.group(name)
        if g is not None:
            lines.append(_group_line(name, g, results.spans(name), width))
    if results.intervals is not None and results.interval_method is not None:
        lines.append(f"{int(100 * results.interval_method.level)}% intervals in brackets: "
                     + method_text(results.interval_method))
    lines += profile_lines(results.profile)
    lines += _notes(results)
    return "\n".join(lines)


def _group_line(name: str, g: GroupMetrics, spans: GroupSpans | None, width: int) -> str:
    def cell(metric: str, digits: int = 3) -> str:
        return span_text(getattr(g, metric), spans.metric(metric) if spans is not None else None, digits)

    return (f"{name:<11} {g.n:>4} {g.aborted:>4}  "
            + "  ".join(f"{cell(m):<{width}}" for m in ("SR", "NE", "ISR")) + f"  {cell('bertscore_f1', 4)}").rstrip()


def _notes(results: RunResults) -> list[str]:
    """What a reader must not miss under the table: savings, cut or unparsed answers, BERTScore, aborts."""
    calls, lines = results.calls, []
    line = savings_line(calls)
    if line:
        lines.append(line)
    line = check_line(calls)
    if line:
        lines.append(line)
    cut = {stage: n for stage, n in calls.n_answers_cut_at_token_limit.items() if n}
    if cut:
        lines.append("answers cut at the token limit (raise the max_new_tokens budget): "
                     + ", ".join(f"{stage} {n}" for stage, n in cut.items()))
    failed = {stage: n for stage, n in calls.parse_failures.items() if n}
    if failed:
        guided = "on" if results.config.guided_on else "off"
        lines.append("answers the parsers could not use: " + ", ".join(f"{stage} {n}" for stage, n in failed.items())
                     + f" (--guided {guided}" + ("" if guided == "on" else "; on constrains every answer to its format")
                     + ")")
    line = _guided_budget_line(results)
    if line:
        lines.append(line)
    bert = results.bertscore
    if bert is not None and bert.enabled is False and bert.reason:
        lines.append(f"BERTScore not computed: {bert.reason}")
    if calls.n_stl_fallbacks:
        lines.append(f"unusable subtask lists replaced by one subtask (--stl_fallback single): {calls.n_stl_fallbacks}")
    for item in results.aborted[:MAX_ABORTS_LISTED]:
        kind = "internal error" if item.kind == "internal" else "aborted"
        lines.append(f"{kind} ({item.stage or '?'}) {item.reason}")
    if len(results.aborted) > MAX_ABORTS_LISTED:
        lines.append(f"... and {len(results.aborted) - MAX_ABORTS_LISTED} more aborted (see results.json)")
    return lines


def _guided_budget_line(results: RunResults) -> str | None:
    """With ``--guided on``: the stages whose grammar allows a longer answer than their token budget."""
    config = results.config
    budgets = [config.unknown.get(key) for key in ("max_new_tokens", "llm_max_new_tokens")]
    if not config.guided_on or not all(isinstance(b, int) and not isinstance(b, bool) for b in budgets):
        return None
    over = over_budget(stage_budgets(*budgets))  # type: ignore[arg-type]  (both checked to be ints)
    if config.method != IMAC:  # repair and check are --method imac's
        over = {s: v for s, v in over.items() if s not in IMAC_STAGES}
    profile = results.profile
    if profile is not None:  # only the stages the run asked anything of
        over = {s: v for s, v in over.items() if (st := profile.stage(s)) is not None and (st.calls or st.cached_calls)}
    return budget_line(over) if over else None


def savings_line(calls: CallTotals) -> str | None:
    """What early termination saved against the authors' loop (horizon, cut after the third STOP).

    Exact when every scored episode ran to where that loop ends; otherwise a range, since the loop's
    length after an early stop depends on answers nobody asked for.
    """
    made = calls.n_decision_calls_ok
    if not made or not calls.n_decision_calls_upstream_range:
        return None
    lo, hi = calls.n_decision_calls_upstream_range
    if lo == hi:
        saved = lo - made
        if saved == 0:
            return f"decision calls: {made} made, as many as the authors' loop makes (nothing saved)"
        return f"decision calls: {made} made vs {lo} in the authors' loop ({100.0 * saved / lo:.1f}% saved)"
    return (f"decision calls: {made} made vs {lo}-{hi} in the authors' loop (early termination saved "
            f"{lo - made}-{hi - made}, {100.0 * (lo - made) / lo:.1f}-{100.0 * (hi - made) / hi:.1f}%)")


def check_line(calls: CallTotals) -> str | None:
    """``--method imac``: the check calls beside the authors' loop's, which checks every frame it decides."""
    if calls.n_check_calls_ok is None or not calls.n_check_calls_upstream_range:
        return None
    lo, hi = calls.n_check_calls_upstream_range
    upstream = f"{lo}" if lo == hi else f"{lo}-{hi}"
    return (f"check calls: {calls.n_check_calls_ok} made vs {upstream} in the authors' loop (one per decided frame); "
            f"instructions repaired {calls.n_instructions_repaired}, subtasks rewritten {calls.n_subtask_rewrites}")


PAPER_TRANSLATION_S = (0.8, 2.5)  # the paper's GPT-4.1 translator, seconds per instruction over the API


def profile_lines(profile: Profile | None) -> list[str]:
    """Per stage: calls, batch wall, the amortized time per call (named so), prefill/decode, throughput."""
    if profile is None:
        return []
    out = [f"{'stage':<10} {'calls':>5} {'batches':>7} {'wall_s':>8} {'per_call_s':>10} {'batch_p50':>9} "
           f"{'prefill_s':>9} {'decode_s':>8} {'tok/s':>7} {'cached_tok':>10}"]
    for stage in ALL_STAGES:  # repair and check only where the run made them
        st = profile.stage(stage)
        if st is None or not st.calls:
            continue
        out.append(f"{stage:<10} {st.calls:>5} {st.batches:>7} {st.batch_seconds:>8.2f} "
                   f"{_fmt(st.amortized_per_call_s):>10} {_fmt(st.batch_wall_s.p50):>9} "
                   f"{_fmt(st.prefill_s, 2):>9} {_fmt(st.decode_s, 2):>8} "
                   f"{_fmt(st.tokens_per_s, 1):>7} {st.prefix_cached_tokens:>10}")
    tr = profile.translate
    if tr is not None and tr.calls:
        lo, hi = PAPER_TRANSLATION_S
        out.append(f"translation: {tr.amortized_per_call_s:.3f} s per instruction, amortized over its batches "
                   f"(the paper's API translator: {lo}-{hi} s each); per_call_s is batch wall / calls")
    return out
