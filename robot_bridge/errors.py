"""The one base class for mistakes a user can fix: the CLI prints them as one line, exit 2."""


class UserError(Exception):
    """Bad input from the user: a config value, a file, a model, a flag combination."""
