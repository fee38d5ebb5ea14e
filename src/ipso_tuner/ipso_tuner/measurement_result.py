"""
The plant estimated from a ``MeasureFrequencyResponse`` result (no rclpy import).

``xy_tune frf`` and the margin-constrained tuning through the graph both take the axis
node's drive-rate records and estimate the plant again with the node's own code
(:func:`servo_model.measurement.estimate_plant_response`), over the periods the
node kept.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from servo_model.measurement import DriveRateRecord
from servo_model.measurement import estimate_plant_response
from servo_model.loop_margins import PlantResponse


def plant_from_result(result: Any) -> tuple[PlantResponse, dict[str, np.ndarray]]:
    """
    Estimate the plant from a successful ``MeasureFrequencyResponse.Result``.

    Parameters
    ----------
    result : MeasureFrequencyResponse.Result
        With its records (``excitation``, ``drive_output``, ``motor_velocity``,
        ``position_feedback``, ``table_position``), ``period_samples``, ``kept_periods`` and
        the excited band (``frequency_hz``).

    Returns
    -------
    (PlantResponse, dict of str to ndarray)
        The plant on the excited bins and the coherence of each output, as
        :func:`~servo_model.measurement.estimate_plant_response`.

    """
    record = DriveRateRecord(*(np.asarray(getattr(result, name))[None, :] for name in (
        'drive_output', 'motor_velocity', 'position_feedback', 'table_position')),
        drive_period=result.drive_period)
    f_min, f_max = float(result.frequency_hz[0]), float(result.frequency_hz[-1])
    return estimate_plant_response(record, np.asarray(result.excitation),
                                   result.period_samples, f_min, f_max,
                                   kept_periods=list(result.kept_periods))
