"""Baseline model families of the SymODEN benchmark: naive, geometric, HNN. Each is a
`symoden_bench.models.base.VectorField`; the registry `symoden_bench.models` names them."""

from baselines.geometric import Geometric
from baselines.hnn import HNN
from baselines.naive import Naive

__all__ = ["Naive", "Geometric", "HNN"]
