"""``kornia-fn generate``: synthetic pairs in OANet's HDF5 layout (:mod:`kornia_fn.data.synthetic`), summarized."""

from __future__ import annotations

import argparse
import sys
import time
from typing import Optional, Sequence

from kornia_fn.errors import InputError, OutputPathError
from kornia_fn.tools import HelpFormatter, positive_int, seed_int

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    from kornia_fn.data.synthetic import SyntheticConfig

    parser = argparse.ArgumentParser(prog="kornia-fn generate", formatter_class=HelpFormatter,
                                     description="Write synthetic correspondences in OANet's HDF5 layout and print "
                                                 "the file's statistics.")
    parser.add_argument("path", help="output .hdf5 file (only summarized with --summary-only)")
    parser.add_argument("--pairs", type=positive_int, default=200, help="number of pairs to write")
    parser.add_argument("--correspondences", type=positive_int, default=SyntheticConfig.num_correspondences,
                        help="correspondences per pair")
    parser.add_argument("--seed", type=seed_int, default=0, help="seed of the split: pair i depends on (seed, i) only")
    parser.add_argument("--summary-only", action="store_true", help="do not generate, only summarize PATH")
    parser.add_argument("--overwrite", action="store_true", help="replace PATH if it exists")
    return parser


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run ``kornia-fn generate``; prints the summary to stdout and returns 0."""
    from kornia_fn.data.oanet import UnreadableFileError, format_summary, summarize_oanet_file
    from kornia_fn.data.synthetic import SyntheticConfig, generate_synthetic_split

    parser = _parser()
    args = parser.parse_args(argv)
    if not args.summary_only:
        begin = time.perf_counter()
        config = SyntheticConfig(num_correspondences=args.correspondences)
        try:  # the path is checked before any pair is made
            generate_synthetic_split(args.path, args.pairs, config, args.seed, overwrite=args.overwrite)
        except OutputPathError as error:
            parser.error(str(error))
        except MemoryError:
            raise SystemExit(f"kornia-fn generate: not enough memory for pairs of {args.correspondences:,} "
                             f"correspondences; ask for fewer (--correspondences); {args.path} was not written (an "
                             "existing file is kept)") from None
        except KeyboardInterrupt:
            print(f"kornia-fn generate: interrupted; {args.path} was not written (an existing file is kept)",
                  file=sys.stderr)
            return 130
        print(f"wrote {args.pairs} pairs x {args.correspondences} correspondences to {args.path} in "
              f"{time.perf_counter() - begin:.1f} s", file=sys.stderr)
    try:
        print(format_summary(summarize_oanet_file(args.path)))
    except (InputError, FileNotFoundError, UnreadableFileError) as error:  # --summary-only of a bad file
        raise SystemExit(f"kornia-fn generate: {error}") from None
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
