"""Photon indexes; importing this package registers every one of them."""
from . import hashgrid, kd_cells  # noqa: F401  (each registers itself)
from .base import INDEXES, PhotonIndex, get_index, names  # noqa: F401
