"""The one error type for bad user input: a file, a flag, a scene field, a key.

The command line turns an :class:`InputError` into one line on stderr and exit code 2;
anything else is a bug and keeps its traceback.
"""


class InputError(Exception):
    """Bad input, described in one line that names the problem (and the file or field)."""
