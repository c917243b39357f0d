"""The default screen layout of an insgps Rerun recording, declared apart from the data.

Entity hierarchy (written by :mod:`pipeline.view.rerun_view`)::

    /map/gps                 GPS fixes (static GeoPoints)
    /map/<variant>/track     corrected trajectory per variant (GeoLineStrings, red in feed-forward)
    /map/<variant>/position  the position at the cursor time
    /local/<variant>         trajectory in north/east/down metres about the first fix
    /local/vehicle           the vehicle's attitude and position at the current time
    /heading/<source>        heading in degrees: ins_only, <variant>, gps_course, truth
    /heading_drift           INS-only minus filtered heading, degrees
    /attitude/roll/<source>  roll in degrees;  /attitude/pitch/<source>  pitch in degrees
    /health/tilt             estimated tilt errors (N, E, D) in degrees, with ±3σ
    /health/velocity_error   estimated velocity errors (N, E, D), m/s, with ±3σ
    /health/gyro_drift       estimated gyro drifts (x, y, z), deg/h, with ±3σ
    /health/innovations/<kind>   normalized innovation squared and its gate
    /health/mode             0 feedback, 1 feed-forward (state timeline)
    /events                  switches, outages, rejected fixes, alignment (TextLog)
"""

from __future__ import annotations

import rerun.blueprint as rrb

# The x axis of every plot spans the whole recording (Rerun's default follows ~1 min
# around the cursor), and the plots pan and zoom together.
_ALL_DATA = rrb.VisibleTimeRange("time", start=rrb.TimeRangeBoundary.infinite(), end=rrb.TimeRangeBoundary.infinite())


def _whole_axis(t_range_ns):
    if t_range_ns is None:
        start, end = rrb.TimeRangeBoundary.infinite(), rrb.TimeRangeBoundary.infinite()
    else:
        start = rrb.TimeRangeBoundary.absolute(nanos=int(t_range_ns[0]))
        end = rrb.TimeRangeBoundary.absolute(nanos=int(t_range_ns[1]))
    return rrb.TimeAxis(view_range=rrb.TimeRange(start=start, end=end), link="LinkToGlobal")


def build_blueprint(main_variant: str, t_range_ns: tuple[int, int] | None = None) -> rrb.Blueprint:
    """The default layout: map and local trajectory on the left, heading and attitude in the
    middle, filter health of ``main_variant`` on the right, events at the bottom.

    Time-series views show the whole recording (not Rerun's default window around the
    cursor) so heading drift over an outage is visible at a glance; ``t_range_ns`` is the
    recording's (first, last) time.
    """
    axis = _whole_axis(t_range_ns)
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.MapView(origin="/map", name="Map: GPS and trajectories", zoom=14.0),
                rrb.Spatial3DView(origin="/local", name="Local NED (m)"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="/heading", name="Heading (deg)", axis_x=axis, time_ranges=_ALL_DATA),
                rrb.TimeSeriesView(
                    origin="/heading_drift", name="Heading drift: INS-only − filtered (deg)", axis_x=axis, time_ranges=_ALL_DATA
                ),
                rrb.TimeSeriesView(origin="/attitude/roll", name="Roll (deg)", axis_x=axis, time_ranges=_ALL_DATA),
                rrb.TimeSeriesView(origin="/attitude/pitch", name="Pitch (deg)", axis_x=axis, time_ranges=_ALL_DATA),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(
                    origin="/health/tilt", name=f"{main_variant}: tilt error ±3σ (deg)", axis_x=axis, time_ranges=_ALL_DATA
                ),
                rrb.TimeSeriesView(
                    origin="/health/velocity_error",
                    name=f"{main_variant}: velocity error ±3σ (m/s)",
                    axis_x=axis, time_ranges=_ALL_DATA,
                ),
                rrb.TimeSeriesView(
                    origin="/health/gyro_drift", name=f"{main_variant}: gyro drift ±3σ (deg/h)", axis_x=axis, time_ranges=_ALL_DATA
                ),
                rrb.TimeSeriesView(
                    origin="/health/innovations", name=f"{main_variant}: NIS and gate", axis_x=axis, time_ranges=_ALL_DATA
                ),
                rrb.TimeSeriesView(origin="/health/mode", name="Mode: 0 feedback, 1 feed-forward", axis_x=axis, time_ranges=_ALL_DATA),
                rrb.TextLogView(origin="/events", name="Events"),
            ),
            column_shares=[2, 2, 2],
        ),
        rrb.TimePanel(state="collapsed", timeline="time", play_state="paused"),
        collapse_panels=True,
    )
