"""The paper's own numbers, for the report to set ours beside (Zhong, Dey, Chakraborty, ICLR 2020,
appendix "Test errors of the tasks", its appendices C (HNN) and D (time horizon), and the
training-set-size figure, whose values come from the arrays behind it in the authors' public
code; docs/paper.md tells where each is used). Errors are per-trajectory squared errors, mean and
std over trajectories, in the paper's units (ours are the same definition)."""

from __future__ import annotations

FAMILIES = ("naive", "geometric", "unstructured", "symoden")

# WIDTHS[family][network][paper task]: the hidden widths of appendix A (docs/paper.md), tasks 1-4;
# tasks 5 and 6 take those of 3 and 4 (`widths`). Geometric has no task 1 model, HNN only task 1.
_L = {1: (300, 300), 2: (300, 300), 3: (400, 400, 400), 4: (400, 400, 400)}
_G = {1: (200, 200), 2: (200, 200), 3: (300, 300), 4: (300, 300)}
WIDTHS = {
    "symoden": {"L": _L, "V": {1: (50, 50), 2: (50, 50), 3: (300, 300), 4: (300, 300)}, "g": _G},
    "unstructured": {"H": {1: (400, 400), 2: (500, 500), 3: (500, 500), 4: (600, 600)},
                     "L": _L, "g": _G},
    "naive": {"hidden": {1: (600, 600), 2: (800, 800), 3: (1000, 1000), 4: (1200, 1200)}},
    "geometric": {"L": {k: _L[k] for k in (2, 3, 4)},
                  "hidden": {2: (600, 600), 3: (700, 700), 4: (800, 800)}},
    "hnn": {"hidden": {1: (400, 400)}},
}

# Ours, not the paper's: the widths of the families it does not have, chosen so that each model
# has within 20% of SymODEN's parameters on every task (tests/test_families.py checks it).
# Dissipative SymODEN and DeLaN keep SymODEN's networks (DeLaN's L factors M, not M^-1), the
# former adding a damping network D; LNN has one Lagrangian network and SymODEN's g.
OUR_WIDTHS = {
    "dissipative": {**WIDTHS["symoden"], "D": {1: (100, 100), 2: (100, 100), 3: (150, 150),
                                               4: (150, 150)}},
    "delan": WIDTHS["symoden"],
    "lnn": {"L": {2: (300, 300), 3: (460, 460, 460), 4: (460, 460, 460)}, "g": _G},
}


def widths(family: str, paper_task: int) -> dict:
    """The hidden widths, by network, of ``family``'s model of ``paper_task`` (1-6) in the
    paper (or in `OUR_WIDTHS` for the families it lacks): what `symoden_bench.models.build`
    builds unless told otherwise."""
    row = {5: 3, 6: 4}.get(paper_task, paper_task)
    table = WIDTHS[family] if family in WIDTHS else OUR_WIDTHS[family]
    return {net: by_task[row] for net, by_task in table.items()}


# The optimiser's settings: the paper gives none; these are its public code's (docs/paper.md,
# "Training"), the defaults of `symoden_bench.runspec.TrainConfig`

def learning_rate(paper_task: int) -> float:
    """Adam's learning rate on ``paper_task``: 1e-3 on tasks 1 and 2, 1e-4 on the others."""
    return 1e-3 if paper_task in (1, 2) else 1e-4


def weight_decay(system: str) -> float:
    """Adam's weight decay on ``system``: 5e-5 on the acrobots, 1e-4 on the others."""
    return 5e-5 if system.startswith("acrobot") else 1e-4


# TABLE[paper task][family][split] = (mean, std); geometric has no task 1 entry
TABLE = {
    1: {"naive": {"train": (30.82, 43.45), "test": (40.99, 56.28), "prediction": (37.87, 117.02)},
        "unstructured": {"train": (0.89, 2.76), "test": (2.74, 9.94),
                         "prediction": (17.17, 71.48)},
        "symoden": {"train": (1.50, 4.17), "test": (2.34, 5.79), "prediction": (23.95, 66.61)}},
    2: {"naive": {"train": (2.31, 3.72), "test": (2.18, 3.59), "prediction": (317.21, 521.46)},
        "geometric": {"train": (0.59, 1.634), "test": (0.49, 1.762),
                      "prediction": (14.31, 29.54)},
        "unstructured": {"train": (1.76, 3.69), "test": (1.41, 2.82), "prediction": (3.69, 7.72)},
        "symoden": {"train": (0.067, 0.276), "test": (0.052, 0.241), "prediction": (0.20, 0.49)}},
    3: {"naive": {"train": (15.53, 22.52), "test": (25.42, 38.49),
                  "prediction": (332.44, 245.24)},
        "geometric": {"train": (0.45, 0.37), "test": (1.20, 2.67), "prediction": (52.26, 73.25)},
        "unstructured": {"train": (4.84, 4.42), "test": (6.90, 8.66),
                         "prediction": (225.22, 194.24)},
        "symoden": {"train": (1.78, 1.81), "test": (1.89, 1.81), "prediction": (11.41, 16.06)}},
    4: {"naive": {"train": (2.04, 2.90), "test": (5.62, 9.29), "prediction": (64.61, 145.20)},
        "geometric": {"train": (2.07, 3.72), "test": (5.12, 7.25), "prediction": (26.68, 34.90)},
        "unstructured": {"train": (1.32, 2.08), "test": (3.33, 6.00),
                         "prediction": (9.72, 16.58)},
        "symoden": {"train": (0.25, 0.39), "test": (0.28, 0.48), "prediction": (2.07, 5.26)}},
}

