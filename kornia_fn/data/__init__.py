"""Correspondence data: OANet's HDF5 format (:mod:`kornia_fn.data.oanet`), the synthetic generator
(:mod:`kornia_fn.data.synthetic`), batching (:mod:`kornia_fn.data.collate`) and exact augmentations
(:mod:`kornia_fn.data.augment`: cameras rolled about their optical axes)."""
