"""The one exception type for errors a user can cause."""


class UserError(Exception):
    """Bad input: a file, a field or a value the user can fix.

    The message names the file, the field and the value; the command line prints it
    as one line and exits with code 1.
    """
