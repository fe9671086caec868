"""`photonbench equal-time` (its parser and run function for now still in harness.studies.equal_time)."""
from harness.studies.equal_time import add_parser  # noqa: F401
