"""Error types shared by the core, the CLI and the GUI."""


class SurveyorError(Exception):
    """Base class of all errors Surveyor raises on purpose."""


class UserInputError(SurveyorError):
    """Bad input from a person: a wrong path, a bad argument, a file that does not decode.

    The CLI prints ``str(error)`` on one line and exits with :attr:`exit_code` (2); the GUI shows it
    in a dialog.
    """

    exit_code = 2


class ResourceError(UserInputError):
    """The machine, not the input, stopped the work: disk full, no permission, a lock held by
    another process. One line like :class:`UserInputError`, but :attr:`exit_code` 1 (the same
    command may succeed later), and the message says the file itself is not damaged.
    """

    exit_code = 1
