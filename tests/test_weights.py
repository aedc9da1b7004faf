"""Weights: torchvision golden test against PyTorch's activations, own format, resolution order, bad files."""

import json
import pickle

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from atgjax import vision
from atgjax.vision import weights as W

# PyTorch (oneDNN) and XLA both accumulate in float32 but in different orders: a few 1e-7 relative per layer.
RTOL_GOLDEN = 1e-5

FIXTURE = "alexnet_torchvision_fixture.npz"


@pytest.fixture(scope="module")
def fixture(data_dir):
    """The fixture's conv state_dict (exact float32, torchvision keys/layouts), images and PyTorch activations."""
    with np.load(data_dir / FIXTURE, allow_pickle=False) as f:
        data = {k: f[k] for k in f.files}
    state_dict = {}
    for i in (0, 3, 6, 8, 10):
        codes = data[f"features.{i}.weight_codes"].astype(np.float32)
        state_dict[f"features.{i}.weight"] = codes * np.float32(2.0 ** -int(data[f"features.{i}.weight_exponent"]))
        state_dict[f"features.{i}.bias"] = data[f"features.{i}.bias"]
    # Same digest the generator computed from the tensors PyTorch ran with: the reconstruction is exact.
    import hashlib

    h = hashlib.sha256()
    for key in sorted(state_dict):
        h.update(f"{key}|{state_dict[key].shape}|".encode())
        h.update(np.ascontiguousarray(state_dict[key]).tobytes())
    assert h.hexdigest() == data["state_dict_sha256"].tobytes().decode()
    return state_dict, data


def _save_safetensors(path, tensors, metadata=None):
    from safetensors.numpy import save_file

    save_file({k: np.ascontiguousarray(v) for k, v in tensors.items()}, str(path), metadata=metadata)


def _rel_err(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.max(np.abs(a - b)) / max(np.max(np.abs(b)), 1e-30))


def test_torchvision_golden_vs_pytorch(fixture, tmp_path):
    state_dict, data = fixture
    _save_safetensors(tmp_path / "alexnet.safetensors", state_dict)
    params = vision.load_torchvision_alexnet(tmp_path / "alexnet.safetensors")
    images = vision.preprocess(data["images_uint8"].astype(np.float32) / 255.0, "torchvision")
    ours = vision.conv_activations(params, images, "torchvision")
    for name in vision.CONV_LAYERS:
        assert ours[name].shape == data[name].shape, name
        assert np.max(data[name]) > 0, name  # a live layer, so the comparison means something
        assert _rel_err(ours[name], data[name]) <= RTOL_GOLDEN, (name, _rel_err(ours[name], data[name]))


def test_torchvision_formats_agree(fixture, tmp_path):
    state_dict, _ = fixture
    np.savez(tmp_path / "sd.npz", **state_dict)
    _save_safetensors(tmp_path / "sd.safetensors", state_dict)
    digests = {vision.params_sha256(vision.load_torchvision_alexnet(tmp_path / f)) for f in ("sd.npz", "sd.safetensors")}
    import torch  # a test dependency (make setup-dev): missing, this fails instead of skipping
    torch.save({k: torch.from_numpy(v) for k, v in state_dict.items()}, tmp_path / "sd.pth")
    digests.add(vision.params_sha256(vision.load_torchvision_alexnet(tmp_path / "sd.pth")))
    assert len(digests) == 1
    params = vision.load_torchvision_alexnet(tmp_path / "sd.npz")
    # OIHW -> HWIO: w_ours[ky, kx, i, o] == w_torch[o, i, ky, kx]
    assert params["conv2"]["w"].shape == (5, 5, 64, 192)
    assert float(params["conv2"]["w"][1, 2, 3, 4]) == float(state_dict["features.3.weight"][4, 3, 1, 2])


@pytest.mark.parametrize("suffix", [".npz", ".safetensors"])
def test_own_format_round_trip(tmp_path, suffix):
    params = vision.init_params(jax.random.PRNGKey(7), "caffenet", include_fc=False)
    path = vision.save_params(tmp_path / f"w{suffix}", params, "caffenet", trained=False, note="test")
    loaded, meta = vision.load_params(path)
    assert meta["arch"] == "caffenet" and meta["trained"] is False and meta["version"] == W.FORMAT_VERSION
    assert vision.params_sha256(loaded) == vision.params_sha256(params) == meta["sha256"]
    resolved, identity = vision.resolve_weights(path, arch="caffenet")
    assert identity["sha256"] == meta["sha256"] and identity["trained"] is False
    assert identity["source"] == str(path)


