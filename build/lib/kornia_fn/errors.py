"""The errors kornia_fn raises for bad input: each message names the argument and what it must be.

They subclass the built-in error a caller would expect (``ValueError``, ``TypeError``, ``KeyError``), so existing
``except ValueError`` code keeps working, and :class:`InputError` catches them all.
"""

from __future__ import annotations

__all__ = ["InputError", "InputKeyError", "InputTypeError", "OutputPathError"]


class InputError(ValueError):
    """An input to kornia_fn has a wrong value (shape, range, NaN, too few matches, ...)."""


class InputTypeError(InputError, TypeError):
    """An input to kornia_fn has a wrong type or dtype."""


class InputKeyError(InputError, KeyError):
    """An input dict lacks a key kornia_fn needs."""

    def __str__(self) -> str:  # KeyError would print the message in quotes
        return str(self.args[0]) if self.args else ""


class OutputPathError(InputError):
    """An output path cannot take the result: a folder, an existing file (without ``overwrite``), an extension the
    writer does not know, or a folder that cannot be written. Raised before any work is done."""
