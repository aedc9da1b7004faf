"""Studies: the reusable experiment harness (grids, sweeps, metrics, results I/O, plots, reports) and the
experiments the CLI runs (`atgjax run CONFIG.yaml`): socket placement, pose estimation, and the small
weights → activations → picture demo (`atgjax.studies.demo`).

Submodules are imported on demand (`from atgjax.studies import demo`); this file re-exports nothing so that
importing one study never pulls in another's dependencies.
"""
