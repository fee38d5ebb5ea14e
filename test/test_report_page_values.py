"""The report page's summary against result.json / evaluation.json values written here by hand.

Every number the page should show and every better / worse mark is worked out by hand below
(µm with three significant digits, four for the tuning circle's fitness; the change as
``100 (after - before) / before`` with one decimal; lower errors are better, a change under
0.05 % is marked neither way, gains are never marked).
"""

import json
import re
from pathlib import Path

import pytest

from xy_tune import report_page

GAINS_BEFORE = {'x': {'kpp': 460.0, 'kvp': 0.03, 'kvi': 0.6},
                'y': {'kpp': 460.0, 'kvp': 0.04, 'kvi': 0.56}}
GAINS_AFTER = {'x': {'kpp': 500.0, 'kvp': 0.06, 'kvi': 1.0},
               'y': {'kpp': 430.0, 'kvp': 0.05, 'kvi': 0.56}}

RESULT = {'mode': 'offline', 'algorithm': 'ipso', 'outcome': 'succeeded', 'evaluations': 7,
          'initial': {'gains': GAINS_BEFORE, 'fitness_mm': 6.157e-4, 'evaluation': 1},
          'best': {'gains': GAINS_AFTER, 'fitness_mm': 3.348e-4, 'evaluation': 5},
          'history': []}

EVALUATION = {
    'circle': {'radius_mm': 25.0, 'feed_mm_min': 600.0},
    'before': {'contour_error_max_mm': 0.00398, 'contour_error_rms_mm': 0.002,
               'circular_deviation_mm': 0.00423,
               'follow_error_max_mm': {'x': 0.00398, 'y': 0.00364}, 'fitness_mm': 0.0006,
               'table': {'contour_error_max_mm': 0.00491, 'contour_error_rms_mm': 0.003,
                         'circular_deviation_mm': 0.00631,
                         'follow_error_max_mm': {'x': 0.0052, 'y': 0.0047},
                         'fitness_mm': 0.0008}},
    'after': {'contour_error_max_mm': 0.00214, 'contour_error_rms_mm': 0.0025,
              'circular_deviation_mm': 0.00423,
              'follow_error_max_mm': {'x': 0.00197, 'y': 0.004}, 'fitness_mm': 0.00060012,
              'table': {'contour_error_max_mm': 0.00339, 'contour_error_rms_mm': 0.0033,
                        'circular_deviation_mm': 0.00493,
                        'follow_error_max_mm': {'x': 0.0026, 'y': 0.0094},
                        'fitness_mm': 0.00072}}}

# (label, before, after, change, class) by hand; class None: neither better nor worse.
EXPECTED_GAINS = [
    ('KXpp [1/s]', '460', '500', '+8.7 %', None),
    ('KXvp [V·s/mm]', '0.03', '0.06', '+100.0 %', None),
    ('KXvi [V/mm]', '0.6', '1', '+66.7 %', None),
    ('KYpp [1/s]', '460', '430', '-6.5 %', None),
    ('KYvp [V·s/mm]', '0.04', '0.05', '+25.0 %', None),
    ('KYvi [V/mm]', '0.56', '0.56', '+0.0 %', None)]
EXPECTED_FITNESS = ('0.6157', '0.3348', '-45.6 %', 'better')
EXPECTED_FEEDBACK = [
    ('max contour error', '3.98', '2.14', '-46.2 %', 'better'),
    ('RMS contour error', '2.00', '2.50', '+25.0 %', 'worse'),
    ('circular deviation (ISO 230-4)', '4.23', '4.23', '+0.0 %', None),
    ('max X following error', '3.98', '1.97', '-50.5 %', 'better'),
    ('max Y following error', '3.64', '4.00', '+9.9 %', 'worse'),
    ('RMS tracking error (eq. 11)', '0.600', '0.600', '+0.0 %', None)]
EXPECTED_TABLE = [
    ('max contour error', '4.91', '3.39', '-31.0 %', 'better'),
    ('RMS contour error', '3.00', '3.30', '+10.0 %', 'worse'),
    ('circular deviation (ISO 230-4)', '6.31', '4.93', '-21.9 %', 'better'),
    ('max X following error', '5.20', '2.60', '-50.0 %', 'better'),
    ('max Y following error', '4.70', '9.40', '+100.0 %', 'worse'),
    ('RMS tracking error (eq. 11)', '0.800', '0.720', '-10.0 %', 'better')]

ROW = re.compile(r'<tr><td class="label">([^<]*)</td><td>([^<]*)</td><td>([^<]*)</td>'
                 r'<td(?: class="(better|worse)")?>([^<]*)</td></tr>')
GROUP = re.compile(r'<tr class="group"><td colspan="4">([^<]*)</td></tr>')


