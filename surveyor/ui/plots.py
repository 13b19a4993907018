"""Small pyqtgraph plots shared by the tabs: error CDFs and the 3D / side view of a localization."""

from __future__ import annotations

import logging
from collections.abc import Mapping, Sequence

import numpy as np
import pyqtgraph as pg
from PySide6.QtCore import QTimer
from PySide6.QtGui import QImage, QOpenGLContext, QVector3D
from PySide6.QtWidgets import QVBoxLayout, QWidget

log = logging.getLogger(__name__)

METHOD_COLOURS = {
    "top1": "#7f7f7f",
    "centroid": "#8c564b",
    "dis": "#2ca02c",
    "ndis": "#17becf",
    "rlm": "#1f77b4",
    "tds": "#ff7f0e",
    "fused": "#d62728",
}


def cdf_curve(errors: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    """Step points of the empirical CDF of ``errors`` (metres); failures (NaN) never reach 1."""
    e = np.asarray(errors, dtype=np.float64)
    n = e.size
    finite = np.sort(e[np.isfinite(e)])
    if not finite.size:
        return np.zeros(0), np.zeros(0)
    return finite, np.arange(1, finite.size + 1) / n


class CdfPlot(pg.PlotWidget):
    """Cumulative distribution of position errors per method."""

    def __init__(self, title: str = "Error CDF", parent=None) -> None:
        super().__init__(parent, title=title)
        item = self.getPlotItem()
        item.setLabel("bottom", "error", units="m")
        item.getAxis("bottom").enableAutoSIPrefix(False)  # metres like every number beside it
        item.setLabel("left", "fraction of queries")
        item.showGrid(x=True, y=True, alpha=0.3)
        item.setYRange(0, 1.02, padding=0)
        self.legend = item.addLegend(offset=(-10, 10))

    def set_errors(
        self, errors: Mapping[str, Sequence[float]], style: Mapping[str, str] | None = None
    ) -> None:
        """``{name: errors in metres}``; ``style`` maps a name to a colour (default by method)."""
        item = self.getPlotItem()
        item.clear()
        self.legend.clear()
        for i, (name, values) in enumerate(errors.items()):
            x, y = cdf_curve(values)
            if not x.size:
                continue
            colour = (style or {}).get(name) or METHOD_COLOURS.get(name.split()[0], pg.intColor(i))
            dashed = name.endswith("2D")
            pen = pg.mkPen(
                colour,
                width=2,
                style=pg.QtCore.Qt.PenStyle.DashLine if dashed else pg.QtCore.Qt.PenStyle.SolidLine,
            )
            # An empirical CDF is a step function: it jumps at each error and is flat between.
            edges = np.r_[0.0, x, x[-1] * 1.05 + 1e-3]
            item.plot(edges, np.r_[0.0, y], pen=pen, name=name, stepMode="center")


def _uniform(image: QImage) -> bool:
    """Whether every sampled pixel of ``image`` has the same colour (nothing was drawn)."""
    first = image.pixel(0, 0)
    step_x, step_y = max(1, image.width() // 40), max(1, image.height() // 40)
    return all(
        image.pixel(x, y) == first
        for x in range(0, image.width(), step_x)
        for y in range(0, image.height(), step_y)
    )


def opengl_available() -> bool:
    """Whether an OpenGL context can be made (not on the offscreen platform of CI and tests)."""
    context = QOpenGLContext()
    return bool(context.create())


class SideView(QWidget):
    """The 3D view of a localization: pyqtgraph.opengl when OpenGL works, else a 2D x–z side view.

    ``set_scene`` takes reference centres ``(N, 3)``, line directions ``(N, 3)``, the estimate
    ``(3,)`` and the optional truth ``(3,)``, all in world metres. Some drivers create a context
    and then draw nothing (seen under Xvfb): the first frame is read back and, when it is blank,
    the view falls back to the 2D side view.
    """

    def __init__(self, parent=None, *, use_opengl: bool | None = None) -> None:
        super().__init__(parent)
        self._layout = QVBoxLayout(self)
        self._layout.setContentsMargins(0, 0, 0, 0)
        self._scene: tuple | None = None
        self.opengl = opengl_available() if use_opengl is None else use_opengl
        if self.opengl:
            import pyqtgraph.opengl as gl

            self.view = gl.GLViewWidget()
            self.view.setCameraPosition(distance=12, elevation=25, azimuth=-60)
            self.view.addItem(gl.GLGridItem())
            self._gl_items: list = []
            self._layout.addWidget(self.view)
        else:
            self._build_2d()

    def _build_2d(self) -> None:
        self.view = pg.PlotWidget(title="Side view x–z (no OpenGL 3D)")
        item = self.view.getPlotItem()
        item.setLabel("bottom", "x", units="m")
        item.setLabel("left", "z (height)", units="m")
        for axis in ("bottom", "left"):
            item.getAxis(axis).enableAutoSIPrefix(False)
        item.showGrid(x=True, y=True, alpha=0.3)
        item.setAspectLocked(True)
        self._lines = item.plot(pen=pg.mkPen("#8040c0", width=1.5), connect="pairs")
        self._refs = pg.ScatterPlotItem(size=9, symbol="s", brush=pg.mkBrush("#e0c0ff"))
        self._est = pg.ScatterPlotItem(size=14, symbol="star", brush=pg.mkBrush("#d62728"))
        self._truth = pg.ScatterPlotItem(
            size=12, symbol="x", pen=pg.mkPen("k", width=2), brush=pg.mkBrush("k")
        )
        for layer in (self._refs, self._est, self._truth):
            item.addItem(layer)
        self._layout.addWidget(self.view)

    def showEvent(self, event) -> None:
        super().showEvent(event)
        if self.opengl:
            QTimer.singleShot(300, self.check_drawing)

    def check_drawing(self) -> bool:
        """Fall back to 2D when the GL view's frame is blank (its grid draws lines when GL works);
        ``True`` while OpenGL is in use."""
        if not self.opengl or not self.view.isVisible():
            return self.opengl
        frame = self.view.grabFramebuffer()
        if frame.isNull() or _uniform(frame):
            log.warning("OpenGL draws nothing here: the localization view falls back to the 2D side view")
            self._layout.removeWidget(self.view)
            self.view.deleteLater()
            self.opengl = False
            self._build_2d()
            if self._scene is not None:
                self.set_scene(*self._scene)
        return self.opengl

    def set_scene(
        self,
        refs: np.ndarray,
        directions: np.ndarray,
        estimate: np.ndarray | None,
        truth: np.ndarray | None = None,
        length_m: float = 3.0,
    ) -> None:
        self._scene = (refs, directions, estimate, truth, length_m)
        refs = np.asarray(refs, dtype=np.float64).reshape(-1, 3)
        directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        norms = np.linalg.norm(directions, axis=1, keepdims=True)
        unit = np.divide(directions, norms, out=np.zeros_like(directions), where=norms > 1e-12)
        ends = refs + length_m * unit
        if self.opengl:
            self._set_gl(refs, ends, estimate, truth)
            return
        xy = np.empty((2 * len(refs), 2))
        xy[0::2], xy[1::2] = refs[:, [0, 2]], ends[:, [0, 2]]
        if len(xy):
            self._lines.setData(xy[:, 0], xy[:, 1])
        else:
            self._lines.clear()
        self._refs.setData(refs[:, 0], refs[:, 2])
        self._est.setData(
            [] if estimate is None else [estimate[0]], [] if estimate is None else [estimate[2]]
        )
        self._truth.setData([] if truth is None else [truth[0]], [] if truth is None else [truth[2]])

    def _set_gl(self, refs, ends, estimate, truth) -> None:
        import pyqtgraph.opengl as gl

        for item in self._gl_items:
            self.view.removeItem(item)
        self._gl_items = []
        if len(refs):
            segments = np.empty((2 * len(refs), 3))
            segments[0::2], segments[1::2] = refs, ends
            self._gl_items.append(
                gl.GLLinePlotItem(pos=segments, mode="lines", color=(0.5, 0.25, 0.75, 1), width=2)
            )
            self._gl_items.append(gl.GLScatterPlotItem(pos=refs, color=(0.6, 0.4, 0.9, 1), size=8))
        if estimate is not None:
            self._gl_items.append(
                gl.GLScatterPlotItem(
                    pos=np.asarray(estimate).reshape(1, 3), color=(0.85, 0.15, 0.15, 1), size=14
                )
            )
            self.view.opts["center"] = QVector3D(*map(float, estimate))
        if truth is not None:
            self._gl_items.append(
                gl.GLScatterPlotItem(pos=np.asarray(truth).reshape(1, 3), color=(0, 0, 0, 1), size=10)
            )
        for item in self._gl_items:
            self.view.addItem(item)
