"""User-facing errors: the command line prints them as one paragraph and exits with status 2."""


class DedError(Exception):
    """An error caused by the user's input (a file, a flag, a cache), not by a bug in ded."""


class InputFileError(DedError):
    """A data file that cannot be read as NGSIM: names the file, and the line or column at fault."""
