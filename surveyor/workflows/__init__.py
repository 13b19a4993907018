"""One function (or small class) per user task over an open survey; pure, no Qt.

The CLI sub-commands, the GUI tabs and jobs, ``surveyor demo`` and the benchmarks call these
and nothing else for the same work, so a task cannot drift between them. Each workflow takes
the open :class:`db.Survey` and explicit parameters, applies the survey's stored solver
settings in one place (:func:`surveyor.workflows.settings.solver_params`), reports progress
through :class:`surveyor.progress.Progress` (cancellable) and returns plain result objects.
See ``docs/architecture.md``.
"""
