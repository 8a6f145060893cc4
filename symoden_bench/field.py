"""Deprecated: `symoden_bench.field` is now `symoden_bench.models.base`; this name goes in the next
release."""

import warnings

from symoden_bench.models import base as _moved

warnings.warn("symoden_bench.field is now symoden_bench.models.base; the old name goes in the next "
              "release", DeprecationWarning, stacklevel=2)


def __getattr__(name: str):
    return getattr(_moved, name)
