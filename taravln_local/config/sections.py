"""The options ``run``, ``score`` and ``sweep`` share, each declared once, grouped by what it is about.

A config class takes a shared option as ``name: type = Section.name.field()`` and lists its fields in its
own order (the order of its config block in ``results.json``); ``sweep`` takes every ``run`` option for its
variants. Where one command needs another default, it says so at its field, with why:

    scenes: str | None = SelectionOptions.scenes.field()
    bertscore: bool = ScoringOptions.bertscore.field(default=False)

The flags stay flat (``--scenes``, ``--bertscore``): sections group declarations, not command lines.
The choices of ``--protocol``, ``--protocol_variant`` and ``--complexity`` are read from their owners
(the protocols, the aggregation), never repeated here.
"""

from __future__ import annotations

from taravln_local.config.fields import LATER, LOCATION, ON_OFF, OUTPUT, Option
from taravln_local.data.load import INSTRUCTION_FIELDS
from taravln_local.config.gen_kwargs import GenKwargs, GenKwargsForm
from taravln_local.config.ranges import SEED, Span
from taravln_local.protocol.aggregate import COMPLEXITY_CHOICES
from taravln_local.protocol.scoring import PROTOCOLS, VARIANTS


class DatasetOptions:
    """What is read from the dataset folder."""

    dataset = Option(None, "A2A dataset folder ({place}_{id}/...) or 'demo' for the bundled synthetic set",
                     role=OUTPUT)
    follow_links = Option(False, "follow symlinks that leave the dataset root (default: the episode aborts)",
                          role=LATER)
    instruction_field = Option("instruction", "info.json field the model reads: the instruction, or an A2A-MI "
                               "mistake-injected copy (MIa, MIn, MIv)", INSTRUCTION_FIELDS, role=LATER)


class SelectionOptions:
    """Which episodes a command covers (:mod:`taravln_local.data.selection`); never part of a run's identity,
    so a run can be extended to more episodes."""

    scenes = Option(None, "comma-separated scenes (default: all)", takes="list", role=LOCATION)
    episodes = Option(None, "comma-separated episode ids (default: all)", takes="list", role=LOCATION)
    limit = Option(None, "only the first N episodes -- for testing only, recorded in results", role=LOCATION)


class ScoringOptions:
    """How finished episodes are scored."""

    protocol = Option("faithful", "evaluation protocol: the authors' code bit-exact, or the corrected one",
                      PROTOCOLS, role=OUTPUT)
    protocol_variant = Option("tara", "evaluator revision: tara (T-araVLN), agrivln (AgriVLN 2026), imac "
                              "(IMAC/MDE-AgriVLN), agrivln-2025 (AgriVLN v1) -- its scoring and decide horizon",
                              VARIANTS, role=OUTPUT)
    complexity = Option("auto", "subtask count for low/high: labelled (info.json subtask_count), STL length, "
                        "or auto (labelled where the episode has it)", COMPLEXITY_CHOICES, role=OUTPUT)
    bertscore = Option(True, "BERTScore of the original vs the translated instruction", role=OUTPUT, form=ON_OFF)
    bertscore_model = Option(None, "BERTScore encoder id or local path (default: bert-score's English default)",
                             role=OUTPUT)
    bertscore_layers = Option(None, "encoder layer for BERTScore, an integer in [0, 1024] (required for a local path)",
                              role=OUTPUT, span=Span(0, 1024, integer=True))


class GenerationOptions:
    """How the models answer (:mod:`taravln_local.config.gen_kwargs` for the per-role settings)."""

    seed = Option(0, "seed for sampling backends and the random baseline, an integer in [0, 2^63-1]", role=OUTPUT,
                  span=SEED)
    guided = Option(False, "grammar-constrained answers for the translator, the subtask list and the navigator, "
                    "in each backend's native form (hf: xgrammar; openai: per server=)", role=OUTPUT, form=ON_OFF)
    gen_kwargs = Option(GenKwargs(max_new_tokens=256), "navigator generation settings, k=v,k=v, each given once: "
                        "max_new_tokens in [1, 32768] (default 256: the budget of one decision), temperature 0 "
                        "(greedy) or in [0.01, 100], top_p in (0, 1], top_k in [0, 1048576] (0: none), "
                        "repetition_penalty in [0.01, 100], seed in [0, 2^63-1] (default --seed), "
                        "preset=greedy|card|authors (default greedy)", role=OUTPUT, form=GenKwargsForm(""))
    llm_gen_kwargs = Option(GenKwargs(max_new_tokens=1024), "translator and subtask-list generation settings, "
                            "k=v,k=v: max_new_tokens in [1, 32768] (default 1024) and the sampling settings of --gen_kwargs", role=OUTPUT, form=GenKwargsForm("llm_"))


class OutputOptions:
    """Where results go and how the command behaves while writing them; never part of a run's identity."""

    output_path = Option(None, "output folder (samples_a2a.jsonl, results.json; run: also profile.json, "
                         "run_config.json); never a folder the command reads", role=LOCATION)
    resume = Option(True, "skip episodes already in samples_a2a.jsonl under the same config (off: start over)",
                    role=LOCATION, form=ON_OFF)
    progress = Option("auto", "progress bar on stderr (auto: only on a TTY outside CI)", ("auto", "on", "off"),
                      role=LOCATION)
    label = Option(None, "the name of this run in reports and tables (default: made from the config)",
                   role=LOCATION)
    export_upstream = Option(False, "also write runs/<exp>/<episode>/*.json in the authors' layout under OUT",
                             role=LOCATION)
    fail_fast = Option(False, "stop at the first internal error (a bug) with its traceback, instead of recording "
                       "the episode, going on, and exiting 3 at the end", role=LOCATION)
