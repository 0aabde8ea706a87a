"""Errors a user can cause: the CLI prints them as one line, without a traceback."""

import importlib


class UserError(Exception):
    """A problem with the user's input, config or artifacts; the message says what to do."""


class MissingArtifactError(UserError):
    """An upstream artifact is not built; the message names the command that builds it."""


#: exit status of the CLI: a user error (bad config or input), an unknown stage or option, a stage whose
#: input is not built yet (the message names the command that builds it)
EXIT_USER_ERROR, EXIT_UNKNOWN, EXIT_NOT_BUILT = 1, 2, 3


def require_modules(need: str, install: str, *modules: str) -> None:
    """Import an optional dependency's ``modules``; where one is missing, a one-line UserError: ``need``
    (what needs which package), the missing module and the ``install`` command."""
    for name in modules:
        try:
            importlib.import_module(name)
        except ImportError as err:
            raise UserError(f"{need} ({err.name or name} is not importable): {install}") from None
