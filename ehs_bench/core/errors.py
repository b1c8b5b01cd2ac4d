"""The error every command turns into one line and exit 2 (kept free of imports, so the CLI's
entry point can catch it without loading the config machinery)."""


class ConfigError(Exception):
    """A config problem, already phrased for the user as 'FILE: KEY: what was expected'."""
