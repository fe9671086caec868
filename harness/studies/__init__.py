"""Studies beyond one experiment grid: equal-time, the estimator study, the cluster overhead."""
