"""The authors' run layout, both ways: export our records, read theirs back for ``score``.

    runs/<exp>/<episode>/after_instruction.json   list, appended per translator call (indent 2)
    runs/<exp>/<episode>/STL.json                 the parsed subtask list (indent 3)
    runs/<exp>/<episode>/log.json                 state snapshots, one compact line per subtask list
    runs/<exp>/<episode>/predict.json             per-step predictions with judges (indent 3)
    runs/<exp>/<episode>/evaluate.json            metrics (indent 3), only for scored episodes
    runs/<exp>/<episode>/taravln_episode.json     ours: what the authors' files cannot say
    runs/<exp>/<episode>/IMAC_instruction.json    --method imac: the repair answer (indent 2)
    runs/<exp>/<episode>/IMAC_STL.json            --method imac: one entry per check answer (indent 2)

For ``--method imac`` STL.json holds the list as the authors' file ends: with every rewrite of the checks
applied (the record keeps the list as built, and the rewrites beside it).

The authors' layout has no way to say that an episode was lost (their pipeline just leaves a partial
folder) or that a run stopped calling the model early. An export therefore adds
``taravln_episode.json`` (status, abort reason and stage, why the decisions ended, the authors'
call count, and the instruction the model read beside the clean one of an A2A-MI run); the authors' own
folders have none, and are read as complete runs of their loop.

``run --export_upstream`` then ``score`` on the exported folder gives back the run's records on every
field these files hold (a test).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from taravln_local.errors import EpisodeAborted
from taravln_local.protocol.revisions import REVISIONS
from taravln_local.record import EpisodeRecord, StepRecord
from taravln_local.text_safety import dumps

SIDECAR = "taravln_episode.json"
_SIDECAR_FIELDS = ("status", "abort_reason", "abort_stage", "upstream_exception", "end_reason",
                   "n_decision_calls_upstream", "n_decision_calls_upstream_range",
                   # A2A-MI: the text the model read and the clean one (after_instruction.json holds neither
                   # when the translator is off, and never the clean one)
                   "before_instruction", "clean_instruction")


def _dump(path: Path, data: Any, indent: int) -> None:
    path.write_text(dumps(data, indent=indent), encoding="utf-8")


def format_log(log: list[dict]) -> str:
    """log.json as the authors rewrite it: each entry's subtask list on one line."""
    parts = []
    for entry in log:
        items = ",".join("{" + ",".join(f"{json.dumps(k)}: {dumps(v)}"  # a model's NaN step as null
                                        for k, v in item.items()) + "}" for item in entry["subtask_list"])
        parts.append('  {\n    "time": ' + json.dumps(entry["time"]) + ',\n    "subtask_list": [' + items + "]\n  }")
    return "[\n" + ",\n".join(parts) + "\n]"


# ------------------------------------------------------------------------------------------- export
def _extra_keys(variant: str | None) -> bool:
    rev = REVISIONS.get(variant or "tara")
    return rev is None or rev.evaluate_extra_keys


def imac_instruction(repair: dict) -> dict:
    """IMAC_instruction.json as the authors' ``IMAC()`` writes it: ``None``/``None.`` is written ``None.``,
    a mistake comes with its corrected instruction."""
    mistake = repair.get("mistake")
    if mistake in ("None", "None."):
        return {"mistake": "None.", "decision_summary": repair.get("decision_summary")}
    return {"mistake": mistake, "corrected_instruction": repair.get("corrected_instruction"),
            "decision_summary": repair.get("decision_summary")}


def imac_checks(checks: list[dict]) -> list[dict]:
    """IMAC_STL.json: per check answer the time, the mistake and the subtask (original and corrected when
    the answer reported a mistake), as the authors' ``IMAC()`` appends them."""
    out = []
    for c in checks:
        if c.get("mistake") in ("None", "None."):
            out.append({"time_step": c.get("time"), "mistake": c.get("mistake"), "subtask": c.get("subtask"),
                        "decision_summary": c.get("decision_summary")})
        else:
            out.append({"time_step": c.get("time"), "mistake": c.get("mistake"), "original_subtask": c.get("subtask"),
                        "corrected_subtask": c.get("corrected_subtask"), "decision_summary": c.get("decision_summary")})
    return out


def final_subtask_list(record: EpisodeRecord) -> list | None:
    """The subtask list with the checks' rewrites applied in order (each to the first subtask of its step)."""
    if record.subtask_list is None or not record.subtask_rewrites:
        return record.subtask_list
    items = [dict(s) if isinstance(s, dict) else s for s in record.subtask_list]
    for rw in record.subtask_rewrites:
        item = next((s for s in items if isinstance(s, dict) and s.get("step") == rw.get("step")), None)
        if item is not None:
            item["subtask"] = rw.get("after")
    return items


