"""The stall rule (``ipso_tuner.stopping.StallRule``) and the driver's early stop, without ROS.

Every history and every expected stop below is worked out by hand beside it.
"""

import json
import math

import pytest

from xy_tune import cli
from ipso_tuner.margin_screen import MarginLimits
from ipso_tuner.run_log import Outcome
from ipso_tuner.session import TuningSession
from ipso_tuner.stopping import StallRule
from ipso_tuner.swarm import SwarmOptions
from ipso_tuner.tuner_config import TunerSettings
from ipso_tuner.tuning_run import TuningRun, run_to_end
from xy_tune_common.gains import GainBounds

from test_tuning_run import START, Scripted
from test_xy_tune import small_circle  # noqa: F401 - the module-scoped fixture


def bests_by_generation(records, generations):
    """Return a run's best fitness after generations 0 .. ``generations`` from its records."""
    bests, best = [], math.inf
    for generation in range(generations + 1):
        for record in records:
            if record['generation'] == generation and record['status'] == 'ok':
                best = min(best, record['fitness_mm'])
        bests.append(best)
    return bests


def test_the_rule_compares_the_best_now_with_the_best_g_generations_before():
    rule = StallRule(generations=2, tolerance=0.01)
    # g = 2: 1.0 -> 0.995 is 0.5 % < 1 %: stalled. g = 1 is too early whatever the values.
    assert not rule.stalled([1.0, 0.995])
    assert rule.stalled([1.0, 0.999, 0.995])
    # 1.0 -> 0.99 is exactly 1 %: not less than the tolerance, the run goes on.
    assert not rule.stalled([1.0, 0.995, 0.99])
    # Only the best G generations before counts, not the first one: 0.98 -> 0.975 is 0.51 %.
    assert rule.stalled([2.0, 1.0, 0.98, 0.979, 0.975])


def test_nothing_feasible_g_generations_before_never_stalls():
    rule = StallRule(generations=1, tolerance=0.5)
    assert not rule.stalled([math.inf, 1.0])
    assert not rule.stalled([math.nan, 1.0])
    assert rule.stalled([math.inf, 1.0, 1.0])


def test_the_stop_generation_is_the_first_that_stalls():
    rule = StallRule(generations=3, tolerance=0.001)
    bests = [5.0, 4.0, 3.0, 2.9, 2.9, 2.9, 2.8999, 2.5, 2.5]
    # g = 3: 5.0 -> 2.9; g = 4: 4.0 -> 2.9; g = 5: 3.0 -> 2.9 (3.3 %); g = 6: 2.9 -> 2.8999
    # (0.003 %): stops after generation 6, never seeing the 2.5 of generation 7.
    assert rule.stop_generation(bests) == 6
    assert StallRule(generations=3, tolerance=1e-6).stop_generation(bests) is None
    assert StallRule().stop_generation(bests) is None  # off


@pytest.mark.parametrize('generations, tolerance', [
    (-1, 0.01), (2, 0.0), (2, 1.0), (2, math.nan), (True, 0.01), (2.0, 0.01)])
def test_a_rule_that_cannot_mean_anything_is_refused(generations, tolerance):
    with pytest.raises(ValueError):
        StallRule(generations, tolerance)


def test_the_command_line_values_are_checked_against_the_node_s_ranges():
    settings = TunerSettings()
    assert StallRule.chosen(settings, None, None) == StallRule(0, 0.001)
    assert StallRule.chosen(settings, 5, 0.01) == StallRule(5, 0.01)
    with pytest.raises(ValueError, match='stall_tolerance'):
        StallRule.chosen(settings, 5, 0.9)  # the node's range ends at 0.5
    with pytest.raises(ValueError, match='stop_when_stalled'):
        StallRule.chosen(settings, 20000, None)


