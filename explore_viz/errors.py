"""Errors that reach the user as one line (the CLI prints them without a traceback)."""


class UserError(Exception):
    """Bad input or an impossible request, explained in one line."""
