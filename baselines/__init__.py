"""Baseline model families of the SymODEN benchmark: naive, geometric, HNN, and the Lagrangian
families LNN and DeLaN. Each is a
`symoden_bench.models.base.VectorField`; the registry `symoden_bench.models` names them."""

from baselines.delan import DeLaN
from baselines.geometric import Geometric
from baselines.hnn import HNN
from baselines.lnn import LNN
from baselines.naive import Naive

__all__ = ["Naive", "Geometric", "HNN", "LNN", "DeLaN"]
