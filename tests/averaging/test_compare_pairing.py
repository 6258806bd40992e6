"""``compare``'s table pairs each true eigenvalue with the predicted one it is compared with (the optimal
matching the error uses), whatever order the eigenvalue solvers returned them in."""

from __future__ import annotations

import numpy as np

from hybavg.averaging import Comparison
from hybavg.formatting import paired_eigenvalues


def test_paired_order_is_the_matching() -> None:
    true = np.array([0.5, 0.9 - 0.1j, 0.9 + 0.1j])
    pred = np.array([0.9 + 0.11j, 0.52, 0.9 - 0.11j])
    t, p = paired_eigenvalues(true, pred)
    assert np.array_equal(t, [0.9 + 0.1j, 0.9 - 0.1j, 0.5])       # modulus, then imaginary part, descending
    assert np.array_equal(p, [0.9 + 0.11j, 0.9 - 0.11j, 0.52])
    assert abs(np.max(np.abs(t - p)) - 0.02) < 1e-15


def test_comparison_text_markdown_latex_html_show_the_pairs() -> None:
    true = (np.array([0.5, 0.9 - 0.1j, 0.9 + 0.1j]),)
    pred = (np.array([0.9 + 0.11j, 0.52, 0.9 - 0.11j]),)
    cmp = Comparison(model="m", eps=np.array([0.1]), true_eigenvalues=true, predicted_eigenvalues=pred,
                     error=np.array([0.02]), slope=None, true_fixed_points=(np.zeros(3),), method="test")
    want_t = "0.9+0.1j, 0.9-0.1j, 0.5"
    want_p = "0.9+0.11j, 0.9-0.11j, 0.52"
    row = str(cmp).splitlines()[2]
    assert row.index(want_t) < row.index(want_p)
    assert f"| {want_t} | {want_p} |" in cmp._repr_markdown_()
    assert f"& {want_t} & {want_p} &" in cmp.to_latex()
    assert f"<td>{want_t}</td><td>{want_p}</td>" in cmp._repr_html_()
