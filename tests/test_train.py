"""atgjax.train: exact correspondences, the loss falls on a tiny CPU run, resume == uninterrupted, checkpoints
refuse other configs, the weights file carries its provenance, and the named weights resolve."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax.train import data as D
from atgjax.train import loop
from atgjax.train.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from atgjax.train.losses import LossConfig, pair_batch_loss
from atgjax.vision import weights as W
from atgjax.vision.alexnet import init_params

TINY = {"experiment": "train_view_consistent", "steps": 4, "batch_pairs": 1,
        "optimizer": {"learning_rate": 1e-3, "warmup_steps": 1},
        "data": {"image_size": 67, "part_types": ["box", "capsule", "ellipsoid"], "camera_distance_m": 0.35},
        "run": {"log_every": 2, "checkpoint_every": 2, "plot": False, "progress": False}}


def test_zero_motion_maps_every_object_cell_onto_itself():
    cfg = D.PairConfig(image_size=99, part_types=(6, 3), max_view_deg=0.0, max_inplane_deg=0.0, max_shift_m=0.0)
    sampler = D.PairSampler(cfg)
    batch = sampler.sample(jax.random.PRNGKey(3), 2)
    np.testing.assert_array_equal(np.asarray(batch.rgb_a), np.asarray(batch.rgb_b))
    cells = np.asarray(sampler.cells)
    on = np.asarray(batch.point_a)[:, np.floor(cells[:, 1]).astype(int), np.floor(cells[:, 0]).astype(int)]
    valid = np.asarray(batch.corr_valid)
    assert valid.sum() > 0
    np.testing.assert_array_equal(valid, on)  # every object cell of A is seen in B (same view)
    expect = np.floor(cells) + 0.5  # the pixel centre the depth was cast through
    np.testing.assert_allclose(np.asarray(batch.uv_b)[valid], np.broadcast_to(expect, valid.shape + (2,))[valid],
                               atol=2e-3)
    np.testing.assert_allclose(np.asarray(batch.motion), np.broadcast_to(np.eye(4), (2, 4, 4)), atol=1e-6)


def test_moved_correspondences_land_on_the_same_object_point():
    """A moved pair (view, in-plane turn, shift): each valid correspondence's B pixel shows the same geom as A's.
    The sampler and batch size of test_loss_falls_when_fitting_one_batch: one compiled sampler serves both."""
    sampler = D.PairSampler(D.PairConfig(image_size=99, part_types=(6, 3, 4)))
    batch = sampler.sample(jax.random.PRNGKey(5), 2)
    assert np.asarray(batch.corr_valid).sum() >= 3
    assert not np.allclose(np.asarray(batch.motion), np.eye(4))
    uv = np.asarray(batch.uv_b)
    assert np.all(np.asarray(batch.point_b)[np.nonzero(batch.corr_valid)[0], np.floor(uv[..., 1]).astype(int)[
        np.asarray(batch.corr_valid)], np.floor(uv[..., 0]).astype(int)[np.asarray(batch.corr_valid)]])


@pytest.mark.slow
def test_loss_falls_when_fitting_one_batch():
    sampler = D.PairSampler(D.PairConfig(image_size=99, part_types=(6, 3, 4)))
    batch = sampler.sample(jax.random.PRNGKey(0), 2)
    cfg = loop.resolve_config({**TINY, "steps": 20})
    opt = loop.make_optimizer(cfg)
    params = init_params(jax.random.PRNGKey(0), "caffenet", include_fc=False)
    state = opt.init(params)
    loss_cfg = LossConfig()

    @jax.jit
    def step(params, state):
        (loss, _), grads = jax.value_and_grad(pair_batch_loss, has_aux=True)(params, batch, loss_cfg)
        updates, state = opt.update(grads, state, params)
        return jax.tree_util.tree_map(jnp.add, params, updates), state, loss

    losses = []
    for _ in range(8):
        params, state, loss = step(params, state)
        losses.append(float(loss))
    assert np.all(np.isfinite(losses))
    assert losses[-1] < 0.9 * losses[0], losses


@pytest.mark.slow
def test_resume_gives_the_same_parameters(tmp_path):
    straight = loop.train(TINY, tmp_path / "straight", quiet=True)
    cut = loop.train({**TINY, "run": {**TINY["run"], "stop_at_step": 2}}, tmp_path / "cut", quiet=True)
    assert cut["step"] == 2 and not cut["done"] and cut["weights"] is None
    resumed = loop.train(TINY, tmp_path / "cut", quiet=True)
    assert resumed["done"] and resumed["step"] == 4
    for layer in straight["params"]:
        for name in ("w", "b"):
            np.testing.assert_array_equal(np.asarray(straight["params"][layer][name]),
                                          np.asarray(resumed["params"][layer][name]))
    log = json.loads((tmp_path / "cut" / "train_log.json").read_text())
    assert [s["end_step"] for s in log["segments"]] == [2, 4]
    assert [r["step"] for r in log["records"]] == [2, 4]
    # the weights file: trained, checksum verified on load, provenance recorded
    params, meta = W.load_params(resumed["weights"])
    assert meta["trained"] is True and meta["sha256"] == W.params_sha256(params)
    prov = meta["provenance"]
    assert prov["steps"] == 4 and prov["devices"] == ["cpu"] and "InfoNCE" in prov["method"]
    assert prov["data"]["data_key"] == "PRNGKey(1)" and prov["config_fingerprint"] == log["fingerprint"]
    # another config refuses this folder's checkpoint
    with pytest.raises(ValueError, match="another config"):
        loop.train({**TINY, "seed": 1}, tmp_path / "cut", quiet=True)


def test_checkpoint_round_trip_and_mismatch(tmp_path):
    state = {"a": jnp.arange(6.0).reshape(2, 3), "b": {"c": jnp.ones((4,), jnp.int32)}}
    path = save_checkpoint(tmp_path / "ck.npz", state, {"step": 7}, max_part_bytes=16)  # one leaf per part
    assert len(list(tmp_path.glob("ck.s7.p*.npz"))) == 2
    back, meta = load_checkpoint(path, state)
    assert meta["step"] == 7
    np.testing.assert_array_equal(np.asarray(back["a"]), np.asarray(state["a"]))
    save_checkpoint(tmp_path / "ck.npz", state, {"step": 8})
    assert [p.name for p in tmp_path.glob("ck.s*.p*.npz")] == ["ck.s8.p0.npz"]  # stale parts removed
    with pytest.raises(CheckpointError, match="expects"):
        load_checkpoint(path, {"a": jnp.zeros((3, 2)), "b": {"c": jnp.ones((4,), jnp.int32)}})
    with pytest.raises(CheckpointError, match="does not fit"):
        load_checkpoint(path, {"a": state["a"]})


def test_bad_config_names_the_key():
    with pytest.raises(ValueError, match="data: unknown keys"):
        loop.resolve_config({**TINY, "data": {"image_px": 3}})
    with pytest.raises(ValueError, match="checkpoint_every"):
        loop.resolve_config({**TINY, "run": {"log_every": 3, "checkpoint_every": 4}})


def test_named_weights_resolve():
    assert W.DEFAULT_WEIGHTS == "untrained"
    params, ident = W.resolve_weights("untrained", "caffenet", include_fc=False)
    seeded = init_params(jax.random.PRNGKey(W.DEFAULT_SEED), "caffenet", include_fc=False)
    assert ident["trained"] is False and ident["name"] == "untrained"
    assert ident["sha256"] == W.params_sha256(seeded)
    _, default = W.resolve_weights(None, "caffenet", include_fc=False)
    assert default["sha256"] == ident["sha256"] and default["origin"] == "default"
    bundled = W.weights_file("view-consistent")
    assert bundled.is_file(), "the bundled view-consistent weights are missing from the package"
    params_vc, ident_vc = W.resolve_weights("view-consistent", "caffenet")
    assert ident_vc["trained"] is True and ident_vc["name"] == "view-consistent"
    assert ident_vc["sha256"] == W.params_sha256(params_vc) != ident["sha256"]
    _, meta = W.load_params(bundled)  # checks the tensors' checksum against the metadata
    assert meta["sha256"] == ident_vc["sha256"]
    assert {"method", "steps", "commit", "devices", "date", "data"} <= set(meta["provenance"])
    with pytest.raises(ValueError, match="one of the names"):
        W.weights_file("imagenet")
    with pytest.raises(ValueError, match="torchvision"):
        W.resolve_weights("view-consistent", "torchvision")
