"""The virtual operator of the demo: walks to each target, turns, holds still, aims the laser.

Only used with virtual devices (``--demo``, tests, screenshots): with real hardware a person
does all of this.
"""

from __future__ import annotations

import math

import numpy as np
from PySide6.QtCore import QObject, QTimer, Signal

from surveyor.geometry.attitude import look_rotation, yaw_pitch_roll
from surveyor.survey.plan import angle_difference


class VirtualWalker(QObject):
    """Moves the virtual operator to a target pose (demo mode): walks, turns, then holds still.

    With a manual clock (tests, screenshots) it arrives at once and advances the clock by the hold
    time, so the phone has a steady window; on the real clock it walks at ``speed_m_s``.

    Signals
    -------
    arrived():
        The operator stands at the target and has held still for the hold window.
    """

    arrived = Signal()

    def __init__(
        self,
        operator,
        clock,
        rng: np.random.Generator,
        hold_s: float,
        *,
        speed_m_s: float = 2.0,
        turn_deg_s: float = 180.0,
        parent: QObject | None = None,
    ) -> None:
        super().__init__(parent)
        self.operator = operator
        self.clock = clock
        self.rng = rng
        self.hold_s = hold_s
        self.speed_m_s = speed_m_s
        self.far_m = 5.0
        self.turn_rad_s = math.radians(turn_deg_s)
        self._goal: tuple[np.ndarray, float] | None = None
        self._hold_until: float | None = None
        self.standing = False
        self._timer = QTimer(self)
        self._timer.setInterval(33)
        self._timer.timeout.connect(self._step)

    def go_to(self, position: np.ndarray, yaw: float) -> None:
        """Walk to ``position`` (m) and look along ``yaw`` (rad), with a hand's placement error."""
        # The operator stands where the tripod is put: within about a centimetre of the mark.
        goal = np.asarray(position, dtype=np.float64) + self.rng.normal(0.0, [0.01, 0.01, 0.01])
        yaw = yaw + math.radians(self.rng.uniform(-1.0, 1.0))
        self._goal = (goal, yaw)
        self.standing = False
        if hasattr(self.clock, "advance"):
            self.operator.set(look_rotation(yaw), goal)
            self.clock.advance(self.hold_s)
            self.standing = True
            self.arrived.emit()
            return
        self._hold_until = None
        _, current = self.operator.get()
        if float(np.linalg.norm(goal - current)) > self.far_m:
            # Across the building the operator is simply there (a newcomer need not wait); the
            # last metres and the turn are animated.
            R, _ = self.operator.get()
            self.operator.set(R, goal)
        self._timer.start()

    def _step(self) -> None:
        goal, goal_yaw = self._goal
        R, C = self.operator.get()
        yaw = yaw_pitch_roll(R)[0]
        dt = self._timer.interval() / 1000.0
        delta = goal - C
        distance = float(np.linalg.norm(delta))
        turn = angle_difference(goal_yaw, yaw)
        if distance > 1e-3 or abs(turn) > 1e-3:
            step = min(1.0, self.speed_m_s * dt / distance) if distance > 1e-9 else 1.0
            C = C + delta * step
            yaw = yaw + max(-self.turn_rad_s * dt, min(self.turn_rad_s * dt, turn))
            self.operator.set(look_rotation(yaw), C)
            return
        if self._hold_until is None:
            self._hold_until = self.clock() + self.hold_s
        elif self.clock() >= self._hold_until:
            self._timer.stop()
            self.standing = True
            self.arrived.emit()

    def stop(self) -> None:
        self._timer.stop()


def rangefinder_aimer(operator):
    """``aim(direction)`` pointing the virtual rangefinder along a world axis (``None``: back to forward)."""
    axes = {
        "+x": (1, 0, 0),
        "-x": (-1, 0, 0),
        "+y": (0, 1, 0),
        "-y": (0, -1, 0),
        "+z": (0, 0, 1),
        "-z": (0, 0, -1),
    }

    def aim(direction: str | None) -> None:
        if direction is None:
            operator.rangefinder_axis_c = np.array([0.0, 0.0, 1.0])
            return
        R_wc, _ = operator.get()
        # The laser's direction in camera axes, so it points along the world axis asked for.
        operator.rangefinder_axis_c = R_wc.T @ np.asarray(axes[direction], dtype=np.float64)

    return aim
