"""`photonbench estimator-study` (its parser and run function for now still in harness.studies.estimator_study)."""
from harness.studies.estimator_study import add_parser  # noqa: F401
