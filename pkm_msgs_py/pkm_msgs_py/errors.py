"""The interface's error types, shared by the conversions (convert.py) and the node runner
(topics.run_node), which turns a :class:`ParameterError` into one fatal log line."""

from __future__ import annotations

__all__ = ["MessageError", "ParameterError", "RobotDescriptionError"]


class MessageError(ValueError):
    """A malformed or unacceptable message; ``reason`` is a short tag (for goals: nan, frame)."""

    def __init__(self, message: str, reason: str = "malformed"):
        super().__init__(message)
        self.reason = reason


class ParameterError(ValueError):
    """A bad node parameter; the message starts with the parameter's name."""


class RobotDescriptionError(ValueError):
    """A robot description value is missing, unknown or out of range; the message names it
    (pkm_msgs_py.robot and pkm_msgs_py.planar; re-exported by pkm_msgs_py.robot)."""
