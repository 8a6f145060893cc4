"""Deprecated: `symoden_bench.nn` is now `symoden_bench.models.layers`; this name goes in the next
release."""

import warnings

from symoden_bench.models import layers as _moved

warnings.warn("symoden_bench.nn is now symoden_bench.models.layers; the old name goes in the next "
              "release", DeprecationWarning, stacklevel=2)


def __getattr__(name: str):
    return getattr(_moved, name)
