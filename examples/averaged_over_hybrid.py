"""The averaged system laid over a hybrid trajectory: the hopper's energy coordinate a.

The hybrid hopper (built-in `hopper`, flight folded into the reset) runs in its own flow time; the
averaged ODE a' = eps f_bar(a) runs in phase time s. With the nominal phase rate omega, s = omega t
is the comparison used here ("stance time": flight is not on this axis). Once per cycle the hybrid
state is also compared with the averaged return map P_bar = R_bar o Q_bar.

Run: python examples/averaged_over_hybrid.py [OUT.png]   (default: averaged.png)
"""

import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hybavg  # noqa: E402

out = sys.argv[1] if len(sys.argv) > 1 else "averaged.png"
eps, a0, cycles = 0.5, 0.06, 12
avg = hybavg.averaged_system("hopper", eps=eps)
hybrid = hybavg.simulate(avg.system, {"psi": 0.0, "a": a0}, t_max=10.0, max_events=cycles, samples_per_step=16)
ode = avg.simulate({"a": a0}, cycles=cycles)
pbar = avg.simulate({"a": a0}, cycles=cycles, resets=True)

fig, ax = plt.subplots(figsize=(7, 4))
ax.plot(hybrid.t, 1e3 * hybrid.state("a"), label="hybrid a (stance samples)")
ax.plot(ode.stance_time, 1e3 * ode.state("a"), label="averaged ODE a' = eps f_bar(a)")
touch = np.array([0.0] + [e.t for e in hybrid.events])
ax.plot(touch, 1e3 * pbar.cycle_x2[:, 0], "o", ls="none", fillstyle="none", label="P_bar iterates")
ax.axhline(1e3 * avg.x2_star[0], color="gray", ls="--", label="a* = k/beta")
ax.set(xlabel="stance (flow) time t = s/omega (s), flight not included", ylabel="a (mm)",
       title=f"hopper at eps = {eps:g}")
ax.legend()
fig.tight_layout()
fig.savefig(out, dpi=150)
a_touch = np.array([a0] + [e.x_plus[1] for e in hybrid.events])
print("max |hybrid - P_bar| once per cycle:", float(np.max(np.abs(a_touch - pbar.cycle_x2[:, 0]))), "m")
print("wrote", out)
