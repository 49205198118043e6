"""Progress lines: the ETA is the pace since the first update."""

from __future__ import annotations

import io

import parsph.progress as progress_mod
from parsph.progress import Progress


def _lines(monkeypatch, updates, t_end=10.0):
    """Feed ``updates`` = [(wall, t), ...] to a log-mode Progress; its output lines."""
    clock = iter([0.0] + [w for w, _ in updates])
    monkeypatch.setattr(progress_mod.time, "perf_counter", lambda: next(clock))
    out = io.StringIO()
    bar = Progress(t_end, stream=out, log_every=0.0)
    for step, (_, t) in enumerate(updates, start=1):
        bar.update(t, 0.01, 100, step)
    return out.getvalue().splitlines()


def test_eta_leaves_out_the_first_steps_compilation(monkeypatch):
    """First step done at 15 s wall (compiling), then 1 s of simulated time per wall
    second: at t = 3 s, 7 s are left, not the 45 s the average since the start gives."""
    lines = _lines(monkeypatch, [(15.0, 1.0), (17.0, 3.0)])
    assert lines[0].endswith("eta=? s")
    assert "wall=17.0 s eta=7.0 s" in lines[1]


def test_eta_after_a_restart_counts_only_this_run(monkeypatch):
    """Restarted at t = 8 s of 10: the time already simulated does not speed the ETA."""
    lines = _lines(monkeypatch, [(5.0, 8.0), (6.0, 8.5), (7.0, 10.0)])
    assert lines[1].endswith("eta=3.0 s") and lines[2].endswith("eta=0.0 s")


def test_a_huge_eta_is_written_in_three_digits(monkeypatch):
    lines = _lines(monkeypatch, [(1.0, 1.0), (2.0, 2.0)], t_end=1e9)
    assert lines[1].endswith("eta=1e+09 s")


def test_disabled_progress_writes_nothing():
    out = io.StringIO()
    bar = Progress(1.0, enabled=False, stream=out, log_every=0.0)
    bar.update(0.5, 0.1, 1, 1, force=True)
    bar.note("x")
    bar.close()
    assert out.getvalue() == ""


def test_a_stream_that_cannot_take_the_progress_ends_it_not_the_run():
    """``parsph run | head -1``: the closed pipe's BrokenPipeError ended the run with no
    summary, gauges or snapshot; now the reporting stops and the run goes on."""

    class Closed(io.StringIO):
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

    p = Progress(t_end=1.0, stream=Closed(), log_every=0.0)
    p.update(0.1, 0.01, 10, 1)  # no exception
    assert not p.enabled
    p.note("checkpoint written")
    p.update(0.2, 0.01, 10, 2, force=True)
    p.close()


def test_a_stdout_closed_from_the_start_reports_nothing(monkeypatch):
    """``parsph run ... >&-``: sys.stdout is None, and the first update raised."""
    monkeypatch.setattr("sys.stdout", None)
    p = Progress(t_end=1.0, log_every=0.0)
    assert not p.enabled
    p.update(0.1, 0.01, 10, 1)
    p.note("nothing")
    p.close()
