"""Typed errors with context, shared by every stage.

Every error names the input it is about and what was expected, so that a
user (or the node's ``~/status``) can act on the one-line message.
"""

from __future__ import annotations


class PanoImagerError(Exception):
    """Base class of every error this package raises on purpose."""


class InputError(PanoImagerError, ValueError):
    """An input (image, bag, topic, file, array) is not what was expected.

    Attributes:
        input_name: what the bad input is (``"panorama 2"``, ``"/camera/image"``...).
        expected: what was expected instead, in words.
    """

    def __init__(self, input_name: str, expected: str) -> None:
        self.input_name = input_name
        self.expected = expected
        super().__init__(f"{input_name}: {expected}")


class ConfigError(PanoImagerError, ValueError):
    """A configuration value is out of range or unknown."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"config '{key}': {problem}")


class BackendUnavailableError(PanoImagerError, RuntimeError):
    """A backend cannot run here (missing package, missing checkpoint file, no CUDA)."""

    def __init__(self, backend: str, reason: str) -> None:
        self.backend = backend
        self.reason = reason
        super().__init__(f"backend '{backend}' unavailable: {reason}")


class CancelledError(PanoImagerError):
    """A job was cancelled through its cancellation token."""


class NumericalError(PanoImagerError, FloatingPointError):
    """NaN or Inf appeared; ``step`` names where."""

    def __init__(self, step: str, detail: str) -> None:
        self.step = step
        super().__init__(f"non-finite values at {step}: {detail}")
