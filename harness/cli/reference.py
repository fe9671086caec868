"""`photonbench reference` (its parser and run function for now still in harness.reference)."""
from harness.reference import add_parser  # noqa: F401
