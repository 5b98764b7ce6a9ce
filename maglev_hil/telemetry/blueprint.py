"""The default Rerun blueprint: position against the set point and the envelope [µm], the
residual after settling with ±σ and the sensor's noise [µm], the coil voltages and their
limits [mV], timing against the deadline [µs], the event log; velocity, link, integrator,
the configuration and the summary in tabs. Every time plot carries the fault, disarm and
deadline-miss markers; legends sit in the corner the data leaves free. Live outputs scroll
(the last `window_s` of rig time, with a little room after the newest row); a recording
shows the whole run. Imports Rerun: the
logging process only."""

from __future__ import annotations

from typing import Any

from maglev_hil.telemetry import layout, plots

LIVE_WINDOW_S = 10.0
#: Room right of the newest row in a live plot, as a share of the window: a marker on the
#: newest row (the fault that ends a run) is drawn whole, not cut by the plot's edge.
LIVE_LEAD = 0.05
#: Where the legends go: at the top, in the half the settled data leaves free (position and
#: voltage settle near 0 between their limit lines; timing stays near 0 below its deadline
#: line), and on the side that matters least: in a recording the right, away from the
#: transient at the start; in a live plot the left, the oldest of the window, away from
#: the newest rows and their markers (the fault that ends a run).
LEGEND = {False: "RightTop", True: "LeftTop"}
#: Other entities drawn on a plot: the rig's own record (virtual rig).
EXTRA = {plots.POSITION: ["plots/rig_position"], plots.VOLTAGE: ["plots/rig_voltage"]}


def default_blueprint(live: bool, window_s: float = LIVE_WINDOW_S) -> Any:
    import rerun.blueprint as rrb
    from rerun.encodings import TimeRange

    ranges = axis_x = None
    if live:  # the rows of the last window_s; the axis goes on a little past the newest
        start = rrb.TimeRangeBoundary.cursor_relative(seconds=-window_s)
        ranges = [rrb.VisibleTimeRange(layout.RIG_TIME, start=start,
                                       end=rrb.TimeRangeBoundary.cursor_relative())]
        axis_x = rrb.TimeAxis(view_range=TimeRange(start=start, end=rrb.TimeRangeBoundary.
                                                   cursor_relative(seconds=window_s * LIVE_LEAD)))
    markers = [f"/{m}" for m in layout.MARKERS.values()]

    def plot(p: plots.Plot) -> Any:
        contents = [f"/{p.entity}", *(f"/{e}" for e in EXTRA.get(p, []))]
        if p in plots.TIME_PLOTS:
            contents += markers
        kw: dict[str, Any] = {"origin": "/", "contents": contents, "name": p.title,
                              "plot_legend": rrb.PlotLegend(
                                  getattr(rrb.components.Corner2D, LEGEND[live]),
                                  visible=True)}
        if ranges is not None:
            kw["time_ranges"], kw["axis_x"] = ranges, axis_x
        return rrb.TimeSeriesView(**kw)

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(plot(plots.POSITION), plot(plots.RESIDUAL), plot(plots.VOLTAGE),
                         row_shares=[1.5, 1.2, 1.2]),
            rrb.Vertical(
                plot(plots.TIMING),
                rrb.TextLogView(origin=f"/{layout.EVENTS}", name="faults and events"),
                rrb.Tabs(
                    plot(plots.VELOCITY), plot(plots.LINK), plot(plots.INTEGRATOR),
                    rrb.TextDocumentView(origin=f"/{layout.CONFIG}", name="configuration"),
                    rrb.TextDocumentView(origin=f"/{layout.SUMMARY}", name="summary"),
                ),
                row_shares=[1.2, 1.0, 1.2],
            ),
            column_shares=[3.0, 2.0],
        ),
    )