def export_episode(record: EpisodeRecord, dest: Path, exp: str) -> None:
    d = dest / record.episode_id
    d.mkdir(parents=True, exist_ok=True)
    if record.repair is not None and record.repair.get("raw") is not None:
        _dump(d / "IMAC_instruction.json", imac_instruction(record.repair), indent=2)
    if record.checks:
        _dump(d / "IMAC_STL.json", imac_checks(record.checks), indent=2)
    if record.after_instruction is not None:
        _dump(d / "after_instruction.json", [{
            "episode_id": record.episode_id, "before_instruction": record.before_instruction,
            "after_instruction": record.after_instruction, "translator_thought": record.translator_thought,
        }], indent=2)
    if record.subtask_list is not None:
        _dump(d / "STL.json", final_subtask_list(record), indent=3)
    if record.state_log is not None:
        (d / "log.json").write_text(format_log(record.state_log), encoding="utf-8")
    predict = [{"time": s.time, "action": s.action, "thought": s.thought, "state": s.state,
                "judge": s.judge if s.judge is not None else "null"} for s in record.steps]
    _dump(d / "predict.json", predict, indent=3)
    if record.ok:
        evaluate = {"exp": exp, "episode_id": record.episode_id, "SR": record.SR, "NE": record.NE,
                    "ISR": record.ISR, "stop_t": record.stop_t}
        if _extra_keys(record.protocol_variant):  # the June-2025 evaluator writes no type (§5)
            evaluate.update(type=record.type, path_length=record.path_length,
                            label_stop_time=record.label_stop_time)
        _dump(d / "evaluate.json", evaluate, indent=3)
    _dump(d / SIDECAR, {k: getattr(record, k) for k in _SIDECAR_FIELDS}, indent=2)


def export_run(records: list[EpisodeRecord], dest: Path) -> Path:
    """Write every record under ``dest`` (= ``runs/<exp>``); the exp name is the folder name."""
    dest.mkdir(parents=True, exist_ok=True)
    for record in records:
        export_episode(record, dest, dest.name)
    return dest


# --------------------------------------------------------------------------------------------- read
def _read_json(path: Path, episode_id: str, kind: type, required: bool = True) -> Any:
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        if not required:
            return None
        raise EpisodeAborted(f"{episode_id}: {path.name}: missing ({path})", "FileNotFoundError") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise EpisodeAborted(f"{episode_id}: {path.name}: unreadable JSON ({exc})") from None
    except RecursionError:
        raise EpisodeAborted(f"{episode_id}: {path.name}: unreadable JSON (nested too deeply)") from None
    except ValueError as exc:  # an integer of over 4,300 digits: json.loads raises a bare ValueError
        raise EpisodeAborted(f"{episode_id}: {path.name}: unreadable JSON ({str(exc).split(':')[0]})") from None
    if not isinstance(data, kind):
        raise EpisodeAborted(f"{episode_id}: {path.name}: expected a JSON {kind.__name__}, got {type(data).__name__}")
    return data


def _steps(predict: list, eid: str) -> list[StepRecord]:
    steps = []
    for i, p in enumerate(predict):
        if not isinstance(p, dict) or not isinstance(p.get("time"), str):
            raise EpisodeAborted(f"{eid}: predict.json: entry {i} has no time string")
        steps.append(StepRecord(p["time"], p.get("action"), p.get("state"), p.get("thought")))
    return steps


def _check_log(log: list, eid: str) -> None:
    for i, entry in enumerate(log):
        if not isinstance(entry, dict) or "time" not in entry or not isinstance(entry.get("subtask_list"), list):
            raise EpisodeAborted(f"{eid}: log.json: entry {i} lacks time/subtask_list")


def read_upstream_episode(run_dir: Path, record: EpisodeRecord) -> None:
    """Fill ``record`` from one episode's files; raises :class:`EpisodeAborted` naming a missing or
    malformed one (an empty folder, as the authors' ``home.py`` leaves after a label error, has no
    predict.json). An episode our export marked aborted is read as far as its files go, then aborted."""
    eid = run_dir.name
    sidecar = _read_json(run_dir / SIDECAR, eid, dict, required=False) or {}
    lost = sidecar.get("status") == "aborted"
    predict = _read_json(run_dir / "predict.json", eid, list, required=not lost)
    log = _read_json(run_dir / "log.json", eid, list, required=not lost)
    stl = _read_json(run_dir / "STL.json", eid, list, required=not lost)
    record.steps = _steps(predict or [], eid)
    if log is not None:
        _check_log(log, eid)
    record.state_log, record.subtask_list = log, stl
    record.subtask_count_stl = len(stl) if stl is not None else None
    items = _read_json(run_dir / "after_instruction.json", eid, list, required=False)
    if items:
        after = items[-1] if isinstance(items[-1], dict) else {}  # appended per call: the last wins
        record.after_instruction = after.get("after_instruction")
        record.translator_thought = after.get("translator_thought")
    record.n_decision_calls = len(record.steps)
    if not sidecar:  # the authors' own run: their loop made exactly these calls
        record.end_reason = "upstream"
        record.n_decision_calls_upstream = len(record.steps)
        record.n_decision_calls_upstream_range = [len(record.steps), len(record.steps)]
        return
    for name in ("before_instruction", "clean_instruction"):  # older exports have neither
        if isinstance(sidecar.get(name), str):
            setattr(record, name, sidecar[name])
    record.end_reason = sidecar.get("end_reason")
    record.n_decision_calls_upstream = sidecar.get("n_decision_calls_upstream")
    record.n_decision_calls_upstream_range = sidecar.get("n_decision_calls_upstream_range")
    if lost:
        record.abort(EpisodeAborted(sidecar.get("abort_reason") or "aborted in the run",
                                    sidecar.get("upstream_exception")), sidecar.get("abort_stage") or "decide")
