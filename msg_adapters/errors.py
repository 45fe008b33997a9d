"""The adapters' own typed errors: msg_adapters depends on nothing in panoimager_ros.

They carry the same fields and one-line messages as panoimager_ros's ``InputError`` and
``ConfigError``; the package's readers (io/inputs.py, the node) turn them into those at the boundary.
"""

from __future__ import annotations


class AdapterError(ValueError):
    """Base class of every error the adapters raise on purpose."""


class MessageError(AdapterError):
    """A message, array or type name is not what was expected.

    Attributes:
        input_name: what the bad input is (``"/camera/image encoding 'yuv'"``, ``"pose orientation"``...).
        expected: what was expected instead, in words.
    """

    def __init__(self, input_name: str, expected: str) -> None:
        self.input_name = input_name
        self.expected = expected
        super().__init__(f"{input_name}: {expected}")


class AdapterConfigError(AdapterError):
    """A setting of an adapter (status kind, watchdog timeout) is out of range or unknown."""

    def __init__(self, key: str, problem: str) -> None:
        self.key = key
        self.problem = problem
        super().__init__(f"config '{key}': {problem}")
