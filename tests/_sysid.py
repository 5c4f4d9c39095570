"""What the sysid tests share to run ``jaxpole identify`` (the ``no_work`` fixture
is in ``tests/conftest.py``)."""

from jaxpole.cli import main


def identify_cli(argv) -> int:
    """``jaxpole identify ARGV`` in this process, through the common handler; its
    exit status."""
    return main(["identify", *argv])
