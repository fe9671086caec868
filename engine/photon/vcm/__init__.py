"""Vertex connection and merging on the device: lights with their densities (lights.py), the
light-subpath, camera-subpath and merging kernels (kernels.py), one device's passes (runner.py)."""
