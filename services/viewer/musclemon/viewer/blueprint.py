"""The dashboard's layout: a pure function of the ward and its beds (rerun ``generate_blueprint`` style).

One tab holds the ward overview, a grid with one tile per bed (status, elbow angle, band force, fibre
velocity of the paper's four groups, alarms); then one tab per bed with the detail view: the time series
of the paper's Figs. 11 and 12 and the 3-D arm of Figs. 5b and 13. Beds are sorted so that the same bed
list always gives the same layout; the viewer sends a new blueprint whenever the list changes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import rerun.blueprint as rrb

from musclemon.ids import validate_id
from musclemon.viewer import paths

OVERVIEW_WINDOW_S = 120.0
"""Time shown in an overview tile, seconds before the time cursor."""
DETAIL_WINDOW_S = 30.0
"""Time shown in a detail plot: a few repetitions (the paper's reps last 2-4 s)."""

MODE_LABELS = {"live": "", "replay": " · REPLAYED", "demo": " · simulated", "test": " · test data", "unknown": ""}


@dataclass(frozen=True)
class BedView:
    """What the blueprint needs to know of one bed: its id and how its data came to be."""

    bed: str
    mode: str = "live"  # a key of MODE_LABELS


def bed_sort_key(bed: str) -> tuple[int, int, str]:
    """Numeric ids in numeric order (2 before 10), then the others alphabetically."""
    return (0, int(bed), "") if bed.isdigit() else (1, 0, bed)


def tile_title(view: BedView) -> str:
    """The tile's title, e.g. ``Bed 3 · REPLAYED``: replayed data is never mistaken for a patient now."""
    return f"Bed {view.bed}{MODE_LABELS.get(view.mode, '')}"


def _window(seconds: float) -> rrb.VisibleTimeRange:
    return rrb.VisibleTimeRange(
        paths.TIMELINE,
        start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
        end=rrb.TimeRangeBoundary.cursor_relative(),
    )


def _series(origin: str, name: str, window_s: float, *, legend: bool = True) -> rrb.TimeSeriesView:
    return rrb.TimeSeriesView(
        origin=origin,
        name=name,
        time_ranges=_window(window_s),
        # A one-series tile is named by its title; a legend would hide its newest samples.
        plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop, visible=legend),
    )


def _strip(origin: str, name: str) -> rrb.BarChartView:
    """A solid colour strip: one bar (ingest._solid) on a plain background, no title bar, no legend."""
    return rrb.BarChartView(
        origin=origin,
        name=name,
        titlebar=False,
        plot_legend=rrb.PlotLegend(visible=False),
        background=rrb.archetypes.PlotBackground(color=(40, 40, 40), show_grid=False),
    )


def bed_tile(ward: str, view: BedView, *, window_s: float = OVERVIEW_WINDOW_S, plots: int = 2) -> rrb.Vertical:
    """One bed's tile on the ward overview: state colour, text (state, numbers, alarms), angle and force.

    Kept to two plots: on the station's software rendering every plot of every bed loads the browser
    (measured in docs/benchmarks.md), and a view that falls behind misleads. Fibre velocities by group and the
    alarm log are on the bed's own tab; every active alarm is in the tile's text.
    """
    w, b = ward, view.bed
    series = [
        _series(paths.overview_path(w, b, "theta_deg"), "elbow angle (deg)", window_s, legend=False),
        _series(paths.overview_path(w, b, "rope_force_n"), "band force (N)", window_s, legend=False),
    ][:plots]
    return rrb.Vertical(
        _strip(paths.state_path(w, b), f"{tile_title(view)}: state"),
        rrb.TextDocumentView(origin=paths.status_path(w, b), name=tile_title(view)),
        *series,
        row_shares=[0.35, 2.2, *[1.6] * len(series)],
        name=tile_title(view),
    )


def bed_detail(ward: str, view: BedView, *, window_s: float = DETAIL_WINDOW_S) -> rrb.Horizontal:
    """One bed's detail tab: Fig. 11 (kinematics, powers), Fig. 12 (fibre states), 3-D arm and alarms.

    The seven-muscle plots stand in a 2 x 4 grid, tall enough for a legend naming all seven muscles and
    for axes with several ticks; single-series plots are named by their title and carry no legend.
    """
    w, b = ward, view.bed
    fig11 = rrb.Vertical(
        *[
            _series(paths.kinematics_path(w, b, leaf), title, window_s, legend=False)
            for leaf, _, _, title, _ in paths.KINEMATICS_SERIES
        ],
        rrb.TimeSeriesView(
            origin=paths.bed_root(w, b),
            contents=[paths.power_path(w, b), paths.muscle_path(w, b, "group_power_w")],
            name="power (W): band, flexors, extensors",
            time_ranges=_window(window_s),
            plot_legend=rrb.PlotLegend(rrb.Corner2D.LeftTop, visible=True),
        ),
        name="Fig. 11: joint and band",
    )
    titles = {leaf: title for leaf, _, title in paths.MUSCLE_SERIES}
    rows = (
        ("force", "activation"),
        ("active_force", "passive_force"),
        ("fiber_velocity", "fiber_length_change"),
        ("active_power", "passive_power"),
    )
    # The top row names all seven muscles (the colours are the same in every plot); the rows below leave
    # their legends out, which would cover a third of a small plot.
    fig12 = rrb.Vertical(
        *[
            rrb.Horizontal(
                *[
                    _series(
                        paths.muscle_path(w, b, leaf),
                        titles[leaf] if i == 0 else f"{titles[leaf]}; colours as above",
                        window_s,
                        legend=i == 0,
                    )
                    for leaf in row
                ]
            )
            for i, row in enumerate(rows)
        ],
        row_shares=[1.6, 1.0, 1.0, 1.0],
        name="Fig. 12: the seven muscles",
    )
    right = rrb.Vertical(
        rrb.Spatial3DView(
            origin=paths.arm_path(w, b),
            name="3-D arm: muscles coloured by activation a (scale: a=0 … a=1)",
            # Obliquely onto the sagittal plane (x-y): the depth of the muscle paths shows, and the arm, the
            # column of names and the colour scale are all in view.
            eye_controls=rrb.EyeControls3D(
                position=[0.05, -0.12, 0.62], look_target=[-0.16, 0.0, 0.0], eye_up=[0, 1, 0]
            ),
        ),
        rrb.TimeSeriesView(
            origin=paths.velocity_loss_path(w, b),
            name="velocity loss per rep (%)",
            plot_legend=rrb.PlotLegend(visible=False),
        ),
        rrb.TextLogView(origin=paths.alarms_path(w, b), name="alarms (ward local time)"),
        row_shares=[3.0, 1.2, 1.5],
        name="arm, velocity loss, alarms",
    )
    return rrb.Horizontal(fig11, fig12, right, column_shares=[1.0, 2.0, 1.4], name=tile_title(view))


