"""Exceptions that the command line turns into one-line messages and exit status 2."""


class MagmanError(Exception):
    """Base class of the errors a user can cause (bad input, impossible requests)."""


class ConfigError(MagmanError, ValueError):
    """A platform description is invalid: the message names the field, the value and what is allowed."""
