import pytest

from taravln_local.timecode import Timecode, horizon_tara, to_seconds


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
