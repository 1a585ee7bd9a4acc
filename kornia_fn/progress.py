"""A progress bar for long loops: tqdm where it is installed, else a plain counter on stderr.

Its own small module because both the library (:mod:`kornia_fn.data.oanet`'s writer) and the tools use it, and the
library never imports :mod:`kornia_fn.tools`.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import Any, Optional

__all__ = ["progress"]


def progress(iterable: Iterable[Any], total: Optional[int], description: str, enabled: bool = True,
             unit: str = "pair") -> Iterable[Any]:
    """Wraps ``iterable`` in a tqdm bar (or a plain stderr counter without tqdm) when ``enabled``.

    Args:
        iterable: what to iterate over.
        total: its length, if known.
        description: the bar's label.
        enabled: ``False`` returns ``iterable`` unchanged.
        unit: what one item is called.

    Returns:
        An iterable over the same items.

    Example:
        >>> list(progress(range(3), 3, "counting", enabled=False))
        [0, 1, 2]
    """
    if not enabled:
        return iterable
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm comes with lightning

        def counter() -> Iterator[Any]:
            for done, item in enumerate(iterable, 1):
                if done % 100 == 0 or done == total:
                    print(f"\r{description}: {done}/{total or '?'}", end="", file=sys.stderr, flush=True)
                yield item
            print(file=sys.stderr)

        return counter()
    return tqdm(iterable, total=total, desc=description, unit=unit)
