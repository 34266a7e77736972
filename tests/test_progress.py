"""``fastscc_ctrl._progress``: in a log (not a terminal) a long run writes lines, never nothing."""

import io

import pytest

from fastscc_ctrl._progress import LineProgress, progress_bar


def test_lines_in_a_log():
    log = io.StringIO()
    with progress_bar(4, "closed loops", "frame", stream=log, interval=0.0) as bar:
        assert isinstance(bar, LineProgress)
        for _ in range(4):
            bar.update(1)
    lines = log.getvalue().splitlines()
    # a start line, one per update before the last (interval 0), a closing line
    assert lines[0] == "closed loops: 4 frames to go"
    assert [x.split(" (")[0] for x in lines[1:4]] == [f"closed loops: {i}/4 frames" for i in (1, 2, 3)]
    assert lines[4].startswith("closed loops: 4/4 frames in ") and len(lines) == 5


def test_no_closing_line_after_an_error():
    log = io.StringIO()
    with pytest.raises(KeyboardInterrupt):
        with progress_bar(10, "sweep", "run", stream=log, interval=3600.0) as bar:
            bar.update(2)
            raise KeyboardInterrupt
    assert log.getvalue().splitlines() == ["sweep: 10 runs to go"]
