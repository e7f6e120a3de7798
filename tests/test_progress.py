"""The one progress bar (jaxves.progress): runs in simulated time, sweeps in members."""
import io

from jaxves import progress


def test_progress_bar_reports_eta():
    stream = io.StringIO()
    bar = progress.ProgressBar(10.0, stream=stream)
    bar(2.0, 10.0)
    bar(4.0, 10.0)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 2 and "ETA --:--" in lines[0] and "40.0%" in lines[1] and "ETA 00:" in lines[1]
    assert "t =    4.000 / 10 t_c" in lines[1]


def test_progress_bar_counts_members_with_a_note():
    stream = io.StringIO()
    bar = progress.ProgressBar(576, stream=stream, label=progress.MEMBERS)
    bar.update(16, note="chunk 0: 16 members in 9.1 s, 0 failed")
    bar.close()  # not a terminal: nothing to end
    line = stream.getvalue()
    assert line.count("\n") == 1 and "16 / 576 members" in line and "2.8%" in line
    assert line.rstrip().endswith("chunk 0: 16 members in 9.1 s, 0 failed")


class _Terminal(io.StringIO):
    def isatty(self):
        return True


def test_progress_bar_redraws_in_place_on_a_terminal():
    stream = _Terminal()
    bar = progress.ProgressBar(2.0, stream=stream)
    bar(1.0, 2.0)
    bar(2.0, 2.0)
    bar.close()
    text = stream.getvalue()
    assert text.count("\r") == 2 and text.endswith("\n") and text.count("\n") == 1