def summary_groups(page: str) -> dict[str, list[tuple]]:
    """Return the summary table's rows by group heading: (label, before, after, change, class)."""
    table = page[page.index('<table id="summary">'):]
    table = table[:table.index('</table>')]
    groups: dict[str, list[tuple]] = {}
    current = None
    for line in table.splitlines():
        group = GROUP.fullmatch(line)
        if group:
            current = groups.setdefault(group.group(1), [])
            continue
        row = ROW.fullmatch(line)
        if row and current is not None:
            label, before, after, kind, change = row.groups()
            current.append((label, before, after, change, kind))
    return groups


def _write(directory: Path, result=RESULT, evaluation=EVALUATION) -> str:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / 'result.json').write_text(json.dumps(result))
    (directory / 'evaluation.json').write_text(json.dumps(evaluation))
    return report_page.write_report_page(directory, figures=False).read_text(encoding='utf-8')


def _group(groups, start):
    found = [rows for heading, rows in groups.items() if heading.startswith(start)]
    assert len(found) == 1, (start, list(groups))
    return found[0]


def test_the_summary_shows_the_hand_computed_numbers_and_marks(tmp_path):
    groups = summary_groups(_write(tmp_path / 'run'))
    assert groups['gains'] == EXPECTED_GAINS
    label = 'fitness (eq. 11, RMS tracking error, at the feedback) [µm]'
    assert groups['tuning circle'] == [(label, *EXPECTED_FITNESS)]
    where = 'evaluation circle R = 25 mm, 600 mm/min, '
    assert _group(groups, where + 'at the loop feedback') == EXPECTED_FEEDBACK
    assert _group(groups, where + 'at the table') == EXPECTED_TABLE


def test_a_worse_tuning_result_is_marked_worse(tmp_path):
    result = {**RESULT, 'initial': {**RESULT['initial'], 'fitness_mm': 3.348e-4},
              'best': {**RESULT['best'], 'fitness_mm': 6.157e-4}}
    evaluation = {'circle': EVALUATION['circle'], 'before': EVALUATION['after'],
                  'after': EVALUATION['before']}
    groups = summary_groups(_write(tmp_path / 'run', result, evaluation))
    label = 'fitness (eq. 11, RMS tracking error, at the feedback) [µm]'
    # (0.6157 - 0.3348) / 0.3348 = +83.9 %
    assert groups['tuning circle'] == [(label, '0.3348', '0.6157', '+83.9 %', 'worse')]
    feedback = _group(groups, 'evaluation circle R = 25 mm, 600 mm/min, at the loop feedback')
    # (3.98 - 2.14) / 2.14 = +86.0 %; (2.00 - 2.50) / 2.50 = -20.0 %
    assert feedback[0] == ('max contour error', '2.14', '3.98', '+86.0 %', 'worse')
    assert feedback[1] == ('RMS contour error', '2.50', '2.00', '-20.0 %', 'better')
    table = _group(groups, 'evaluation circle R = 25 mm, 600 mm/min, at the table')
    # (4.91 - 3.39) / 3.39 = +44.8 %
    assert table[0] == ('max contour error', '3.39', '4.91', '+44.8 %', 'worse')


@pytest.mark.parametrize('before, after, shown, change, kind', [
    (1.0e-3, 1.0004e-3, '1.000', '+0.0 %', None),     # +0.04 %: under the mark's threshold
    (1.0e-3, 1.0006e-3, '1.001', '+0.1 %', 'worse'),  # +0.06 %
    (1.0e-3, 0.9994e-3, '0.9994', '-0.1 %', 'better'),  # -0.06 %
    (0.0, 1.0e-3, '1.000', '', None),                 # no relative change from zero
    (None, 1.0e-3, '1.000', 'n/a', None),             # not measured before
])
def test_small_changes_zero_and_missing_values(tmp_path, before, after, shown, change, kind):
    result = {**RESULT, 'initial': {**RESULT['initial'], 'fitness_mm': before},
              'best': {**RESULT['best'], 'fitness_mm': after}}
    groups = summary_groups(_write(tmp_path / 'run', result))
    _, shown_before, shown_after, shown_change, shown_kind = groups['tuning circle'][0]
    assert (shown_change, shown_kind) == (change, kind)
    assert shown_after == shown
    assert shown_before == {1.0e-3: '1.000', 0.0: '0.000', None: 'n/a'}[before]


def test_a_canceled_run_s_column_says_best_so_far_and_no_circle_says_why(tmp_path):
    directory = tmp_path / 'run'
    directory.mkdir()
    (directory / 'result.json').write_text(json.dumps({**RESULT, 'outcome': 'canceled'}))
    page = report_page.write_report_page(directory, figures=False).read_text(encoding='utf-8')
    assert '<th>best so far (IPSO run canceled)</th>' in page and '<th>after IPSO</th>' not in page
    assert 'no evaluation circle (evaluation.json is missing' in page
    groups = summary_groups(page)
    assert groups['tuning circle'][0][1:] == EXPECTED_FITNESS
    assert not any(heading.startswith('evaluation circle') for heading in groups)
