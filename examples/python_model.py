"""Build a hybrid model in Python with hybavg.hybrid_system and check Def. 1.

The flow wraps the phase around the circle with a reset psi -> psi - 2 pi on the guard psi = 2 pi
(pi_1 R = 0 on the guard, as Def. 1(v)(a) asks); the slow state x is pushed towards 1 at a rate
cos(psi)^2, which averages to 1/2.

Run: python examples/python_model.py
"""

import hybavg

system = hybavg.hybrid_system(
    name="wrapped-circle",
    states=["psi", "x"],
    params={"eps": 0.1},
    flow={"psi": "1", "x": "eps*(1 - x)*cos(psi)**2"},
    guards=[hybavg.Guard(name="wrap", expr="psi - 2*pi", direction="rising",
                         reset={"psi": "psi - 2*pi", "x": "x"})],
    averaging={"phase": "psi", "slow": ["x"], "eps": "eps", "fixed_point": {"psi": "2*pi", "x": "1"}},
)
report = hybavg.analyze(system)
for c in report.conditions:
    print(f"{c.id:<5} {c.status:<7} {c.detail}")
print("f_bar =", report.averaged_field.expr[0])          # (1 - x)/2
print("verdict:", report.verdict)
print(report.to_latex())                                  # the closed forms, for a paper
