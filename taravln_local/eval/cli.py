"""``python -m taravln_local.eval run | score | report | sweep | prepare``.

    python -m taravln_local.eval run --dataset demo --output_path out/demo --model random
    python -m taravln_local.eval score --dataset DIR --runs runs/qualitative_experiment --output_path out/s
    python -m taravln_local.eval report --inputs out/demo out/other --output_path out/report
    python -m taravln_local.eval sweep --config eval/demo.toml
    python -m taravln_local.eval prepare --videos clips/ --labels labels.jsonl --output_path my_a2a [--check]

What each exit code means is explained once, in docs/commands.md ("Exit codes"); ``main`` returns them.
Every flag of every command: docs/cli.md, generated from :func:`build_parser` (:mod:`.flag_reference`).
"""

from __future__ import annotations

import argparse
import logging
import sys

from taravln_local.backends.base import BackendError
from taravln_local.config.run_config import RunConfig, add_arguments, config_from_args
from taravln_local.config.fields import input_keys
from taravln_local.errors import IncompleteRun, UsageError
from taravln_local.commands.run_command import run_evaluation
from taravln_local.commands.prepare_command import PrepareConfig, run_prepare
from taravln_local.commands.report_command import ReportConfig, report_command
from taravln_local.commands.score_command import ScoreConfig, score_runs
from taravln_local.commands.sweep_command import NOT_FOR_VARIANTS, SWEEP_OPTIONS, SweepConfig, run_sweep


class _StderrHandler(logging.StreamHandler):
    """Writes to whatever ``sys.stderr`` is now (a test's capture, a redirected stream), not the one at setup."""

    @property
    def stream(self):  # type: ignore[override]
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def configure_logging(level: int = logging.INFO) -> None:
    """The package's messages as ``[taravln] ...`` lines on stderr; configured once, by the CLI."""
    logger = logging.getLogger("taravln_local")
    if not any(isinstance(h, _StderrHandler) for h in logger.handlers):
        handler = _StderrHandler()
        handler.setFormatter(logging.Formatter("[taravln] %(message)s"))
        logger.addHandler(handler)
    logger.setLevel(level)
    logger.propagate = False


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m taravln_local.eval",
                                     description="T-araVLN on the A2A benchmark with local models")
    sub = parser.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run the pipeline on a dataset and evaluate it")
    add_arguments(run, RunConfig)
    run.add_argument("--config", help="TOML/JSON file with the same keys (command line wins)")
    score = sub.add_parser("score", help="score finished runs (the authors' layout or ours)")
    add_arguments(score, ScoreConfig)
    report = sub.add_parser("report", help="tables, charts and episode timelines of finished output folders")
    add_arguments(report, ReportConfig)
    sweep = sub.add_parser("sweep", help="run every variant of an experiment file, each model loaded once, "
                           "then the report", description="run's other options apply to every variant")
    add_arguments(sweep, SweepConfig)
    add_arguments(sweep, RunConfig, skip=NOT_FOR_VARIANTS)
    prepare = sub.add_parser("prepare", help="videos + time-stamped labels -> A2A episodes (--check: validate a dataset)")
    add_arguments(prepare, PrepareConfig)
    return parser


def _sweep(ns: argparse.Namespace) -> None:
    run_names = input_keys(RunConfig) - set(NOT_FOR_VARIANTS)
    run_sweep(SweepConfig(**{k: v for k, v in vars(ns).items() if k in SWEEP_OPTIONS}),
              {k: v for k, v in vars(ns).items() if k in run_names})


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    ns = parser.parse_args(argv)
    configure_logging()
    try:
        if ns.command == "run":
            run_evaluation(config_from_args(ns, RunConfig))
        elif ns.command == "report":
            report_command(config_from_args(ns, ReportConfig))
        elif ns.command == "sweep":
            _sweep(ns)
        elif ns.command == "prepare":
            return run_prepare(config_from_args(ns, PrepareConfig))
        else:
            score_runs(config_from_args(ns, ScoreConfig))
    except (UsageError, BackendError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except IncompleteRun as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 3
    except KeyboardInterrupt:
        print("interrupted: finished episodes are saved; run the same command again to resume", file=sys.stderr)
        return 130
    return 0