def _session(out, rule, generations=6, particles=2):
    return TuningSession.new(
        mode='offline', algorithm='pso', seed=3, generations=generations, particles=particles,
        bounds={'x': GainBounds(), 'y': GainBounds()}, options=SwarmOptions(), output_dir=out,
        state={'initial_gains': None, 'safe_gains': None,
               'margin_limits': MarginLimits().to_dict(), 'stall_rule': rule.to_dict()})


def test_a_stalled_run_stops_after_the_generation_the_rule_names(tmp_path):
    # Initial 1.0; generation g's two candidates give 1/(g+1) then 0.6, until generation 2,
    # after which every candidate gives 0.4: run bests 1.0, 0.5, 0.333, 0.333, 0.333 ...
    trip = Outcome('infeasible', reason='tripped')
    script = [1.0, 0.5, 0.6, 1 / 3, trip] + [0.4] * 100
    rule = StallRule(generations=2, tolerance=0.01)
    end = run_to_end(TuningRun(_session(tmp_path, rule), Scripted(script, batch_size=1)).run())
    # g = 2: 1.0 -> 0.333; g = 3: 0.5 -> 0.333; g = 4: 0.333 -> 0.333 (0 %): stop after 4.
    written = json.loads((tmp_path / 'result.json').read_text())
    assert written['stopped_stalled_after'] == 4
    assert written['evaluations'] == 1 + 4 * 2 and written['outcome'] == 'succeeded'
    assert written['stall_rule'] == {'generations': 2, 'tolerance': 0.01}
    assert end.message.startswith('stopped after generation 4 of 6: the best improved by less '
                                  'than 0.01 (relative) over the last 2 generations')
    assert end.final['source'] == 'best' and written['best']['fitness_mm'] == pytest.approx(1 / 3)
    assert [h['generation'] for h in written['history']] == [1, 2, 3, 4]


def test_without_the_rule_the_whole_budget_runs(tmp_path):
    end = run_to_end(TuningRun(_session(tmp_path, StallRule()),
                               Scripted([1.0, 0.5], batch_size=1)).run())
    assert end.result['evaluations'] == 1 + 6 * 2
    assert end.result['stopped_stalled_after'] is None
    assert end.final == {'source': 'best', 'gains': end.result['best']['gains']}
    assert end.result['initial']['gains'] == START


def test_an_offline_run_stopped_when_stalled_is_the_full_run_s_first_generations(
        small_circle, tmp_path):  # noqa: F811
    arguments = ['--generations', '12', '--particles', '3', '--seed', '5', '--no-figures',
                 '--params-file', str(small_circle)]
    whole, stopped = tmp_path / 'whole', tmp_path / 'stopped'
    assert cli.main(['offline', *arguments, '--out', str(whole)]) == 0
    assert cli.main(['offline', *arguments, '--out', str(stopped), '--stop-when-stalled', '3',
                     '--stall-tolerance', '0.01']) == 0
    full = [json.loads(line) for line in (whole / 'evaluations.jsonl').read_text().splitlines()]
    # The stop the rule must make, worked out from the full run's own records: its best after
    # each generation, and the first g >= 3 whose best is less than 1 % below g - 3's.
    bests = bests_by_generation(full, 12)
    expected = next(g for g in range(3, 13) if bests[g - 3] - bests[g] < 0.01 * bests[g - 3])
    assert expected < 12, 'this seed must stall inside the budget for the test to mean much'
    result = json.loads((stopped / 'result.json').read_text())
    assert result['stopped_stalled_after'] == expected
    lines = [json.loads(line) for line in (stopped / 'evaluations.jsonl').read_text().splitlines()]
    assert len(lines) == 1 + 3 * expected
    for line, full_line in zip(lines, full):
        line.pop('wall_time_s'), full_line.pop('wall_time_s')
        assert line == full_line
    assert result['best']['fitness_mm'] == bests[expected]
    # The stop saves the machine time of the generations not run (whole circles, bit for bit).
    whole_result = json.loads((whole / 'result.json').read_text())
    per_circle = whole_result['simulated_time_s'] / whole_result['evaluations']
    assert result['simulated_time_s'] == pytest.approx(per_circle * len(lines))
