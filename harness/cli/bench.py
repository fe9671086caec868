"""`photonbench bench` (its parser and run function for now still in harness.bench)."""
from harness.bench import add_parser  # noqa: F401
