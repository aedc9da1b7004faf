"""The library notebook (experiments/library_in_jit.ipynb): every code cell run in this process, in one namespace (no
kernel start), with checks on what the cells computed. The socket notebooks run in tests/test_socket_placement.py,
beside the toy run whose compiled programs they reuse."""

from __future__ import annotations

from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]

def run_cells(name: str) -> dict:
    import nbformat

    nb = nbformat.read(REPO / "experiments" / name, as_version=4)
    nbformat.validate(nb)
    ns: dict = {}
    for i, cell in enumerate(c for c in nb.cells if c.cell_type == "code"):
        exec(compile(cell.source, f"{name} cell {i}", "exec"), ns)
    return ns


def test_library_in_jit_notebook():
    """The user's jitted likelihood equals the library's, and plan_step inside lax.scan equals plan_step eagerly
    (the notebook asserts both; here the plan is checked against the chain it walks)."""
    ns = run_cells("library_in_jit.ipynb")
    edges, maps = np.asarray(ns["edges"]), np.asarray(ns["maps"])
    np.testing.assert_array_equal(edges, ns["eager_edges"])
    np.testing.assert_array_equal(maps, ns["eager_maps"])
    g = ns["g"]
    # Cluster 1 sees node t + 1 (capped at 2) at step t: the plan leaves from the MAP node nearest the goal, along
    # the chain 0 -> 1 -> 2 -> goal, so the chosen edge is the one out of node min(t + 1, 2).
    assert [g.edges[e].src for e in edges] == [1, 2, 2]
    assert all(g.edges[e].dst == g.edges[e].src + 1 for e in edges)
    assert np.asarray(ns["loglik_seq"]).shape == (3, 2, ns["BANK_SLOTS"])
