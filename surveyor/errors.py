"""Error types shared by the core, the CLI and the GUI."""


class SurveyorError(Exception):
    """Base class of all errors Surveyor raises on purpose."""


class UserInputError(SurveyorError):
    """Bad input from a person: a wrong path, a bad argument, a file that does not decode.

    The CLI prints ``str(error)`` on one line and exits with code 2; the GUI shows it in a dialog.
    """
