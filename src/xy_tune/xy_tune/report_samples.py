"""
Circle-test traces for the report: commanded and actual positions, sample by sample.

Plain numpy, no ROS, no matplotlib: :class:`TraceSamples` (the columns of ``xy_tune
evaluate``'s ``samples.csv``) and :func:`read_samples_csv`. The figures
(:mod:`xy_tune.report_figures`), Table 2 (:mod:`xy_tune.report_tables`) and the bag
extraction (:mod:`xy_tune.report_bag`) take them.
"""

from __future__ import annotations

from collections.abc import Mapping
import dataclasses
from pathlib import Path
from typing import Any

from contour_eval.metrics import evaluate_contour, fit_circle, radial_error
import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

SAMPLE_COLUMNS = ('t_s', 'x_ref_mm', 'y_ref_mm', 'x_mm', 'y_mm')
TABLE_COLUMNS = ('x_table_mm', 'y_table_mm')
"""Optional columns: the table position (linear-scale reading), the ground truth."""


@dataclasses.dataclass(frozen=True)
class TraceSamples:
    """
    Commanded and actual positions of one circle test, sample by sample.

    Attributes
    ----------
    t_s : ndarray, shape (N,)
        Sample time [s].
    x_ref_mm, y_ref_mm : ndarray, shape (N,)
        Commanded position [mm].
    x_mm, y_mm : ndarray, shape (N,)
        Actual (feedback) position [mm].
    center_mm : tuple of float
        Commanded circle centre ``(cx, cy)`` [mm].
    radius_mm : float
        Commanded circle radius [mm].
    feed_mm_min : float
        Commanded path speed on the circle [mm/min].
    x_table_mm, y_table_mm : ndarray, shape (N,), or None
        Table position (the linear-scale reading) [mm]; None when not recorded.

    """

    t_s: FloatArray
    x_ref_mm: FloatArray
    y_ref_mm: FloatArray
    x_mm: FloatArray
    y_mm: FloatArray
    center_mm: tuple[float, float]
    radius_mm: float
    feed_mm_min: float
    x_table_mm: FloatArray | None = None
    y_table_mm: FloatArray | None = None

    @classmethod
    def from_columns(cls, columns: Mapping[str, ArrayLike],
                     center_mm: tuple[float, float] | None = None,
                     radius_mm: float | None = None,
                     feed_mm_min: float | None = None) -> TraceSamples:
        """
        Build from the ``samples.csv`` columns; the circle is fitted when not given.

        Parameters
        ----------
        columns : mapping of str to array_like, each shape (N,)
            ``t_s``, ``x_ref_mm``, ``y_ref_mm``, ``x_mm``, ``y_mm``, and optionally
            ``x_table_mm``, ``y_table_mm``.
        center_mm, radius_mm : optional
            Commanded circle; by default the least-squares circle through the commanded
            points (exact: the lead-in runs along the circle too).
        feed_mm_min : float, optional
            Path speed; by default the median commanded speed between samples, which the
            lead-in ramp does not move as long as it is shorter than the circle part.

        Returns
        -------
        TraceSamples

        Raises
        ------
        ValueError
            When a column is missing, the columns differ in length, or N < 3.

        """
        missing = [name for name in SAMPLE_COLUMNS if name not in columns]
        if missing:
            raise ValueError(f'sample columns missing: {", ".join(missing)}')
        present = SAMPLE_COLUMNS + tuple(name for name in TABLE_COLUMNS if name in columns)
        arrays = {name: np.asarray(columns[name], dtype=float).reshape(-1) for name in present}
        if len({a.size for a in arrays.values()}) != 1 or arrays['t_s'].size < 3:
            raise ValueError('sample columns must have one common length of at least 3')
        if center_mm is None or radius_mm is None:
            center_x, center_y, radius = fit_circle(arrays['x_ref_mm'], arrays['y_ref_mm'])
            center_mm = (float(center_x), float(center_y)) if center_mm is None else center_mm
            radius_mm = float(radius) if radius_mm is None else radius_mm
        if feed_mm_min is None:
            step = np.hypot(np.diff(arrays['x_ref_mm']), np.diff(arrays['y_ref_mm']))
            feed_mm_min = 60.0 * float(np.median(step / np.diff(arrays['t_s'])))
        return cls(**arrays, center_mm=(float(center_mm[0]), float(center_mm[1])),
                   radius_mm=float(radius_mm), feed_mm_min=float(feed_mm_min))

    @property
    def following_error_x_mm(self) -> FloatArray:
        """X following error ``x_ref - x`` per sample [mm], shape (N,)."""
        return self.x_ref_mm - self.x_mm

    @property
    def following_error_y_mm(self) -> FloatArray:
        """Y following error ``y_ref - y`` per sample [mm], shape (N,)."""
        return self.y_ref_mm - self.y_mm

    @property
    def contour_error_mm(self) -> FloatArray:
        """Signed radial deviation from the commanded circle per sample [mm], shape (N,)."""
        return radial_error(self.x_mm, self.y_mm, self.center_mm, self.radius_mm)

    @property
    def table_contour_error_mm(self) -> FloatArray | None:
        """Signed radial deviation of the table per sample [mm], shape (N,); None if absent."""
        if self.x_table_mm is None or self.y_table_mm is None:
            return None
        return radial_error(self.x_table_mm, self.y_table_mm, self.center_mm, self.radius_mm)

    def contour_metrics(self, at_table: bool = False) -> Any:
        """Return the :class:`ContourMetrics` at the feedback, or at the table (None if absent)."""
        x, y = (self.x_table_mm, self.y_table_mm) if at_table else (self.x_mm, self.y_mm)
        if x is None or y is None:
            return None
        return evaluate_contour(self.x_ref_mm, self.y_ref_mm, x, y, self.center_mm,
                                self.radius_mm)

    def describe_circle(self) -> str:
        """Return e.g. ``'R = 25 mm, 600 mm/min'`` for titles."""
        return f'R = {self.radius_mm:g} mm, {self.feed_mm_min:.0f} mm/min'


def read_samples_csv(path: Path | str) -> TraceSamples:
    """
    Read ``samples.csv`` of ``xy_tune evaluate`` (header ``t_s,x_ref_mm,...``).

    Parameters
    ----------
    path : pathlib.Path or str
        The CSV file.

    Returns
    -------
    TraceSamples
        With the circle fitted to the commanded points.

    """
    table = np.genfromtxt(path, delimiter=',', names=True)
    names = SAMPLE_COLUMNS + tuple(n for n in TABLE_COLUMNS if n in table.dtype.names)
    return TraceSamples.from_columns({name: table[name] for name in names})
