"""Node registration: each node's submaps placed in one 3D frame by a similarity transform (no torch here)."""

from colonslam.register.model import NodeRegistration, SubmapPlacement
from colonslam.register.store import read_registration, registration_path, write_registration

__all__ = ["NodeRegistration", "SubmapPlacement", "read_registration", "registration_path", "write_registration"]
