"""What a user reads off recordings: metrics, reports, rankings, figures, the paper's tables.

Everything here works on the pandas frames that :func:`daq.load` returns.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from daq.core.exports import lazy_exports

if TYPE_CHECKING:
    from daq.analysis.campaign_plot import campaign_figure as campaign_figure
    from daq.analysis.campaign_plot import ranking_figure as ranking_figure
    from daq.analysis.campaign_plot import sweep_figure as sweep_figure
    from daq.analysis.compare import Comparison as Comparison
    from daq.analysis.compare import rank as rank
    from daq.analysis.metrics import step_error as step_error
    from daq.analysis.metrics import step_response as step_response
    from daq.analysis.metrics import summary as summary
    from daq.analysis.metrics import tracking_error as tracking_error
    from daq.analysis.paper import comparison as comparison
    from daq.analysis.paper import paper_value as paper_value
    from daq.analysis.plot import recording_figure as recording_figure
    from daq.analysis.plot import save_figure as save_figure
    from daq.analysis.report import read_reports as read_reports
    from daq.analysis.report import render as render
    from daq.analysis.report import report_frame as report_frame
    from daq.analysis.report import report_row as report_row

_EXPORTS = {
    "tracking_error": "metrics",
    "step_error": "metrics",
    "step_response": "metrics",
    "summary": "metrics",
    "read_reports": "report",
    "report_row": "report",
    "report_frame": "report",
    "render": "report",
    "Comparison": "compare",
    "rank": "compare",
    "paper_value": "paper",
    "comparison": "paper",
    "recording_figure": "plot",
    "campaign_figure": "campaign_plot",
    "sweep_figure": "campaign_plot",
    "ranking_figure": "campaign_plot",
    "save_figure": "plot",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    # Imported on first use, so that importing one module of the package stays cheap.
    return lazy_exports(__name__, _EXPORTS, name)
