"""The command-line tools of ``kornia-fn``, one module each, each with ``main(argv) -> int``.

- :mod:`~kornia_fn.tools.match`: two images in, FNFilter's relative pose out.
- :mod:`~kornia_fn.tools.dump`: calibrated images to an OANet-format HDF5 file.
- :mod:`~kornia_fn.tools.evaluate`: checkpoints and robust estimators side by side on one OANet-format file.
- :mod:`~kornia_fn.tools.demo`: FNFilter on fresh synthetic pairs.
- :mod:`~kornia_fn.tools.generate`: synthetic pairs in OANet's HDF5 layout.
"""
