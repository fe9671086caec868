"""Offline GPU-host tooling: bundles for a GPU host without network, and the scripts run there."""
