"""`photonbench report` (its parser and run function for now still in harness.report)."""
from harness.report import add_parser  # noqa: F401
