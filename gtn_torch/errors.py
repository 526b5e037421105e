"""Domain exceptions: every user-facing validation raises one of these with a message naming the problem."""


class GtnInputError(ValueError):
    """Bad user input: wrong shape, non-finite values, unnormalised quaternion, too few demos, ..."""


class ModelFormatError(GtnInputError):
    """A saved model or data file that is malformed or of another format version."""
