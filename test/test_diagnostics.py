"""xy_tune_common.diagnostics.LastingProblem: said after its grace, logged once per episode."""

from xy_tune_common.diagnostics import LastingProblem


class _Logger:
    def __init__(self):
        self.lines = []

    def warning(self, text):
        self.lines.append(text)


def test_a_problem_is_said_after_its_grace_and_logged_once_per_episode():
    logger = _Logger()
    watch = LastingProblem(logger)
    assert watch.report(10.0, 'no publisher on /x', 5.0) == ''        # starts the count
    assert watch.report(14.9, 'no publisher on /x', 5.0) == ''
    assert watch.report(15.0, 'no publisher on /x', 5.0) == 'no publisher on /x'
    assert watch.report(16.0, 'no publisher on /x', 5.0) == 'no publisher on /x'
    assert logger.lines == ['no publisher on /x']
    assert watch.report(17.0, 'no publisher on /y', 5.0) == 'no publisher on /y'
    assert logger.lines == ['no publisher on /x', 'no publisher on /y']
    # Gone, then back: a new episode with a new grace and a new line.
    assert watch.report(18.0, '', 5.0) == ''
    assert watch.report(19.0, 'no publisher on /x', 5.0) == ''
    assert watch.report(24.0, 'no publisher on /x', 5.0) == 'no publisher on /x'
    assert logger.lines[-1] == 'no publisher on /x' and len(logger.lines) == 3