def test_resolution_order(tmp_path, monkeypatch):
    monkeypatch.delenv(W.ENV_VAR, raising=False)
    default, ident_default = vision.resolve_weights(arch="torchvision", include_fc=False)
    assert ident_default["trained"] is False and "UNTRAINED" in ident_default["source"]
    assert set(default) == set(vision.CONV_LAYERS)
    # Deterministic: the same seed gives the same parameters.
    again = vision.init_params(jax.random.PRNGKey(W.DEFAULT_SEED), "torchvision", include_fc=False)
    assert vision.params_sha256(again) == ident_default["sha256"]

    env_file = vision.save_params(tmp_path / "env.npz", vision.init_params(jax.random.PRNGKey(1), "torchvision",
                                                                          include_fc=False), "torchvision", trained=True)
    arg_file = vision.save_params(tmp_path / "arg.npz", vision.init_params(jax.random.PRNGKey(2), "torchvision",
                                                                          include_fc=False), "torchvision", trained=True)
    monkeypatch.setenv(W.ENV_VAR, str(env_file))
    _, ident_env = vision.resolve_weights(arch="torchvision")
    assert ident_env["source"] == str(env_file) and ident_env["origin"] == W.ENV_VAR and ident_env["trained"]
    _, ident_arg = vision.resolve_weights(arg_file, arch="torchvision")
    assert ident_arg["source"] == str(arg_file) and ident_arg["origin"] == "argument"
    assert len({ident_default["sha256"], ident_env["sha256"], ident_arg["sha256"]}) == 3
    # A file of the other architecture is refused, naming the file.
    with pytest.raises(ValueError, match="env.npz.*'torchvision' weights but arch 'caffenet'"):
        vision.resolve_weights(arch="caffenet")
    monkeypatch.setenv(W.ENV_VAR, str(tmp_path / "missing.npz"))
    with pytest.raises(FileNotFoundError, match="ATGJAX_WEIGHTS.*missing.npz"):
        vision.resolve_weights(arch="torchvision")


# ---------------------------------------------------------------------------------------------------- bad files


@pytest.fixture(scope="module")
def good_caffe():
    params = vision.init_params(jax.random.PRNGKey(3), "caffenet", include_fc=False)
    out = {}
    for name, p in params.items():
        out[f"{name}.weight"] = np.asarray(p["w"]).transpose(3, 2, 0, 1)
        out[f"{name}.bias"] = np.asarray(p["b"])
    return out


def test_wrong_keys(tmp_path, good_caffe):
    extra = dict(good_caffe, **{"conv6.weight": np.zeros((1,), np.float32)})
    np.savez(tmp_path / "extra.npz", **extra)
    with pytest.raises(ValueError, match=r"extra.npz: unexpected keys \['conv6.weight'\]"):
        vision.load_caffenet(tmp_path / "extra.npz")
    missing = {k: v for k, v in good_caffe.items() if not k.startswith("conv4")}
    np.savez(tmp_path / "missing.npz", **missing)
    with pytest.raises(ValueError, match=r"missing.npz: missing conv layers \['conv4'\]"):
        vision.load_caffenet(tmp_path / "missing.npz")
    half = {k: v for k, v in good_caffe.items() if k != "conv5.bias"}
    np.savez(tmp_path / "half.npz", **half)
    with pytest.raises(ValueError, match="half.npz: conv5 has only one"):
        vision.load_caffenet(tmp_path / "half.npz")
    partial_fc = dict(good_caffe, **{"fc6.weight": np.zeros((4096, 9216), np.float32)[:1, :1],
                                     "fc6.bias": np.zeros((1,), np.float32)})
    np.savez(tmp_path / "fc.npz", **partial_fc)
    with pytest.raises(ValueError, match="fc.npz: partial fully-connected"):
        vision.load_caffenet(tmp_path / "fc.npz")
    np.savez(tmp_path / "caffe_as_tv.npz", **good_caffe)
    with pytest.raises(ValueError, match="caffe_as_tv.npz: unexpected keys"):
        vision.load_torchvision_alexnet(tmp_path / "caffe_as_tv.npz")


