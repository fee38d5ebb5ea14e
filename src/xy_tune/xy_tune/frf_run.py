"""
``xy_tune frf --axis x|y``: measure one axis's plant frequency response through the graph.

The axis node of the table (its params file, its namespace) is brought up alone, so the axis
stands still, and its ``~/measure_frequency_response`` action runs the drive's measurement
(docs/plant.md, section 7a). From the drive-rate records in the result the plant is estimated
again with the same code the node uses (:mod:`servo_axis_sim.frequency_response`), and beside
it the linearized model of the same axis (:mod:`servo_axis_sim.model_margins`). Written into
a new or empty ``--out``: ``frf.json`` (``frequency_hz``, ``magnitude_db``, ``phase_deg``,
``coherence`` of drive output -> motor velocity, the model's magnitude and phase, and the
velocity- and position-loop margins of the configured gains on the measured and on the
modelled plant) and ``frf_bode.png``.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from interfaces_msgs.action import MeasureFrequencyResponse
from rclpy.action import ActionClient

from xy_tune import outputs
from xy_tune.graph import InProcessGraph
from ipso_tuner.measurement_result import plant_from_result
from ipso_tuner.run_log import default_run_dir, write_json
from servo_axis_sim.axis_model import AxisParameters
from servo_model.measurement import MARGIN_COHERENCE, coherent_band
from servo_axis_sim.model_margins import model_plant_response
from servo_model.loop_margins import LoopMargins, PlantResponse, loop_margins
from servo_axis_sim.table_config import default_config_path
from xy_tune_common.goals import spin_for
from xy_tune_common.names import AXIS_NODES
from xy_tune_common.params_file import join_name

SERVER_TIMEOUT_S = 10.0
"""How long the axis node's action server may take to come up [s]."""
FRF_FILE = 'frf.json'
BODE_FILE = 'frf_bode.png'


def _margins(plant: PlantResponse, params: AxisParameters) -> dict[str, Any]:
    margins: LoopMargins = loop_margins(plant, [params.kpp, params.kvp, params.kvi],
                                        computation_delay=params.computation_delay)
    return margins.to_dict()


def _measure(params_file: Path, namespace: str, axis: str,
             goal: MeasureFrequencyResponse.Goal) -> MeasureFrequencyResponse.Result:
    node_key = join_name(namespace, AXIS_NODES[axis])
    graph = InProcessGraph(params_file, {}, namespace=namespace, only={node_key}, quiet=True)
    try:
        client_node = rclpy.create_node('xy_tune_frf', context=graph.context)
        graph.add_node(client_node)
        client = ActionClient(client_node, MeasureFrequencyResponse,
                              f'{node_key}/measure_frequency_response')
        try:
            deadline = time.monotonic() + SERVER_TIMEOUT_S
            while not client.server_is_ready():
                if time.monotonic() > deadline:
                    raise RuntimeError(f'{node_key}/measure_frequency_response did not come up '
                                       f'within {SERVER_TIMEOUT_S} s')
                spin_for(graph.executor, 0.05)
            sent = client.send_goal_async(goal)
            graph.spin_until(sent)
            result = sent.result().get_result_async()
            graph.spin_until(result)
            return result.result().result
        finally:
            client.destroy()
    finally:
        graph.shutdown()


