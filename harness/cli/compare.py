"""`photonbench compare` (its parser and run function for now still in harness.compare)."""
from harness.compare import add_parser  # noqa: F401
