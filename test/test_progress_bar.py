"""The console's progress bar: counts, um, time left, and messages above the bar."""

import io
import re

from xy_tune.outputs import ProgressBar


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def _screen(text: str) -> list[str]:
    """Replay carriage returns and erase-line codes: the lines a terminal would show."""
    lines, current = [], ''
    for token in re.split(r'(\r|\n|\x1b\[K)', text):
        if token == '\r':
            current = ''
        elif token == '\n':
            lines.append(current)
            current = ''
        elif token != '\x1b[K':
            current += token
    return lines + [current]


def test_the_bar_counts_like_result_json_and_shows_um_and_the_time_left(monkeypatch):
    clock = iter([100.0, 110.0, 130.0])
    monkeypatch.setattr('xy_tune.outputs.time.monotonic', lambda: next(clock))
    stream = Terminal()
    bar = ProgressBar(301, stream)
    bar.update(1, 6.157e-4)
    bar.update(151, 3.5e-4)
    screen = _screen(stream.getvalue())
    assert screen[-1].endswith('151/301 evaluations, best fitness 0.35 um, 30 s, 30 s left')


def test_a_message_goes_above_the_bar_and_the_bar_is_drawn_again():
    stream = Terminal()
    bar = ProgressBar(10, stream)
    bar.update(3, 1e-3)
    bar.message('xy_tune online: warning: /x/axis_sim: tripped: I2t')
    bar.update(4, 1e-3)
    bar.close()
    screen = [line for line in _screen(stream.getvalue()) if line]
    assert screen[0] == 'xy_tune online: warning: /x/axis_sim: tripped: I2t'
    assert len(screen) == 2 and screen[1].startswith('[############') and '4/10' in screen[1]


def test_off_a_terminal_whole_lines_every_tenth():
    stream = io.StringIO()
    bar = ProgressBar(100, stream)
    for done in range(1, 101):
        bar.update(done, 2e-4)
    lines = stream.getvalue().splitlines()
    assert len(lines) == 11 and all('\r' not in line for line in lines)
    assert lines[-1].startswith('[' + '#' * 30 + '] 100/100 evaluations, best fitness 0.2 um')
