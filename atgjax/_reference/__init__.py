"""Reference implementations kept for tests and benchmarks, beside the production code they are alternatives to.

Nothing in the library imports this package (tests/test_layering.py checks it); it may import any library
package. `likelihood_variants`: the bank likelihood's other matchings and pose-pair sums (ICRA'17 eqs. 1-8),
as `atgjax.aspects.likelihood.BankForm`s that run through `atgjax.aspects.log_likelihood(..., impl=form)`.
`localisation`: the hierarchical features with another localization (per-unit crops, whole grids, other
transposes, a bfloat16 backward, "cell" / "peak" pixels) over the production trace. `planner_variants`: the fused
planner's other sweep forms (rolled loop, scatter-min sweeps, 2- / 3-link relaxations) through
`atgjax.graph.planner.plan_from_maps(..., distances=)`.
"""
