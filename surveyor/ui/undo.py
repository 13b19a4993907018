"""Undo / redo of plan edits, retakes and capture deletes (QUndoStack commands over the project model).

Every edit is done (and validated) *before* its command is pushed, so a refused edit never
reaches the stack; the first ``redo()`` Qt calls on push is then skipped. Undoing writes the
previous state back through the same :class:`~surveyor.ui.project.ProjectModel` calls. An undo
that the project refuses now (e.g. removing an added point that has captures since) is said in
a dialog and the log, and the stack stays where it was.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence

import numpy as np
from PySide6.QtGui import QUndoCommand

from surveyor.errors import UserInputError
from surveyor.survey.plan import GridPoint

log = logging.getLogger(__name__)

#: Shows a refused undo/redo: ``report(title, error)``.
Reporter = Callable[[str, BaseException], None]


class DoneCommand(QUndoCommand):
    """A command whose action already ran when it was pushed."""

    def __init__(self, text: str, report: Reporter) -> None:
        super().__init__(text)
        self._report = report
        self._pushed = True

    def redo(self) -> None:
        if self._pushed:
            self._pushed = False
            return
        self._run(self.do, "Redo")

    def undo(self) -> None:
        self._run(self.revert, "Undo")

    def _run(self, action: Callable[[], None], what: str) -> None:
        try:
            action()
        except UserInputError as error:
            log.warning("%s %s refused: %s", what.lower(), self.text(), error)
            self.setObsolete(True)
            self._report(f"{what} {self.text()}", error)

    def do(self) -> None:
        raise NotImplementedError

    def revert(self) -> None:
        raise NotImplementedError


class AddPoints(DoneCommand):
    def __init__(self, project, points: Sequence[GridPoint], report: Reporter) -> None:
        text = f"add point {points[0].label}" if len(points) == 1 else f"add {len(points)} points"
        super().__init__(text, report)
        self.project, self.points = project, list(points)

    def do(self) -> None:
        self.project.add_points(self.points)

    def revert(self) -> None:
        for point in self.points:
            self.project.remove_point(point.label)


class RemovePoints(DoneCommand):
    def __init__(self, project, points: Sequence[GridPoint], report: Reporter) -> None:
        super().__init__(f"remove point {', '.join(p.label for p in points)}", report)
        self.project, self.points = project, list(points)

    def do(self) -> None:
        for point in self.points:
            self.project.remove_point(point.label)

    def revert(self) -> None:
        self.project.add_points(self.points)


class EditPoint(DoneCommand):
    """One field of one point; ``before``/``after`` are full points (the label may change)."""

    def __init__(self, project, before: GridPoint, after: GridPoint, report: Reporter) -> None:
        super().__init__(f"edit point {before.label}", report)
        self.project, self.before, self.after = project, before, after

    @staticmethod
    def _fields(point: GridPoint) -> dict:
        return {"label": point.label, "x": point.x, "y": point.y, "z": point.z, "kind": point.kind}

    def do(self) -> None:
        self.project.update_point(self.before.label, **self._fields(self.after))

    def revert(self) -> None:
        self.project.update_point(self.after.label, **self._fields(self.before))


class SetReferences(DoneCommand):
    def __init__(self, project, before, after, report: Reporter) -> None:
        super().__init__("edit reference planes", report)
        self.project, self.before, self.after = project, before, after

    def do(self) -> None:
        self.project.set_references(self.after)

    def revert(self) -> None:
        if self.before is None:
            raise UserInputError("the floor had no stored reference planes before: edit them instead")
        self.project.set_references(self.before)


class MovePlan(DoneCommand):
    """The floor plan's placement (scale, origin, +X direction); the stored image stays as it is."""

    def __init__(self, project, before, after, text: str, report: Reporter) -> None:
        super().__init__(text, report)
        self.project, self.before, self.after = project, before, after

    def do(self) -> None:
        self.project.set_floor_placement(self.after)

    def revert(self) -> None:
        self.project.set_floor_placement(self.before)


class PlacePlan(DoneCommand):
    """The floor plan's image and its placement (scale, origin, +X direction)."""

    def __init__(self, project, before: tuple, after: tuple, text: str, report: Reporter) -> None:
        super().__init__(text, report)
        self.project, self.before, self.after = project, before, after

    def _apply(self, state: tuple[np.ndarray | None, object]) -> None:
        image, plan = state
        if image is None or plan is None:
            raise UserInputError("the floor had no placed plan image before")
        self.project.set_floor_plan(image, plan)

    def do(self) -> None:
        self._apply(self.after)

    def revert(self) -> None:
        self._apply(self.before)


class RetakeShot(DoneCommand):
    """A shot that replaced a point's reference at a heading: undo makes the replaced reference
    current again, redo the retake; the project file keeps both (one current at a time)."""

    def __init__(self, project, replaced_id: int, retake_id: int, text: str, report: Reporter,
                 changed: Callable[[], None]) -> None:
        super().__init__(text, report)
        self.project, self.replaced_id, self.retake_id = project, replaced_id, retake_id
        self.changed = changed

    def do(self) -> None:
        self.project.make_current_reference(self.retake_id)
        self.changed()

    def revert(self) -> None:
        self.project.make_current_reference(self.replaced_id)
        self.changed()


class DeleteShot(DoneCommand):
    """A capture deleted (kept in the file as deleted): undo restores it as it was, redo deletes it
    again. Composes with :class:`RetakeShot`: deleting a retake leaves the shot it replaced as
    history, so undoing the delete and then the retake walks back exactly the way it came."""

    def __init__(self, project, capture_id: int, text: str, report: Reporter,
                 changed: Callable[[], None]) -> None:
        super().__init__(text, report)
        self.project, self.capture_id, self.changed = project, capture_id, changed

    def do(self) -> None:
        self.project.delete_capture(self.capture_id)
        self.changed()

    def revert(self) -> None:
        self.project.restore_capture(self.capture_id)
        self.changed()