# Task 2 SymODEN against the time horizon tau = 1..5 (means)
TAU = {"tau": (1, 2, 3, 4, 5),
       "train": (0.744, 0.136, 0.068, 0.033, 0.017),
       "test": (0.579, 0.098, 0.052, 0.024, 0.012),
       "prediction": (3.138, 0.502, 0.199, 0.095, 0.048)}

# Training-set-size figure: SIZES[paper task][family] = (train errors, prediction errors) at
# N_TRAIN initial conditions (task 1's values at 256 and 1024 coincide in the source arrays)
N_TRAIN = (16, 32, 64, 128, 256, 512, 1024)
SIZES = {
    1: {"naive": ((39.4, 39.14, 30.815, 35.356, 33.986, 33.789, 33.986),
                  (95, 28.179, 37.875, 50.679, 32.059, 31.677, 33.979)),
        "unstructured": ((0.58254, 0.67568, 0.89116, 0.83255, 0.89219, 1.8251, 0.89219),
                         (23.061, 21.809, 17.169, 17.842, 17.088, 25.48, 24.057)),
        "symoden": ((0.77013, 0.53097, 1.5019, 0.75556, 0.64103, 0.661, 0.64103),
                    (8.3195, 5.8331, 23.948, 21.003, 14.783, 18.128, 22.164))},
    2: {"naive": ((2.2598, 1.9373, 2.3095, 3.3458, 1.9881, 6.8656, 7.8169),
                  (272.74, 208.94, 317.21, 270.45, 283.44, 447.79, 426.79)),
        "geometric": ((0.51217, 0.57085, 0.5864, 0.52623, 0.53352, 0.53107, 0.53793),
                      (8.8225, 17.562, 14.305, 26.778, 17.476, 16.549, 2.9406)),
        "unstructured": ((1.6384, 2.0384, 1.7607, 1.6299, 1.5606, 1.6090, 1.8241),
                         (7.2904, 5.1450, 3.69, 3.0387, 4.2426, 8.6148, 9.5405)),
        "symoden": ((0.061244, 0.064135, 0.067448, 0.072003, 0.074001, 0.076196, 0.075709),
                    (0.23183, 0.23148, 0.1992, 0.18396, 0.26408, 0.40319, 0.94716))},
    3: {"naive": ((10.601, 14.695, 15.533, 21.068, 22.12, 21.173, 21.401),
                  (272.1, 251.94, 332.44, 253.43, 258.70, 243.98, 250.62)),
        "geometric": ((0.36734, 0.43090, 0.44873, 0.56727, 0.6832, 0.832, 0.71988),
                      (138.7, 37.183, 52.262, 16.914, 21.990, 20.907, 20.674)),
        "unstructured": ((5.9175, 24.562, 4.8388, 29.713, 29.318, 30.168, 28.125),
                         (189.61, 636.39, 225.22, 795.17, 814.71, 854.19, 814.04)),
        "symoden": ((1.0047, 11.730, 1.7836, 2.1109, 2.1411, 1.9989, 1.9989),
                    (33.252, 77.723, 11.413, 12.085, 12.629, 11.732, 11.088))},
    4: {"naive": ((1.0345, 1.6478, 2.0402, 2.6397, 2.9444, 3.3754, 3.3966),
                  (78.73, 72.054, 64.612, 66.809, 63.058, 77.376, 73.787)),
        "geometric": ((1.1619, 2.3207, 2.0666, 8.2426, 7.9885, 6.7069, 7.6092),
                      (17.883, 37.273, 26.684, 149.64, 140.89, 116.44, 123.33)),
        "unstructured": ((0.91524, 2.6558, 1.319, 1.2319, 1.5914, 1.3029, 1.4492),
                         (13.197, 19.228, 9.7211, 16.437, 21.559, 14.602, 15.47)),
        "symoden": ((0.25096, 0.29942, 0.24631, 0.26576, 0.093754, 0.20858, 0.097612),
                    (1.5161, 2.8168, 2.0734, 2.7492, 1.2519, 2.3067, 1.5636))},
}


def table_entry(paper_task: int, family: str, split: str):
    """(mean, std) of the headline table, or None where the paper has no number."""
    return TABLE.get(paper_task, {}).get(family, {}).get(split)

# Appendix C, HNN ablation (task 1 unforced, 25 trajectories x 45 steps, prediction over 90):
# HNN_ABLATION[data][family] = (train error, prediction error)
HNN_ABLATION = {
    "annulus": {"unstructured": (56.59, 440.78), "hnn": (290.67, 564.16)},
    "rectangle": {"unstructured": (502.60, 4363.87), "hnn": (5457.80, 26209.17)},
}
HNN_TASKS = {"annulus": "pendulum-qp-annulus", "rectangle": "pendulum-qp-rectangle"}
