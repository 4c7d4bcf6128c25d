"""``python -m taravln_local.eval report``: its options (:class:`ReportConfig`) and what it prints.

    python -m taravln_local.eval report --inputs out/random out/fixed out/tara --output_path out/report
    python -m taravln_local.eval report --inputs out/agrivln out/tara --output_path out/r --episodes farm_1,farm_2
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from taravln_local.config import _opt, check_fields
from taravln_local.report.build import build_report


@dataclass
class ReportConfig:
    inputs: list[str] = _opt(None, "output folders of run / score / sweep (each with results.json and "
                                   "samples_a2a.jsonl)", takes="paths")
    output_path: str = _opt(None, "where the report goes (tables, charts, episodes/, index.html)")
    episodes: str | None = _opt(None, "comma-separated episode ids to draw timelines of (default: the few "
                                      "where two runs disagree most)", takes="list")

    def __post_init__(self) -> None:
        check_fields(self, ("inputs", "output_path"))

    @property
    def episode_list(self) -> list[str] | None:
        return [e.strip() for e in self.episodes.split(",") if e.strip()] if self.episodes else None

    def to_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def report_command(cfg: ReportConfig) -> Path:
    index = build_report([Path(p) for p in cfg.inputs], Path(cfg.output_path), cfg.episode_list)
    print(f"report: {index.resolve()}")
    return index
