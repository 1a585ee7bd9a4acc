"""Structure from motion with FNFilter as COLMAP's two-view verifier (pycolmap, the ``sfm`` extra).

- :mod:`~kornia_fn.sfm.verification`: the per-pair decision (torch only);
- :mod:`~kornia_fn.sfm.database`: a COLMAP database written through :class:`pycolmap.Database`;
- :mod:`~kornia_fn.sfm.mapping`: :func:`pycolmap.incremental_mapping` (or the global mapper) on it;
- :mod:`~kornia_fn.sfm.evaluation`: a model against ground-truth cameras.

pycolmap is imported by the functions that use it, never at import time.
"""
