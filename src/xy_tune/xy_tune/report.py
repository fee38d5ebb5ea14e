"""
The paper's figures and Table 2, redrawn from a finished tuning run or a recorded bag.

Plain numpy + matplotlib (Agg backend), no ROS. Inputs are plain data:

- a run's ``result.json`` as a dict (keys ``algorithm``, ``initial``, ``best``, ``history``;
  gains as ``{x,y} -> {kpp,kvp,kvi}``; fitness in mm);
- circle traces as :class:`TraceSamples` (the columns of ``xy_tune evaluate``'s
  ``samples.csv``: ``t_s, x_ref_mm, y_ref_mm, x_mm, y_mm``, plus the commanded circle);
- a bag's messages as :func:`xy_tune.bag_recorder.read_bag` returns them (topic ->
  ``[(timestamp_ns, message)]``), for :func:`run_from_bag` and :func:`samples_from_bag`.

Figures (paper numbering): Fig. 3 best fitness per generation (PSO and IPSO on one axes with a
comparison run), Fig. 4a/4b X and Y following error over time before and after tuning, Fig. 4c
the contour error before/after as a polar plot magnified about the nominal circle (the way
ISO 230-4 ballbar plots show it), and Table 2 (gains before/after) as markdown.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from xy_tune.report_bag import BagMessages, evaluation_samples, run_from_bag
from xy_tune.report_samples import TraceSamples
from xy_tune.report_tables import gains_table_markdown

#: Output file names of :func:`write_report`.
FIG3_FILE = 'fig3_best_fitness.png'
FIG4A_FILE = 'fig4a_following_error_x.png'
FIG4B_FILE = 'fig4b_following_error_y.png'
FIG4C_FILE = 'fig4c_contour_error_polar.png'
TABLE2_FILE = 'table2_gains.md'


def write_report(out_dir: Path | str, result: Mapping[str, Any],
                 before_samples: TraceSamples | None = None,
                 after_samples: TraceSamples | None = None,
                 compare_result: Mapping[str, Any] | None = None) -> list[Path]:
    """
    Write the figures and Table 2 of one run into ``out_dir``.

    Parameters
    ----------
    out_dir : pathlib.Path or str
        Directory (created if needed).
    result : mapping
        The run's ``result.json`` dict.
    before_samples, after_samples : TraceSamples, optional
        Circle test with the initial and the tuned gains; Fig. 4a-c need both.
    compare_result : mapping, optional
        A second run (e.g. PSO against IPSO) drawn on the same axes in Fig. 3.

    Returns
    -------
    list of pathlib.Path
        The files written.

    """
    # matplotlib only where a figure is drawn: its import is 1.2 s of CPU, and a run with
    # --no-figures (report_page without figures) never needs it.
    from xy_tune.report_figures import (plot_best_fitness, plot_contour_polar,
                                        plot_following_error)

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs = [result] if compare_result is None else [compare_result, result]
    written = [plot_best_fitness(out / FIG3_FILE, runs)]
    if before_samples is not None and after_samples is not None:
        written.append(plot_following_error(out / FIG4A_FILE, 'x', before_samples,
                                            after_samples))
        written.append(plot_following_error(out / FIG4B_FILE, 'y', before_samples,
                                            after_samples))
        written.append(plot_contour_polar(out / FIG4C_FILE, before_samples, after_samples))
    table = out / TABLE2_FILE
    table.write_text(gains_table_markdown(result, before_samples, after_samples),
                     encoding='utf-8')
    written.append(table)
    return written


def write_report_from_bag(out_dir: Path | str, messages: BagMessages) -> list[Path]:
    """
    Write the report of a recorded tuning run.

    Fig. 3 and Table 2 come from the evaluation records; Fig. 4a-c compare the evaluation
    windows of the first evaluated and of the best gains (on the tuning circle the bag holds),
    when the bag has those windows' samples.

    Parameters
    ----------
    out_dir : pathlib.Path or str
        Directory (created if needed).
    messages : mapping
        Topic -> ``[(timestamp_ns, message)]`` (:func:`xy_tune.bag_recorder.read_bag`).

    Returns
    -------
    list of pathlib.Path
        The files written.

    """
    result = run_from_bag(messages)
    try:
        before = evaluation_samples(messages, result['initial']['window_id'])
        after = evaluation_samples(messages, result['best']['window_id'])
    except ValueError:
        before = after = None
    return write_report(out_dir, result, before, after)
