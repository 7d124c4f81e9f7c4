"""Small helpers shared by the command-line tools (scenes, report, bench, soak)."""
import argparse
import os


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error message and exit status 2 (instead of usage + message)."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message}\n")


def _whole_number(text: str, low: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < low:
        raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
    return value


def positive_int(text: str) -> int:
    """argparse type: a whole number >= 1."""
    return _whole_number(text, 1)


def non_negative_int(text: str) -> int:
    """argparse type: a whole number >= 0."""
    return _whole_number(text, 0)


def check_output_folder(parser: argparse.ArgumentParser, path, flag: str = "--out") -> None:
    """Create the folder ``path`` if needed and make sure it is writable, or exit through
    ``parser.error`` (one line, status 2) before any work is done."""
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as err:
        parser.error(f"{flag} {path}: cannot create the folder ({err.strerror or err})")
    if not os.path.isdir(path) or not os.access(path, os.W_OK | os.X_OK):
        parser.error(f"{flag} {path}: the folder is not writable")


def check_output_file(parser: argparse.ArgumentParser, path, flag: str = "--output") -> None:
    """The folder of the file ``path`` must exist or be creatable, and be writable."""
    check_output_folder(parser, os.path.dirname(os.path.abspath(path)), flag)
    if os.path.isdir(path):
        parser.error(f"{flag} {path}: is a folder, not a file")
