"""The errors kornia_fn raises for bad input: each message names the argument and what it must be.

They subclass the built-in error a caller would expect (``ValueError``, ``TypeError``, ``KeyError``), so existing
``except ValueError`` code keeps working, and :class:`InputError` catches them all.
"""

from __future__ import annotations

from collections.abc import Sequence

__all__ = ["ChangedImagesError", "InputError", "InputKeyError", "InputTypeError", "OutputPathError"]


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


class ChangedImagesError(InputError):
    """Image files changed since an output was written from them (their SHA-256 is not the one stored there): what
    it holds of them (keypoints, matches, records) is of the old files and is not mixed with new ones.

    Args:
        holder: the output, as the message names it (``"the database db.db"``).
        names: the changed images.
        advice: what to do (``"pass --overwrite to start afresh, or give another --database"``).
    """

    def __init__(self, holder: str, names: Sequence[str], advice: str) -> None:
        listed = ", ".join(names[:5]) + (f" and {len(names) - 5} more" if len(names) > 5 else "")
        super().__init__(f"image(s) {listed} changed since {holder} was written (the file's SHA-256 is not the one "
                         f"stored there; what it holds of them is of the old file): {advice}")
        self.names = list(names)