AUTO_PLOTS_MAX_BEDS = 3
"""Up to this many beds a tile has its two plots; a larger ward's tiles are numbers only. A station that renders
in software (no GPU) keeps up with 3 beds with plots and 12 without (docs/benchmarks.md, 'Viewer in the
browser'); the plots are on each bed's own tab either way."""


def auto_tile_plots(n_beds: int) -> int:
    """Plots per overview tile for a ward of ``n_beds`` when the station did not choose (``--tile-plots auto``)."""
    return 2 if n_beds <= AUTO_PLOTS_MAX_BEDS else 0


def build_blueprint(
    ward: str,
    beds: Sequence[str | BedView],
    *,
    modes: Mapping[str, str] | None = None,
    overview_window_s: float = OVERVIEW_WINDOW_S,
    detail_window_s: float = DETAIL_WINDOW_S,
    tile_plots: int | None = None,
) -> rrb.Blueprint:
    """The whole dashboard for ``beds`` of ``ward``.

    Parameters
    ----------
    ward : ward id.
    beds : bed ids (or :class:`BedView`); duplicates are ignored, the order is :func:`bed_sort_key`.
    modes : bed id → mode (``"live"``, ``"replay"``, ``"demo"``, ``"test"``) for plain ids.
    overview_window_s, detail_window_s : seconds of history shown in the tiles and in the detail plots.
    tile_plots : plots in each overview tile (2: angle and force, 1: angle, 0: numbers only); ``None``
        chooses by the ward's size, :func:`auto_tile_plots`.

    Returns
    -------
    rerun.blueprint.Blueprint
        Tabs: ``Ward <ward>`` (a grid of :func:`bed_tile`, about square), then ``Bed <id>`` per bed.
    """
    validate_id(ward, what="ward")
    views: dict[str, BedView] = {}
    for item in beds:
        v = item if isinstance(item, BedView) else BedView(item, (modes or {}).get(item, "live"))
        validate_id(v.bed, what="bed")
        views.setdefault(v.bed, v)
    ordered = [views[b] for b in sorted(views, key=bed_sort_key)]
    if ordered:
        plots = auto_tile_plots(len(ordered)) if tile_plots is None else tile_plots
        columns = max(1, math.ceil(math.sqrt(len(ordered))))
        clock = rrb.Horizontal(
            rrb.TextDocumentView(origin=paths.clock_path(ward, "text"), name="station clock"),
            rrb.Spatial2DView(origin=paths.clock_path(ward, "code"), name="clock code"),
            column_shares=[3.0, 1.0],
            name="station clock",
        )
        grid = rrb.Grid(
            *[bed_tile(ward, v, window_s=overview_window_s, plots=plots) for v in ordered],
            grid_columns=columns,
            name="beds",
        )
        overview: rrb.Container | rrb.View = rrb.Vertical(clock, grid, row_shares=[1.6, 12.0], name=f"Ward {ward}")
    else:
        overview = rrb.TextLogView(origin=paths.ward_log_path(ward), name=f"Ward {ward}: waiting for beds")
    tabs = [overview, *[bed_detail(ward, v, window_s=detail_window_s) for v in ordered]]
    return rrb.Blueprint(rrb.Tabs(*tabs, active_tab=0), collapse_panels=True)


def describe(node: object) -> object:
    """A plain, comparable description of a blueprint (tests, ``--print-blueprint``).

    Containers become ``{"kind", "name", "contents"}``; views ``{"view", "name", "origin"}``.
    """
    if isinstance(node, rrb.Blueprint):
        return describe(node.root_container)
    if isinstance(node, rrb.Container):
        return {
            "kind": type(node).__name__,
            "name": node.name,
            "contents": [describe(c) for c in node.contents],
        }
    if isinstance(node, rrb.View):
        return {"view": type(node).__name__, "name": node.name, "origin": str(node.origin)}
    raise TypeError(f"not a blueprint node: {node!r}")
