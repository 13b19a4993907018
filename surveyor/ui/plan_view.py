"""The floor plan drawn with pyqtgraph in world metres (x right, y up, equal aspect).

One widget, used by the Site, Capture, Coverage and Localization tabs, with optional layers:
the plan image (placed by a :class:`~surveyor.survey.plan.FloorPlan`), walls, grid points with
labels, the 8 heading arrows of one point, coverage roses, error arrows, lines and estimates.
All positions come in already in metres; this module only draws.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QPointF, QRectF, Qt, Signal
from PySide6.QtGui import QPainterPath, QTransform

from surveyor.survey.plan import HEADINGS, heading_yaw

#: Coverage colours by state.
STATE_COLOURS = {"missing": "#d0d0d0", "poor": "#f0a020", "good": "#30a040"}
TARGET_COLOUR = "#1060ff"
#: A point label's TextItem anchor: the text sits right of and above its point.
LABEL_ANCHOR = (-0.2, 1.1)


def rose_sector(heading: int, half_width_deg: float = 21.0, steps: int = 8) -> np.ndarray:
    """The outline ``(K, 2)`` of heading ``heading``'s rose sector in plan coordinates (x east,
    y north, radius 0.5): the apex at the centre, then an arc centred on the stored yaw, which
    grows counter-clockwise (heading 1 = +X = east, heading 3 = 90° = north / up on the plan)."""
    yaw = heading_yaw(heading)
    half = math.radians(half_width_deg)
    angles = np.linspace(yaw - half, yaw + half, steps + 1)
    arc = 0.5 * np.column_stack([np.cos(angles), np.sin(angles)])
    return np.vstack([np.zeros((1, 2)), arc])


def _wedge(heading: int) -> QPainterPath:
    """The sector as a pyqtgraph symbol. Symbols are drawn in screen pixels, whose y grows
    downwards, so the plan's y (north, up) is negated here; without that the roses are mirrored
    (heading 3 drawn south)."""
    outline = rose_sector(heading)
    path = QPainterPath(QPointF(float(outline[0, 0]), float(-outline[0, 1])))
    for x, y in outline[1:]:
        path.lineTo(float(x), float(-y))
    path.closeSubpath()
    return path


_WEDGES = {h: _wedge(h) for h in HEADINGS}


class PlanView(pg.PlotWidget):
    """A floor plan in metres.

    Signals
    -------
    clicked(float, float):
        A left click at world ``(x, y)`` metres (not emitted while panning).
    """

    clicked = Signal(float, float)

    def __init__(self, parent=None, title: str | None = None) -> None:
        super().__init__(parent)
        self.setObjectName("planView")
        item = self.getPlotItem()
        item.setAspectLocked(True)
        item.showGrid(x=True, y=True, alpha=0.25)
        item.setLabel("bottom", "x", units="m")
        item.setLabel("left", "y", units="m")
        for axis in ("bottom", "left"):
            item.getAxis(axis).enableAutoSIPrefix(False)  # metres, never "mm" or "km"
        if title:
            item.setTitle(title)
        self._image: pg.ImageItem | None = None
        self._walls = pg.PlotDataItem(pen=pg.mkPen("#404040", width=2), connect="pairs")
        self._points = pg.ScatterPlotItem(size=9, pen=pg.mkPen("#202020"), brush=pg.mkBrush("#ffffff"))
        self._selected = pg.ScatterPlotItem(size=15, pen=pg.mkPen(TARGET_COLOUR, width=3), brush=None)
        self._arrows: list[pg.ArrowItem] = []
        self._arrow_lines = pg.PlotDataItem(pen=pg.mkPen("#808080", width=1), connect="pairs")
        self._labels: list[pg.TextItem] = []
        self._roses = {
            h: pg.ScatterPlotItem(symbol=_WEDGES[h], size=26, pen=pg.mkPen("#606060", width=0.5), pxMode=True)
            for h in HEADINGS
        }
        self._errors = pg.PlotDataItem(pen=pg.mkPen("#d02020", width=1.5), connect="pairs")
        self._error_tips = pg.ScatterPlotItem(size=4, pen=None, brush=pg.mkBrush("#d02020"))
        self._lines = pg.PlotDataItem(
            pen=pg.mkPen("#8040c0", width=1.5, style=Qt.PenStyle.DashLine), connect="pairs"
        )
        self._refs = pg.ScatterPlotItem(
            size=10, symbol="s", pen=pg.mkPen("#8040c0"), brush=pg.mkBrush("#e0c0ff")
        )
        self._estimates = pg.ScatterPlotItem(size=14, symbol="star", pen=pg.mkPen("#000000"))
        self._truth = pg.ScatterPlotItem(
            size=12, symbol="x", pen=pg.mkPen("#000000", width=2), brush=pg.mkBrush("#000000")
        )
        self._operator = pg.ScatterPlotItem(size=12, symbol="o", pen=pg.mkPen("#c00000", width=2), brush=None)
        self._uncertainty = pg.PlotDataItem(
            pen=pg.mkPen("#d62728", width=1.5), fillLevel=None, brush=pg.mkBrush(214, 39, 40, 40)
        )
        for layer in (
            self._walls,
            self._arrow_lines,
            *self._roses.values(),
            self._points,
            self._selected,
            self._errors,
            self._error_tips,
            self._lines,
            self._refs,
            self._truth,
            self._uncertainty,
            self._estimates,
            self._operator,
        ):
            self.addItem(layer)
        self.scene().sigMouseClicked.connect(self._on_click)
        item.vb.sigRangeChanged.connect(self._declutter_labels)
        item.vb.sigResized.connect(self._declutter_labels)
        self.legend: pg.LegendItem | None = None

    # -- layers ---------------------------------------------------------------------------
    def set_plan_image(self, image: np.ndarray | None, pixel_to_world=None) -> None:
        """Show ``image`` (H×W or H×W×3 RGB) placed by ``pixel_to_world`` (``FloorPlan.pixel_to_world``)."""
        if self._image is not None:
            self.removeItem(self._image)
            self._image = None
        if image is None or pixel_to_world is None:
            return
        self._image = pg.ImageItem(image)
        self._image.setZValue(-10)
        self._image.setOpacity(0.85)
        # The affine pixel→world map is fixed by three pixels (origin and the two unit steps).
        o, u, v = (
            np.asarray(pixel_to_world(np.array(p, dtype=np.float64)), dtype=np.float64)
            for p in ((0.0, 0.0), (1.0, 0.0), (0.0, 1.0))
        )
        a, b = u - o, v - o
        self._image.setTransform(QTransform(a[0], a[1], b[0], b[1], o[0], o[1]))
        self.addItem(self._image)

    def set_walls(self, segments: Iterable[Sequence[Sequence[float]]]) -> None:
        """Wall segments ``((x0, y0), (x1, y1))`` in metres."""
        xy = np.array([p for segment in segments for p in segment], dtype=np.float64).reshape(-1, 2)
        self._walls.setData(xy[:, 0], xy[:, 1]) if len(xy) else self._walls.clear()

    def set_points(
        self, points: Sequence, *, labels: bool = True, colours: Mapping[str, str] | None = None
    ) -> None:
        """Grid points (objects with ``label``, ``x``, ``y``), optionally coloured by label."""
        for text in self._labels:
            self.removeItem(text)
        self._labels = []
        if not points:
            self._points.clear()
            return
        spots = []
        for p in points:
            colour = (colours or {}).get(p.label, "#ffffff")
            spots.append({"pos": (p.x, p.y), "data": p.label, "brush": pg.mkBrush(colour)})
        self._points.setData(spots)
        if labels and len(points) <= 80:
            for p in points:
                text = pg.TextItem(p.label, color="#202020", anchor=LABEL_ANCHOR)
                text.setPos(p.x, p.y)
                self.addItem(text)
                self._labels.append(text)
            self._declutter_labels()

    def _declutter_labels(self, *_args) -> None:
        """Show a point's label only where it overlaps no label already shown, in screen pixels:
        zoomed out on a dense grid the labels would print over each other (unreadable), zoomed in
        they all appear. The points themselves are always drawn."""
        view = self.getPlotItem().vb
        shown: list[QRectF] = []
        for text in self._labels:
            size = text.boundingRect()  # pixels: a TextItem ignores the view's scale
            at = view.mapViewToScene(text.pos())
            w, h = size.width(), size.height()
            box = QRectF(at.x() - LABEL_ANCHOR[0] * w, at.y() - LABEL_ANCHOR[1] * h, w, h)
            free = not any(box.intersects(other) for other in shown)
            text.setVisible(free)
            if free:
                shown.append(box)

    def visible_labels(self) -> list[str]:
        """The point labels drawn now (after decluttering)."""
        return [text.toPlainText() for text in self._labels if text.isVisible()]

    def set_selected(self, point, heading: int | None = None, arrow_length_m: float = 0.45) -> None:
        """Highlight ``point`` and draw its 8 heading arrows (the target heading bold)."""
        for arrow in self._arrows:
            self.removeItem(arrow)
        self._arrows = []
        if point is None:
            self._selected.clear()
            self._arrow_lines.clear()
            return
        self._selected.setData([point.x], [point.y])
        segments = []
        for h in HEADINGS:
            yaw = heading_yaw(h)
            tip = (point.x + arrow_length_m * math.cos(yaw), point.y + arrow_length_m * math.sin(yaw))
            segments += [(point.x, point.y), tip]
            bold = h == heading
            # ArrowItem's angle 0 points left (-x); the head points opposite to its angle.
            arrow = pg.ArrowItem(
                pos=tip,
                angle=180.0 - math.degrees(yaw),
                headLen=14 if bold else 9,
                brush=pg.mkBrush(TARGET_COLOUR if bold else "#909090"),
                pen=None,
            )
            self.addItem(arrow)
            self._arrows.append(arrow)
        xy = np.array(segments)
        self._arrow_lines.setData(xy[:, 0], xy[:, 1])

    def set_roses(self, states: Mapping[tuple[str, int], str], points: Sequence) -> None:
        """8-sector roses: ``states[(label, heading)]`` is ``missing``/``poor``/``good``."""
        for h, scatter in self._roses.items():
            spots = [
                {
                    "pos": (p.x, p.y),
                    "data": (p.label, h),
                    "brush": pg.mkBrush(STATE_COLOURS.get(states.get((p.label, h), "missing"), "#d0d0d0")),
                }
                for p in points
            ]
            scatter.setData(spots)

    def clear_results(self) -> None:
        """Remove every result layer (error arrows, lines, estimates, truth, uncertainty)."""
        for layer in (self._errors, self._error_tips, self._lines, self._refs, self._estimates, self._truth):
            layer.clear()
        self._uncertainty.clear()

    def clear_roses(self) -> None:
        for scatter in self._roses.values():
            scatter.clear()

    def set_error_arrows(self, truth_xy: np.ndarray, estimate_xy: np.ndarray) -> None:
        """Red segments from each true position to its estimate, ``(N, 2)`` metres each."""
        truth_xy = np.asarray(truth_xy, dtype=np.float64).reshape(-1, 2)
        estimate_xy = np.asarray(estimate_xy, dtype=np.float64).reshape(-1, 2)
        if not len(truth_xy):
            self._errors.clear()
            self._error_tips.clear()
            return
        xy = np.empty((2 * len(truth_xy), 2))
        xy[0::2], xy[1::2] = truth_xy, estimate_xy
        self._errors.setData(xy[:, 0], xy[:, 1])
        self._error_tips.setData(estimate_xy[:, 0], estimate_xy[:, 1])

    def set_lines(self, origins_xy: np.ndarray, directions_xy: np.ndarray, length_m: float = 3.0) -> None:
        """Dashed rays from reference centres along their (floor-projected) line directions."""
        origins_xy = np.asarray(origins_xy, dtype=np.float64).reshape(-1, 2)
        directions_xy = np.asarray(directions_xy, dtype=np.float64).reshape(-1, 2)
        if not len(origins_xy):
            self._lines.clear()
            self._refs.clear()
            return
        norms = np.linalg.norm(directions_xy, axis=1, keepdims=True)
        unit = np.divide(directions_xy, norms, out=np.zeros_like(directions_xy), where=norms > 1e-12)
        xy = np.empty((2 * len(origins_xy), 2))
        xy[0::2], xy[1::2] = origins_xy, origins_xy + length_m * unit
        self._lines.setData(xy[:, 0], xy[:, 1])
        self._refs.setData(origins_xy[:, 0], origins_xy[:, 1])

    def set_estimates(
        self,
        estimates: Mapping[str, Sequence[float]],
        colours: Mapping[str, str],
        truth_xy: Sequence[float] | None = None,
    ) -> None:
        """Stars at each method's estimate (``{method: (x, y, …)}``) and a cross at the truth."""
        spots = [
            {"pos": (float(p[0]), float(p[1])), "brush": pg.mkBrush(colours.get(m, "#ffd000")), "data": m}
            for m, p in estimates.items()
            if p is not None
        ]
        self._estimates.setData(spots)
        if truth_xy is None:
            self._truth.clear()
        else:
            self._truth.setData([float(truth_xy[0])], [float(truth_xy[1])])

    def set_uncertainty(self, xy: Sequence[float] | None, radius_m: float | None) -> None:
        """A circle of ``radius_m`` (the localization's uncertainty) around ``xy``; cleared when
        either is missing or the radius is not a finite positive number."""
        if xy is None or radius_m is None or not math.isfinite(radius_m) or radius_m <= 0:
            self._uncertainty.clear()
            return
        angles = np.linspace(0.0, 2 * math.pi, 73)
        self._uncertainty.setData(
            float(xy[0]) + radius_m * np.cos(angles), float(xy[1]) + radius_m * np.sin(angles)
        )

    def uncertainty_circle(self) -> tuple[np.ndarray, np.ndarray]:
        """The drawn circle's ``(x, y)`` points (empty when none)."""
        x, y = self._uncertainty.getData()
        return (np.zeros(0), np.zeros(0)) if x is None else (np.asarray(x), np.asarray(y))

    def set_operator(self, xy: Sequence[float] | None) -> None:
        """Where the (virtual) operator stands now."""
        if xy is None:
            self._operator.clear()
        else:
            self._operator.setData([float(xy[0])], [float(xy[1])])

    def focus(
        self, x_range: tuple[float, float], y_range: tuple[float, float], padding: float = 0.08
    ) -> None:
        self.getPlotItem().setRange(xRange=x_range, yRange=y_range, padding=padding)

    # -- input ----------------------------------------------------------------------------
    def _on_click(self, event) -> None:
        if event.button() != Qt.MouseButton.LeftButton or (event.isAccepted() and event.double()):
            return
        view = self.getPlotItem().vb
        if not view.sceneBoundingRect().contains(event.scenePos()):
            return
        point = view.mapSceneToView(event.scenePos())
        self.clicked.emit(float(point.x()), float(point.y()))

    def click_at(self, x: float, y: float) -> None:
        """Emit :attr:`clicked` as a click at world ``(x, y)`` would (tests, keyboard entry)."""
        self.clicked.emit(float(x), float(y))
