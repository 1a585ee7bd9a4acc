"""Training on top of the kornia_fn library: data, Lightning module, command line."""
