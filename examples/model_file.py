"""Analyse a model written as a TOML file (reservoir.toml next to this script).

Run: python examples/model_file.py
"""

from pathlib import Path

import hybavg

system = hybavg.load_model(Path(__file__).with_name("reservoir.toml"))
report = hybavg.analyze(system)
print(report)                                   # the same text as `hybavg analyze examples/reservoir.toml`
# f_bar = u - x (the pulse 1 + cos(th) averages to 1), DR_bar = 1 - eps k, so Thm. 1 predicts
# DP_bar = (1 - eps k)(1 - 2 pi eps) at the model's eps.
eps, k = system.params["eps"], system.params["k"]
print("predicted multiplier:", report.predicted_eigenvalues[0].real,
      "closed form:", (1 - eps * k) * (1 - 2 * 3.141592653589793 * eps))
