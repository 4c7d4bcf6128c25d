"""Every kind of bad episode gives one clear line naming the episode and file; the others still run."""

from __future__ import annotations

import json

from a2a_builders import write_episode
from helpers import read_results, samples_by_id
from taravln_local.eval.cli import main

GOOD = [(0, 1.1, "[WAIT]"), (1.1, 6.0, "[FORWARD]"), (6.0, 999, "[STOP]")]


def test_corrupt_episodes_are_reported_and_the_run_completes(tmp_path, capsys):
    ds = tmp_path / "ds"
    write_episode(ds, "farm_1", GOOD)
    write_episode(ds, "farm_2", [(0, 1.0, "[FORWARD]"), (1.0, 999, "[FORWARD]")])                      # no STOP
    write_episode(ds, "farm_3", [(0, 1.0, "[forward]"), (1.0, 999, "[STOP]")])                          # unknown action
    write_episode(ds, "farm_4", [(0, 1.0, "[FORWARD]"), (1.2, 999, "[STOP]")])                          # gap
    d = write_episode(ds, "farm_5", GOOD)
    (d / "label.json").write_text("[{")                                                                  # unreadable JSON
    d = write_episode(ds, "farm_6", GOOD)
    (d / "frames" / "frame_3'4.jpg").unlink()                                                           # missing frame
    d = write_episode(ds, "farm_7", GOOD)
    (d / "frames" / "frame_0'4.jpg").write_bytes(b"not a jpeg")                                         # unreadable image
    write_episode(ds, "desert_1", GOOD)                                                                  # unknown scene
    d = write_episode(ds, "farm_8", GOOD)
    (d / "info.json").write_text(json.dumps({"episode_id": "farm_8", "length": -1.0}))                  # no instruction
    write_episode(ds, "farm_9", GOOD, length=None)                                                       # no length key

    out = tmp_path / "o"
    assert main(["run", "--dataset", str(ds), "--output_path", str(out), "--model", "fixed", "--early_stop", "off"]) == 0
    err = capsys.readouterr().err
    recs = samples_by_id(out)
    assert recs["farm_1"]["status"] == "ok"
    expect = {
        "farm_2": "label.json", "farm_3": "label.json", "farm_4": "label.json", "farm_5": "label.json",
        "farm_6": "frame_3'4.jpg", "farm_7": "frame_0'4.jpg", "desert_1": "desert", "farm_8": "info.json",
    }
    for eid, where in expect.items():
        r = recs[eid]
        assert r["status"] == "aborted", eid
        assert r["abort_reason"].startswith(eid) and where in r["abort_reason"], r["abort_reason"]
        lines = [l for l in err.splitlines() if l.startswith(f"[taravln] aborted {eid}:")]
        assert len(lines) == 1, (eid, err)
    assert recs["farm_2"]["upstream_exception"] == "TypeError"  # int(None) in the authors' decide (Q23)
    # Fixed [FORWARD] never stops: no_stop, so the missing length never reaches the evaluator (Q13)
    assert recs["farm_9"]["status"] == "ok" and recs["farm_9"]["path_length"] is None
    res = read_results(out)
    assert res["n-samples"]["aborted"] == 8 and res["n-samples"]["effective"] == 2
    assert {a["episode_id"] for a in res["aborted"]} == set(expect)
