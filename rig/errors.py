"""The two ways a command fails, as the command-line contract tells them apart."""


class BadInput(Exception):
    """The user's input is wrong (bad option, bad file, out-of-range value): exit 2."""


class RunFailed(Exception):
    """The run itself failed (device stopped answering, solver failed, ...): exit 1."""
