import pytest

from taravln_local.protocol.revisions import REVISIONS
from taravln_local.timecode import HORIZONS, Timecode, horizon_tara, longest_horizon, to_seconds


def test_authors_conversion_quirks():
    assert to_seconds("4'2") == 4.2
    assert to_seconds("1'10") == 2.0  # int(S) + int(T)/10, as upstream
    assert to_seconds("12'8") == 12.8
    with pytest.raises(ValueError):
        to_seconds("3.2")


def test_grid_and_horizon():
    assert str(Timecode(4, 2)) == "4'2" and Timecode(4, 2).value == 4.2
    assert str(Timecode(0, 8).next()) == "1'0"
    assert [str(t) for t in horizon_tara(0.8)] == ["0'0", "0'2", "0'4", "0'6", "0'8"]
    # sst 2.9 -> frames 0'0 .. 2'8, i.e. 5 * (int(sst) + 1) steps
    h = horizon_tara(2.9)
    assert len(h) == 15 and str(h[0]) == "0'0" and str(h[-1]) == "2'8"


def test_the_longest_horizon_covers_every_revision():
    """``longest_horizon`` (what the demo set and ``prepare`` write) reads timecode's horizons; they must be
    exactly the revisions' horizons, so a new revision with a new horizon cannot be left out of it."""
    assert {r.horizon for r in REVISIONS.values()} == set(HORIZONS)
    for sst in (0.8, 6.2, 6.8, 7.0, 7.6):
        assert longest_horizon(sst) == max((r.horizon(sst) for r in REVISIONS.values()), key=len)
