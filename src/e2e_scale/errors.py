"""Errors a user can cause: the CLI prints them as one line, without a traceback."""


class UserError(Exception):
    """A problem with the user's input, config or artifacts; the message says what to do."""


class MissingArtifactError(UserError):
    """An upstream artifact is not built; the message names the command that builds it."""
