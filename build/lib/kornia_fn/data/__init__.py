"""Correspondence data: OANet's HDF5 format (:mod:`kornia_fn.data.oanet`) and the synthetic generator
(:mod:`kornia_fn.data.synthetic`)."""
