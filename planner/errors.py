"""The one error type for bad input, raised at the boundary (files, CLI, scenarios)."""


class InputError(ValueError):
    """Bad user input: a missing or malformed file, an out-of-range value, NaN, ...

    The message is one line that names the problem; the CLI prints it and exits 2.
    """
