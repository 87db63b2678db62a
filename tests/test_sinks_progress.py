"""The progress sink: a bar on a terminal, otherwise a log line at most every ``interval`` seconds."""

import logging
from types import SimpleNamespace

from torchparam.sinks import Progress, progress_line


class FakeClock:
    def __init__(self):
        self.now = 100.0

    def __call__(self):
        return self.now


def drive(progress, clock, seconds_per_step, steps, start=0):
    exp = SimpleNamespace(t=start, steps=steps)
    progress.on_start(exp)
    for _ in range(steps - start):
        clock.now += seconds_per_step
        exp.t += 1
        progress.on_steps(exp, exp.t - 1, 1)
    progress.on_end(exp, "ok")


def test_progress_line_reports_step_share_rate_and_time_left():
    assert progress_line(2500, 10000, 2500, 50.0) == "step 2500/10000 (25.0%), 50.0 steps/s, about 2m30s left"
    # 290,000 steps left at 30 steps/s: 9667 s
    assert progress_line(10000, 300000, 10000, 1000 / 3) == (
        "step 10000/300000 (3.3%), 30.0 steps/s, about 2h41m07s left")
    assert progress_line(0, 10, 0, 0.0) == "step 0/10 (0.0%), 0.0 steps/s"


def test_without_a_terminal_it_logs_at_most_once_per_interval(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="torchparam"):
        drive(Progress(True, tty=False, interval=60.0, clock=clock), clock, seconds_per_step=1.0, steps=200)
    lines = [r.getMessage() for r in caplog.records if r.name == "torchparam"]
    # 200 s of steps, a line when 60 s have passed since the last: at steps 60, 120 and 180
    assert lines == [progress_line(60, 200, 60, 60.0), progress_line(120, 200, 120, 120.0),
                     progress_line(180, 200, 180, 180.0)]
    assert lines[0] == "step 60/200 (30.0%), 1.0 steps/s, about 2m20s left"


def test_a_resumed_run_rates_only_this_process_steps(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="torchparam"):
        drive(Progress(True, tty=False, interval=10.0, clock=clock), clock, seconds_per_step=0.5, steps=1020,
              start=1000)
    lines = [r.getMessage() for r in caplog.records if r.name == "torchparam"]
    assert lines == ["step 1020/1020 (100.0%), 2.0 steps/s, about 0m00s left"]


def test_progress_false_logs_nothing(caplog, capsys):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="torchparam"):
        drive(Progress(False, tty=False, interval=1.0, clock=clock), clock, seconds_per_step=5.0, steps=10)
        drive(off := Progress(False, tty=True, interval=1.0, clock=clock), clock, seconds_per_step=5.0, steps=10)
    assert [r for r in caplog.records if r.name == "torchparam"] == []
    assert off.bar is None and capsys.readouterr().err == ""  # no bar drawn on a terminal either


def test_progress_on_a_terminal_draws_a_bar_that_counts_every_step_from_a_resume(caplog):
    clock = FakeClock()
    with caplog.at_level(logging.INFO, logger="torchparam"):
        drive(bar := Progress(True, tty=True, interval=1.0, clock=clock), clock, seconds_per_step=5.0, steps=10,
              start=4)
    assert (bar.bar.total, bar.bar.n) == (10, 10)  # started at 4, six steps drawn
    assert [r for r in caplog.records if r.name == "torchparam"] == []  # the bar, not log lines