def _bode(path: Path, axis: str, measured: PlantResponse, coherence: np.ndarray,
          model: PlantResponse, margins: dict[str, Any]) -> None:
    from xy_tune.report_figures import figure_png  # matplotlib only when drawing

    import matplotlib.pyplot as plt

    figure, (magnitude, phase, coherent) = plt.subplots(
        3, 1, sharex=True, figsize=(8.0, 8.0), gridspec_kw={'height_ratios': [3, 2, 1]})
    for plant, style, label in ((measured, {'color': 'tab:blue', 'linewidth': 0.8},
                                 'measured (drive measurement at standstill)'),
                                (model, {'color': 'black', 'linestyle': '--',
                                         'linewidth': 1.0}, 'linearized model')):
        magnitude.semilogx(plant.frequency_hz, 20.0 * np.log10(np.abs(plant.motor_velocity)),
                           label=label, **style)
        phase.semilogx(plant.frequency_hz, np.degrees(np.angle(plant.motor_velocity)),
                       **style)
    coherent.semilogx(measured.frequency_hz, coherence, color='tab:blue', linewidth=0.8)
    for where, source in (('measured', 'tab:blue'), ('model', 'black')):
        loop = margins[where]['velocity_loop']
        crossover = loop.get('crossover_hz')
        if crossover and math.isfinite(crossover):
            magnitude.axvline(crossover, color=source, linewidth=0.6, alpha=0.6)
            magnitude.annotate(f'{where}: GM {loop["gain_margin_db"]:.3g} dB, PM '
                               f'{loop["phase_margin_deg"]:.3g} deg', (crossover, 0.0),
                               xycoords=('data', 'axes fraction'), rotation=90,
                               fontsize=7, color=source, va='bottom', ha='right')
    magnitude.set_ylabel('|motor velocity / drive output| [dB re 1 mm/s/V]')
    phase.set_ylabel('phase [deg]')
    coherent.set_ylabel('coherence')
    coherent.set_xlabel('frequency [Hz]')
    coherent.set_ylim(0.0, 1.05)
    magnitude.legend(loc='lower left', fontsize=8)
    magnitude.set_title(f'{axis.upper()} axis plant: drive output -> motor velocity '
                        f'(velocity-loop crossover and margins of the configured gains)',
                        fontsize=9)
    for axes in (magnitude, phase, coherent):
        axes.grid(True, which='both', alpha=0.3)
    path.write_bytes(figure_png(figure))


def run(args: argparse.Namespace) -> int:
    """Run ``xy_tune frf``; return the exit code."""
    params_file = args.params_file or default_config_path()
    table = outputs.check_params_file(params_file, args.namespace)
    params: AxisParameters = getattr(table, args.axis)
    out = args.out or default_run_dir()
    outputs.check_new_run_dir(out)
    # frf brings up an axis node of its own: beside a running table it would be a second node
    # of the same name, and would measure its own default gains, not the running axis's.
    from xy_tune.online_run import running_graph
    running = running_graph(args.namespace)
    if running:
        raise ValueError(f'a table\'s graph runs already in namespace {args.namespace} ('
                         f'{", ".join(running)}): xy_tune frf brings up an axis node of its '
                         f'own there; stop that graph first, or measure with another '
                         f'--namespace or ROS_DOMAIN_ID')
    goal = MeasureFrequencyResponse.Goal(amplitude=args.amplitude, periods=args.periods,
                                         seed=args.seed, velocity_offset=args.velocity_offset)
    result = _measure(params_file, args.namespace, args.axis, goal)
    if not result.success:
        print(f'xy_tune frf: the {args.axis} axis refused or aborted the measurement: '
              f'{result.message}', file=sys.stderr)
        return 1
    measured, coherence = plant_from_result(result)
    model = model_plant_response(params, measured.frequency_hz, table.trajectory.sample_period)
    coherent = coherent_band(measured, coherence)
    margins = {'measured': _margins(coherent, params), 'model': _margins(model, params)}
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / FRF_FILE, {
        'axis': args.axis, 'params_file': str(params_file), 'namespace': args.namespace,
        'gains': {'kpp': params.kpp, 'kvp': params.kvp, 'kvi': params.kvi},
        'amplitude_v': args.amplitude, 'periods': args.periods, 'seed': args.seed,
        'velocity_offset_mm_s': args.velocity_offset, 'travel_mm': result.travel,
        'drive_period_s': result.drive_period, 'peak_motion_mm': result.peak_motion,
        'frequency_hz': measured.frequency_hz,
        'magnitude_db': 20.0 * np.log10(np.abs(measured.motor_velocity)),
        'phase_deg': np.degrees(np.angle(measured.motor_velocity)),
        'coherence': coherence['motor_velocity'],
        'model_magnitude_db': 20.0 * np.log10(np.abs(model.motor_velocity)),
        'model_phase_deg': np.degrees(np.angle(model.motor_velocity)),
        'margins': margins,
        'margins_note': f'measured: over the bins of coherence >= {MARGIN_COHERENCE}, and '
                        'below them the rigid body fitted to the lowest of them'})
    _bode(out / BODE_FILE, args.axis, measured, coherence['motor_velocity'], model, margins)
    for where in ('measured', 'model'):
        loop = margins[where]['velocity_loop']
        print(f'{args.axis.upper()} velocity loop on the {where} plant: '
              f'{loop["gain_margin_db"]:.3g} dB / {loop["phase_margin_deg"]:.3g} deg at '
              f'{loop["crossover_hz"]:.4g} Hz')
    print(f'{result.message}; written: {out / FRF_FILE}, {out / BODE_FILE}')
    return 0
