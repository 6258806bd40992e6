"""Thm. 1's predicted multiplier against the true return map's, over eps, for the hopper of Sec. IV.

Run: python examples/prediction_vs_truth.py
"""

import math

import hybavg

cmp = hybavg.compare("hopper", [0.01, 0.02, 0.05, 0.1])
print(cmp)                                   # the table `hybavg compare hopper` prints
print("fitted slope:", round(cmp.slope, 3), "(Thm. 1: 2)")

# The true multiplier has a closed form (from the corrected stance equations, docs/paper-notes.md 1):
p = hybavg.load_model("hopper").params
for eps, lam in zip(cmp.eps, cmp.true_eigenvalues, strict=True):
    closed = (1 - eps * p["g"] * p["beta"] ** 2 / (p["k"] * p["omega"] ** 3)) * math.exp(
        -math.pi * eps * p["beta"] / (2 * p["omega"]))
    print(f"eps = {eps:g}: true {lam[0].real:.12f}, closed form {closed:.12f}")
