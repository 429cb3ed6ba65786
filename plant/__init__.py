"""soacosim plant: SOA rigid-body dynamics of serial robots (C++17/Eigen core)."""

from .robot import JointLimits, Payload, Robot, check_inertia

__all__ = ["JointLimits", "Payload", "Robot", "check_inertia"]
