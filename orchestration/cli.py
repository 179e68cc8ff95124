"""What every command line of the tooling shares: its exit statuses and an argparse that uses them.

0 ok, 1 bad input (a usage error too: argparse alone exits 2), 3 divergence, 130 interrupted.
"""

import argparse
import sys

EXIT_OK, EXIT_BAD_INPUT, EXIT_DIVERGED, EXIT_INTERRUPTED = 0, 1, 3, 130


class ArgumentParser(argparse.ArgumentParser):
    """argparse with the one exit status of bad input (1) for usage errors too (argparse: 2)."""

    def error(self, message):
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message}\n")
