"""The bench: experiments (TOML files in experiments/) run over their grids into results tables.

    harness.bench.schema      the experiment file's tables and each kind's parameters (pydantic)
    harness.bench.experiment  Experiment and its grid Points; load_experiment, list_experiments
    harness.bench.runner      run_experiment (trials, --resume, cluster), rows, read_results
    harness.bench.measures    the measures by row kind: rays, mitsuba, photons, build, kernels
                              (sharing frames: cached tracers, frame rays, hit comparisons)
    harness.bench.cluster     points and photon passes on a Ray cluster
The `bench` verb is harness.cli.bench; a row's provenance (commit, versions) harness.provenance.

Library use::

    from harness.bench import load_experiment, run_experiment
    exp = load_experiment("table1")
    table = run_experiment(exp, tiny=True, out="out/t1.csv", measures={"rays": fake, ...})
"""
from harness.bench.experiment import (EXPERIMENTS_DIR, REPORTS_DIR, ROOT, Experiment, Point, default_results_path,
                                      experiment_path, list_experiments, load_experiment)
from harness.bench.runner import META_COLUMNS, TEXT_COLUMNS, read_results, run_experiment
from harness.bench.schema import KD_TREE_KINDS, KINDS, ConfigError

__all__ = ["ConfigError", "KINDS", "KD_TREE_KINDS", "META_COLUMNS", "TEXT_COLUMNS", "ROOT", "EXPERIMENTS_DIR",
           "REPORTS_DIR", "Experiment", "Point", "load_experiment", "experiment_path", "list_experiments",
           "default_results_path", "run_experiment", "read_results"]
