"""A figure: the prediction error against eps on log-log axes with a slope-2 guide.

Run: python examples/figure.py [OUT.png]   (default: convergence.png in the current directory)
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import hybavg  # noqa: E402

out = sys.argv[1] if len(sys.argv) > 1 else "convergence.png"
cmp = hybavg.compare("hopper", [0.01, 0.02, 0.05, 0.1])
fig, ax = plt.subplots(figsize=(5, 4))
cmp.plot(ax=ax)
ax.set_xlabel(r"$\varepsilon$ (dimensionless)")
fig.tight_layout()
fig.savefig(out, dpi=150)
print("wrote", out)
