"""``RunFolder`` and the world's collectives, without a run (issue 18): the pieces ``pipeline.py`` is built on.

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
