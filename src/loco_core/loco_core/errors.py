"""Errors a user can cause (bad files, bad values): printed as one line, never a traceback."""


class LocoError(Exception):
    """Base of every error that names a user mistake."""


class ConfigError(LocoError, ValueError):
    """A configuration or scenario file is missing, malformed or out of range."""
