"""Baseline model families (naive, geometric, HNN) of the SymODEN benchmark."""
