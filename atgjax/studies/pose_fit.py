"""Fit the likelihood's β (GGD shape), C_q (pose scale) and, for the kernel variant, the pose weight w_q
with optax on held-out TRAINING views.

Beyond the paper (which fixes β = C_q = 0.1, ICRA'17 §III-B): each training frame of one training elevation
is a query against the memory frames of the OTHER training elevation (30° <-> 60°, so the query never sees
itself and the elevation gap mimics the test's); its correct aspect is the same object's nearest-angle frame
there. We maximize the mean log posterior of the correct aspect,

    L(θ) = mean_q  log softmax_a( log p(z_q | x_a; β, C_q) )[a*_q],   a over the allowed memory,

with θ = log of the positive parameters, Adam, and random minibatches of queries. Test frames are never used.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def _take(tree, idx):
    return jax.tree_util.tree_map(lambda x: x[idx], tree)


def fit_positive_params(score_fn, init: dict, queries, memory, targets, allowed, *, ranges: dict | None = None,
                        steps: int = 50, learning_rate: float = 0.05, batch: int = 8, seed: int = 0):
    """Adam on the logs of positive parameters, maximizing the log posterior of the correct training aspect.

    Args:
      score_fn: (params {name: () array}, one observation `Aspect`, memory) -> (A,) log-likelihood or score.
      init: {name: starting value > 0} (the paper's constants).
      queries: stacked `Aspect` (Q, K, ...): the held-out training views.
      memory: the training aspects as `score_fn` takes them (an `AspectBank`, or any pytree), A of them.
      targets: (Q,) int index of each query's correct slot.
      allowed: (Q, A) bool slots each query may match (the other elevation; same object if so configured);
        targets must be allowed.
      ranges: {name: (lo, hi)} clip ranges applied after every step (default (1e-3, 1e3)).
      steps, learning_rate, batch: optimizer settings (batch queries per step, drawn with `seed`).

    Returns:
      ({name: fitted float}, history {"loss": [...], name: [...]}).

    Raises:
      ValueError: shapes disagree, a target is not allowed, or an init value is not positive.
    """
    import optax

    targets = np.asarray(targets, np.int64)
    allowed = np.asarray(allowed, bool)
    q = targets.shape[0]
    if allowed.ndim != 2 or allowed.shape[0] != q:
        raise ValueError(f"allowed: expected shape ({q}, A), got {allowed.shape}")
    if q == 0 or np.any(targets < 0) or not np.all(allowed[np.arange(q), targets]):
        raise ValueError("targets: need at least one query, and every target a valid, allowed memory index")
    names = list(init)
    if any(float(init[n]) <= 0 for n in names):
        raise ValueError(f"init: expected positive values, got {init!r}")
    ranges = {n: (ranges or {}).get(n, (1e-3, 1e3)) for n in names}

    def loss_fn(theta, memory, obs, tgt, allow):
        params = {n: jnp.exp(theta[i]) for i, n in enumerate(names)}

        def one(item):
            o, t, a = item
            ll = jnp.where(a, score_fn(params, o, memory), -jnp.inf)
            return jax.nn.log_softmax(ll)[t]

        return -jnp.mean(jax.lax.map(one, (obs, tgt, allow)))

    opt = optax.adam(learning_rate)
    theta = jnp.log(jnp.asarray([float(init[n]) for n in names], jnp.float32))
    state = opt.init(theta)
    lo = jnp.log(jnp.asarray([ranges[n][0] for n in names], jnp.float32))
    hi = jnp.log(jnp.asarray([ranges[n][1] for n in names], jnp.float32))
    grad_fn = jax.jit(jax.value_and_grad(loss_fn))
    key = jax.random.key(seed)
    history = {"loss": [], **{n: [] for n in names}}
    b = min(int(batch), q)
    for _ in range(int(steps)):
        key, sub = jax.random.split(key)
        idx = np.asarray(jax.random.choice(sub, q, (b,), replace=False))
        loss, grad = grad_fn(theta, memory, _take(queries, idx), jnp.asarray(targets[idx]), jnp.asarray(allowed[idx]))
        grad = jnp.where(jnp.isfinite(grad), grad, 0.0)
        updates, state = opt.update(grad, state, theta)
        theta = jnp.clip(optax.apply_updates(theta, updates), lo, hi)
        history["loss"].append(float(loss))
        for i, n in enumerate(names):
            history[n].append(float(jnp.exp(theta[i])))
    return {n: float(jnp.exp(theta[i])) for i, n in enumerate(names)}, history


def heldout_training_split(train_video, train_object, train_angle_deg, same_object_only: bool):
    """Queries, targets and allowed memory for the fit: every training frame vs the other elevation.

    Args:
      train_video: (A,) video of each training frame (two distinct values, 1 and 4).
      train_object: (A,) object id; train_angle_deg: (A,) degrees.
      same_object_only: restrict the memory to the query's own object (protocol `memory: same_object`).

    Returns:
      (query_index (Q,), target (Q,) memory index, allowed (Q, A) bool); queries without a target are dropped.
    """
    from atgjax.studies.pose_protocol import angular_error_deg

    v = np.asarray(train_video)
    o = np.asarray(train_object)
    a = np.asarray(train_angle_deg, np.float64)
    allowed = v[:, None] != v[None, :]
    if same_object_only:
        allowed &= o[:, None] == o[None, :]
    err = np.where(allowed & (o[:, None] == o[None, :]), angular_error_deg(a[:, None], a[None, :]), np.inf)
    target = np.argmin(err, axis=1)
    ok = np.isfinite(err[np.arange(len(a)), target])
    qidx = np.nonzero(ok)[0]
    return qidx, target[qidx], allowed[qidx]
