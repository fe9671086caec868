"""``photonbench report``: tables and plots of an experiment's results, beside the paper's.

The package, from the bottom up (a module imports only those before it here, and :mod:`.fits`):

* :mod:`.quantities`: CSV cells, validation, :class:`Q`, :func:`ratio` and :func:`within_noise`,
  the one rule for comparing two numbers of a report.
* :mod:`.fmt`: numbers with their spread, Markdown tables, the README's wrapped lines.
* :mod:`.rows`: rows merged over trials (:func:`aggregate_trials`), labelled (:func:`config_label`),
  matched with the paper's numbers (:func:`paper_matches`).
* :mod:`.peers`: our best kd-tree against Warp's BVH and Mitsuba, like for like (:func:`kd_vs_peers`).
* :mod:`.staleness`: git's word on whether the code that produced the rows (:data:`MEASURED_CODE`)
  is the code here (:func:`provenance`, :func:`stale_clause`).
* :mod:`.plots`, then one module per report style (:mod:`.table`, :mod:`.stages`,
  :mod:`.scaling`, :mod:`.photons`, :mod:`.kernels`, :mod:`.build`), each with its plots.
* :mod:`.make`: :func:`make_report`, the README.md of one experiment, its style from :data:`STYLES`.
* :mod:`.headlines` and :mod:`.readme`: the top-level README's results section
  (:func:`readme_results` of the experiments; the whole section, the studies' lines included, is
  ``harness.studies.readme.readme_results``, above the studies).
* Beside them: :mod:`.fits` (the scaling fits), :mod:`.metrics` (image metrics), :mod:`.baseline`
  (``bench --baseline``), :mod:`.compare` (image comparison).

The verb's parser and run function are in ``harness.cli.report``.
"""
from harness.report.quantities import (Q, Ratio, q_inverse, q_of, q_paper, ratio, truthy, validation_columns,
                                       validation_state, within_noise)
from harness.report.fmt import fmt_value
from harness.report.rows import aggregate_trials, config_label, paper_matches, prepare_rows
from harness.report.peers import kd_vs_peers
from harness.report.staleness import (MEASURED_CODE, git_cannot_tell, measured_code_changes, provenance,
                                      provenance_lines, provenance_summary, stale_clause)
from harness.report.kernels import kernel_stage
from harness.report.scaling import scaling_series
from harness.report.make import STYLES, counts_text, default_report_dir, make_report
from harness.report.readme import (README, RESULTS_BEGIN, RESULTS_END, readme_results, readme_section,
                                   results_commits, update_readme)

__all__ = ["Q", "Ratio", "q_inverse", "q_of", "q_paper", "ratio", "truthy", "validation_columns",
           "validation_state", "within_noise", "fmt_value", "aggregate_trials", "config_label", "paper_matches",
           "prepare_rows", "kd_vs_peers", "MEASURED_CODE", "git_cannot_tell", "measured_code_changes", "provenance",
           "provenance_lines", "provenance_summary", "stale_clause", "kernel_stage", "scaling_series", "STYLES",
           "counts_text", "default_report_dir", "make_report", "README", "RESULTS_BEGIN", "RESULTS_END",
           "readme_results", "readme_section", "results_commits", "update_readme"]