def test_wrong_shapes_and_dtypes(tmp_path, good_caffe):
    ungrouped = dict(good_caffe, **{"conv2.weight": np.zeros((256, 96, 5, 5), np.float32)})  # groups ignored
    np.savez(tmp_path / "shape.npz", **ungrouped)
    with pytest.raises(ValueError, match=r"shape.npz: conv2/w has shape \(5, 5, 96, 256\), expected \(5, 5, 48, 256\)"):
        vision.load_caffenet(tmp_path / "shape.npz")
    ints = dict(good_caffe, **{"conv1.bias": np.zeros((96,), np.int32)})
    np.savez(tmp_path / "ints.npz", **ints)
    with pytest.raises(ValueError, match="ints.npz: tensor 'conv1.bias' has dtype int32"):
        vision.load_caffenet(tmp_path / "ints.npz")
    nan = dict(good_caffe, **{"conv1.bias": np.full((96,), np.nan, np.float32)})
    np.savez(tmp_path / "nan.npz", **nan)
    with pytest.raises(ValueError, match="nan.npz: tensor 'conv1.bias' has NaN"):
        vision.load_caffenet(tmp_path / "nan.npz")


def test_truncated_and_corrupt_files(tmp_path, good_caffe):
    np.savez(tmp_path / "good.npz", **good_caffe)
    raw = (tmp_path / "good.npz").read_bytes()
    (tmp_path / "trunc.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="trunc.npz: cannot read as .npz"):
        vision.load_caffenet(tmp_path / "trunc.npz")
    (tmp_path / "junk.npz").write_bytes(b"this is not a zip file at all")
    with pytest.raises(ValueError, match="junk.npz: cannot read"):
        vision.load_caffenet(tmp_path / "junk.npz")
    _save_safetensors(tmp_path / "good.safetensors", good_caffe)
    raw = (tmp_path / "good.safetensors").read_bytes()
    (tmp_path / "trunc.safetensors").write_bytes(raw[: len(raw) - 1000])
    with pytest.raises(ValueError, match="trunc.safetensors: cannot read as .safetensors"):
        vision.load_caffenet(tmp_path / "trunc.safetensors")
    (tmp_path / "w.h5").write_bytes(b"x")
    with pytest.raises(ValueError, match="w.h5: unknown weights file type"):
        vision.resolve_weights(tmp_path / "w.h5", arch="caffenet")
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        vision.load_caffenet(tmp_path / "nope.npz")
    # An object-array .npz (would need pickle) is refused, not unpickled.
    np.savez(tmp_path / "obj.npz", **dict(good_caffe, **{"conv1.bias": np.array([object()], dtype=object)}))
    with pytest.raises(ValueError, match="obj.npz: cannot read"):
        vision.load_caffenet(tmp_path / "obj.npz")


@pytest.mark.parametrize("suffix", [".npz", ".safetensors"])
def test_checksum_mismatch_and_version(tmp_path, suffix):
    params = vision.init_params(jax.random.PRNGKey(4), "caffenet", include_fc=False)
    path = vision.save_params(tmp_path / f"own{suffix}", params, "caffenet", trained=False)
    if suffix == ".npz":
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
        meta = json.loads(arrays["__meta__"].tobytes())
        arrays["conv3/b"] = arrays["conv3/b"] + np.float32(1e-3)  # tampered tensor, old checksum
        np.savez(tmp_path / f"bad{suffix}", **arrays)
        meta["version"] = 99
        arrays["conv3/b"] = np.asarray(params["conv3"]["b"])
        arrays["__meta__"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
        np.savez(tmp_path / f"future{suffix}", **arrays)
    else:
        from safetensors import safe_open

        with safe_open(str(path), framework="np") as f:
            meta, arrays = f.metadata(), {k: f.get_tensor(k) for k in f.keys()}
        arrays["conv3/b"] = arrays["conv3/b"] + np.float32(1e-3)
        _save_safetensors(tmp_path / f"bad{suffix}", arrays, meta)
        arrays["conv3/b"] = np.asarray(params["conv3"]["b"])
        _save_safetensors(tmp_path / f"future{suffix}", arrays, dict(meta, version="99"))
    with pytest.raises(ValueError, match=f"bad{suffix}: checksum mismatch"):
        vision.load_params(tmp_path / f"bad{suffix}")
    with pytest.raises(ValueError, match=f"bad{suffix}: checksum mismatch"):
        vision.resolve_weights(tmp_path / f"bad{suffix}", arch="caffenet")
    with pytest.raises(ValueError, match=f"future{suffix}: unsupported format version"):
        vision.load_params(tmp_path / f"future{suffix}")


class _NotWeights:
    def __init__(self):
        self.payload = [1, 2, 3]


def test_pth_that_is_not_a_state_dict(tmp_path, fixture):
    import torch  # a test dependency (make setup-dev): missing, this fails instead of skipping
    torch.save(_NotWeights(), tmp_path / "object.pth")  # arbitrary class: weights_only refuses to unpickle it
    with pytest.raises(ValueError, match="object.pth: cannot read as a PyTorch state_dict"):
        vision.load_torchvision_alexnet(tmp_path / "object.pth")
    torch.save([torch.zeros(3)], tmp_path / "list.pth")
    with pytest.raises(ValueError, match="list.pth: expected a state_dict"):
        vision.load_torchvision_alexnet(tmp_path / "list.pth")
    torch.save({"features.0.weight": torch.zeros(3), "epoch": 3}, tmp_path / "mixed.pth")
    with pytest.raises(ValueError, match="mixed.pth: not a state_dict: entry 'epoch'"):
        vision.load_torchvision_alexnet(tmp_path / "mixed.pth")
    (tmp_path / "pickle.pth").write_bytes(pickle.dumps({"features.0.weight": [0.0]}))  # legacy, not a zip
    with pytest.raises(ValueError, match="pickle.pth"):
        vision.load_torchvision_alexnet(tmp_path / "pickle.pth")
    state_dict, _ = fixture
    torch.save({k: torch.from_numpy(v) for k, v in state_dict.items()}, tmp_path / "good.pth")
    raw = (tmp_path / "good.pth").read_bytes()
    (tmp_path / "trunc.pth").write_bytes(raw[: len(raw) // 3])
    with pytest.raises(ValueError, match="trunc.pth: cannot read as a PyTorch state_dict"):
        vision.load_torchvision_alexnet(tmp_path / "trunc.pth")


def test_identity_of_loaded_torchvision_file(fixture, tmp_path):
    state_dict, _ = fixture
    _save_safetensors(tmp_path / "tv.safetensors", state_dict)
    params, identity = vision.resolve_weights(tmp_path / "tv.safetensors", arch="torchvision")
    assert identity["trained"] is True and identity["format"] == "torchvision-state-dict"
    assert identity["sha256"] == vision.params_sha256(params)
    assert jnp.asarray(params["conv1"]["w"]).shape == (11, 11, 3, 64)


# ------------------------------------------------------------------------------------------- .caffemodel import


def _varint(n):
    out = bytearray()
    while True:
        byte, n = n & 0x7F, n >> 7
        out.append(byte | (0x80 if n else 0))
        if not n:
            return bytes(out)


def _field(number, wire, payload):
    if wire == 0:
        return _varint(number << 3) + _varint(payload)
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


def _blob_proto(arr, legacy):
    """BlobProto: packed floats (field 5) and a BlobShape (7) or the legacy num/channels/height/width (1-4)."""
    data = _field(5, 2, np.ascontiguousarray(arr, "<f4").tobytes())
    if legacy:
        dims = (1,) * (4 - arr.ndim) + arr.shape
        return b"".join(_field(i + 1, 0, d) for i, d in enumerate(dims)) + data
    return _field(7, 2, _field(1, 2, b"".join(_varint(d) for d in arr.shape))) + data


@pytest.mark.parametrize("v1", [False, True])
def test_caffemodel_converter(tmp_path, good_caffe, v1):
    from atgjax.vision import caffe_convert

    # Hand-encoded NetParameter (the protobuf wire format); V1 files use fields 2 / 4 / 6, current ones 100 / 1 / 7.
    layer_field, name_field, blob_field = (2, 4, 6) if v1 else (100, 1, 7)
    net = _field(1, 2, b"CaffeNet")
    net += _field(layer_field, 2, _field(name_field, 2, b"data"))  # a layer without blobs is skipped
    for name in vision.CONV_LAYERS:
        body = _field(name_field, 2, name.encode())
        body += _field(blob_field, 2, _blob_proto(good_caffe[f"{name}.weight"], legacy=v1))
        body += _field(blob_field, 2, _blob_proto(good_caffe[f"{name}.bias"], legacy=v1))
        net += _field(layer_field, 2, body)
        net += _field(layer_field, 2, _field(name_field, 2, f"relu_{name}".encode()))
    (tmp_path / "net.caffemodel").write_bytes(net)
    out = caffe_convert.convert_caffemodel(tmp_path / "net.caffemodel", tmp_path / "net.npz")
    params = vision.load_caffenet(out)
    for name in vision.CONV_LAYERS:
        np.testing.assert_array_equal(np.asarray(params[name]["w"]), good_caffe[f"{name}.weight"].transpose(2, 3, 1, 0))
        np.testing.assert_array_equal(np.asarray(params[name]["b"]), good_caffe[f"{name}.bias"])
    (tmp_path / "cut.caffemodel").write_bytes(net[: len(net) // 2])
    with pytest.raises(ValueError, match="cut.caffemodel: not a readable .caffemodel"):
        caffe_convert.convert_caffemodel(tmp_path / "cut.caffemodel", tmp_path / "cut.npz")


@pytest.mark.parametrize("size", [67, 99])  # pool5 1x1 and 2x2: the adaptive 6x6 pool replicates / overlaps bins
def test_fc7_vs_pytorch_with_narrow_fc(fixture, tmp_path, monkeypatch, size):
    """fc layers through the loader and `fc_features`, against PyTorch: pool5 → adaptive avg pool → flatten (C, H, W)
    → fc6 → ReLU → fc7 → ReLU. The fc widths are narrowed to 8 (fc6's 9216 inputs kept) to stay small."""
    import dataclasses

    import torch  # a test dependency (make setup-dev): missing, this fails instead of skipping
    from torch import nn

    from atgjax.vision import alexnet

    monkeypatch.setitem(alexnet.ARCH_SPECS, "torchvision",
                        dataclasses.replace(alexnet.ARCH_SPECS["torchvision"], fc_sizes=(8, 8, 4)))
    state_dict, data = fixture
    torch.manual_seed(0)
    features = nn.Sequential(
        nn.Conv2d(3, 64, 11, 4, 2), nn.ReLU(), nn.MaxPool2d(3, 2), nn.Conv2d(64, 192, 5, padding=2), nn.ReLU(),
        nn.MaxPool2d(3, 2), nn.Conv2d(192, 384, 3, padding=1), nn.ReLU(), nn.Conv2d(384, 256, 3, padding=1),
        nn.ReLU(), nn.Conv2d(256, 256, 3, padding=1), nn.ReLU(), nn.MaxPool2d(3, 2))
    classifier = nn.Sequential(nn.Dropout(), nn.Linear(9216, 8), nn.ReLU(), nn.Dropout(), nn.Linear(8, 8), nn.ReLU(),
                               nn.Linear(8, 4))
    features.load_state_dict({k.removeprefix("features."): torch.from_numpy(v) for k, v in state_dict.items()})
    full = {f"features.{k}": v for k, v in features.state_dict().items()}
    full.update({f"classifier.{k}": v for k, v in classifier.state_dict().items()})
    torch.save(full, tmp_path / "narrow.pth")
    params = vision.load_torchvision_alexnet(tmp_path / "narrow.pth")
    assert params["fc6"]["w"].shape == (9216, 8)

    rgb = np.asarray(jax.random.uniform(jax.random.PRNGKey(size), (2, size, size, 3)))
    images = vision.preprocess(rgb, "torchvision")
    ours = vision.fc_features(params, images, "torchvision")
    with torch.no_grad():
        x = torch.from_numpy(np.asarray(images).transpose(0, 3, 1, 2).copy())
        pooled = nn.AdaptiveAvgPool2d((6, 6))(features(x))
        ref = classifier[:6].eval()(torch.flatten(pooled, 1)).numpy()
    assert np.max(ref) > 0
    np.testing.assert_allclose(np.asarray(ours), ref, rtol=0, atol=RTOL_GOLDEN * np.max(np.abs(ref)))
