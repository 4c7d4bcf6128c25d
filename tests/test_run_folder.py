"""``RunFolder`` and the world's collectives, without a run (issue 18): the pieces ``commands/run_command.py`` is built on.

- a plain process appends straight to samples_a2a.jsonl, a launched run's ranks each to their own part file,
  every record stamped with the run's hash; the claim folds in a killed run's parts; rank 0 and the other
  ranks hold different lock files;
- in one process the collectives are identities: a step just runs (its errors raised as they are), the share
  is the whole to-do list counted from what was done before, the profile is the process's own.
"""

from __future__ import annotations

import pytest

from taravln_local.data_parallel import SingleProcess
from taravln_local.errors import UsageError
from taravln_local.outputs.layout import FolderLayout
from taravln_local.outputs.run_folder import RunFolder
from taravln_local.profiling import Profiler
from taravln_local.record import EpisodeRecord


def _record(eid: str) -> EpisodeRecord:
    return EpisodeRecord(eid, eid.split("_")[0], before_instruction="go")


def test_one_process_writes_the_samples_file_and_ranks_their_part_files(tmp_path):
    folder = RunFolder(tmp_path / "out")
    folder.writer(0, 1, "h1").append(_record("farm_1"))
    folder.writer(1, 2, "h1").append(_record("farm_2"))
    layout = FolderLayout(tmp_path / "out")
    assert layout.samples.is_file() and layout.parts() == [layout.part(1)]
    assert set(folder.done("h1")) == {"farm_1"}  # the part is not in the samples file until the fold
    assert [r.episode_id for r in folder.run_log().records()] == ["farm_1", "farm_2"]
    assert folder.fold() == 1 and layout.parts() == []
    assert {e: r.config_hash for e, r in folder.done("h1").items()} == {"farm_1": "h1", "farm_2": "h1"}


def test_claim_writes_run_config_and_folds_a_killed_runs_parts(tmp_path):
    folder = RunFolder(tmp_path / "out")
    folder.writer(3, 4, "h1").append(_record("farm_3"))
    folder.claim("h1", {"model": "random"}, resume=True)
    assert folder.read_run_config() == {"config_hash": "h1", "config": {"model": "random"}}
    assert set(folder.done("h1")) == {"farm_3"} and folder.layout.parts() == []


def test_each_rank_holds_its_own_lock_file(tmp_path):
    folder = RunFolder(tmp_path / "out")
    with folder.lock("run", rank=0), folder.lock("run", rank=2):
        with pytest.raises(UsageError, match="in use by another run"):
            with RunFolder(tmp_path / "out").lock("run"):
                pass
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == [".taravln.lock", ".taravln.rank2.lock"]


def test_in_one_process_the_collectives_are_identities():
    world = SingleProcess((UsageError,))
    assert world.on_main(lambda a, b: a + b, 1, 2) == 3
    undone: list[int] = []
    assert world.on_every(lambda: 5, undo=undone.append) == 5 and undone == []
    with pytest.raises(UsageError, match="bad"):
        world.on_every(lambda: (_ for _ in ()).throw(UsageError("bad")))
    share = world.share(["b", "c"], n_selected=3)
    assert (share.mine, share.total, share.already) == (["b", "c"], 3, 1)
    profile = world.pooled_profile(Profiler())
    assert "world_size" not in profile and {"decide", "wall_s", "device"} <= set(profile)


# ------------------------------------------------------------- issue 29, item 3: no NaN / Infinity on disk
def _strict(text: str):
    """JSON as a strict reader (JavaScript's JSON.parse) reads it: NaN and Infinity are not JSON."""
    import json

    def refuse(token: str):
        raise ValueError(f"not JSON: {token}")
    return json.loads(text, parse_constant=refuse)


def test_the_folders_json_writers_never_write_nan_or_infinity(tmp_path, caplog):
    """A model's faithful subtask list may hold ``"step": NaN`` (the authors' json.loads reads it); a library may
    compute one. Was: the bare tokens NaN / Infinity in samples_a2a.jsonl, results.json, first_requests.json."""
    import math

    from taravln_local.outputs.results import write_json
    from taravln_local.outputs.upstream import format_log

    folder = RunFolder(tmp_path / "out")
    record = _record("farm_1")
    record.subtask_list = [{"step": math.nan, "subtask": "go"}, {"step": math.inf, "subtask": "stop"}]
    folder.writer(0, 1, "h1").append(record)
    layout = FolderLayout(tmp_path / "out")
    line = layout.samples.read_text().strip()
    assert _strict(line)["subtask_list"] == [{"step": None, "subtask": "go"}, {"step": None, "subtask": "stop"}]
    assert folder.done("h1")["farm_1"].subtask_list[0]["step"] is None  # read back as written
    write_json(tmp_path / "x.json", {"config": {"temperature": math.inf}, "results": {"all": {"NE": -math.inf}}})
    assert _strict((tmp_path / "x.json").read_text()) == {"config": {"temperature": None}, "results": {"all": {"NE": None}}}
    assert "x.json: non-finite numbers written as null: config.temperature, results.all.NE" in caplog.text
    assert folder.write_first_requests("h1", {"decide": {"sampling": {"temperature": math.nan}}})
    assert _strict(layout.first_requests.read_text())["stages"]["decide"]["sampling"]["temperature"] is None
    _strict(format_log([{"time": "0'0", "subtask_list": [{"step": math.nan, "state": "doing"}]}]))
