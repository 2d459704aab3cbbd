"""What every test process shares."""

import signal


def pytest_configure(config):
    """pytest-xdist's worker processes start with SIGINT ignored, and every process they start
    inherits that (a POSIX rule that the trainer and the sweep follow: an ignored SIGINT stays
    ignored). The Ctrl-C tests need Python's usual handler, as in a terminal."""
    if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
