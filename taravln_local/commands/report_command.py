"""``python -m taravln_local.eval report``: its options (:class:`ReportConfig`) and what it prints.

    python -m taravln_local.eval report --inputs out/random out/fixed out/tara --output_path out/report
    python -m taravln_local.eval report --inputs out/agrivln out/tara --output_path out/r --episodes farm_1,farm_2
    python -m taravln_local.eval report --inputs out/agrivln out/tara --output_path out/r --baseline out/tara
    python -m taravln_local.eval report --inputs out/tara-MIa out/tara-MIn --output_path out/r --group_by instruction_field
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from taravln_local.config.fields import check_fields, option, split_list, written_config
from taravln_local.report.build import build_report
from taravln_local.report.inputs import GROUP_KEYS


@dataclass
class ReportConfig:
    inputs: list[str] = option(None, "output folders of run / score / sweep (each with results.json and "
                                     "samples_a2a.jsonl)", takes="paths")
    output_path: str = option(None, "where the report goes (tables, charts, episodes/, index.html)")
    episodes: str | None = option(None, "comma-separated episode ids to draw timelines of (default: the few "
                                        "where two runs disagree most)", takes="list")
    baseline: str | None = option(None, "the paired table's baseline row: a run's name as the report shows it, or "
                                        "its folder (default: the first input)")
    group_by: str | None = option(None, "split the method tables into one per value of this config key: "
                                        "instruction_field (runs over A2A-MI's MIa / MIn / MIv and the clean "
                                        "instruction; without it such inputs are refused)", GROUP_KEYS)

    def __post_init__(self) -> None:
        check_fields(self, ("inputs", "output_path"))

    @property
    def episode_list(self) -> list[str] | None:
        return split_list(self.episodes) or None

    def to_dict(self) -> dict[str, Any]:
        return written_config(self)


def report_command(cfg: ReportConfig) -> Path:
    index = build_report([Path(p) for p in cfg.inputs], Path(cfg.output_path), cfg.episode_list, cfg.baseline,
                         cfg.group_by)
    print(f"report: {index.resolve()}")
    return index
