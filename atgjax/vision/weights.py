"""AlexNet weights: real loaders (torchvision, CaffeNet), atgjax's own checked format, and resolution order.

Resolution order (`resolve_weights`): an explicit path or weights NAME (argument or config key `weights`) → the
`ATGJAX_WEIGHTS` environment variable (a path or a name) → the default name `DEFAULT_WEIGHTS`. Names
(`WEIGHTS_NAMES`): "untrained" = the deterministic seeded He initialization (**untrained**, labelled so in the
identity dict and in the log; today's default); "view-consistent" = the bundled file
`assets/view_consistent_caffenet.npz`, CaffeNet conv1–conv5 trained in simulation by `atgjax train` (its
provenance is in its metadata; docs/training.md). Nothing here ever touches the network, and no
loader unpickles arbitrary objects (`.npz` with `allow_pickle=False`, `.pth` with `torch.load(weights_only=True)`).

File formats:
- torchvision `alexnet` state_dict: `.pth`/`.pt` (needs torch), or the same tensors in `.npz`/`.safetensors`
  with torchvision's key names (`features.0.weight`, ..., `classifier.6.bias`) and layouts (OIHW, (out, in)).
- CaffeNet: `.npz` with Caffe layer names and layouts: `conv1.weight` (96, 3, 11, 11), `conv1.bias` (96,),
  ..., `conv2.weight` (256, 48, 5, 5) (in/groups), ..., `fc8.bias` (1000,); see `caffe_convert.py`.
- atgjax's own (`save_params`): `.npz` or `.safetensors` with keys `conv1/w` (HWIO), `conv1/b`, ... and metadata
  {format "atgjax-alexnet", version, arch, trained, sha256 of the tensors} that is checked on load.

Every file must hold all five conv layers; the fully-connected layers are all present or all absent (a conv-only
file is allowed; a partial one is an error). Any unknown key, missing key or wrong shape is an error naming the
file: never a silent partial load.
"""

from __future__ import annotations

import functools
import hashlib
import json
import logging
import os
import re
import warnings
from collections.abc import Mapping
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from atgjax.utils.io import atomic_savez, atomic_write_bytes, sha256_file
from atgjax.vision.alexnet import ARCHS, CONV_LAYERS, FC_LAYERS, arch_spec, init_params

log = logging.getLogger("atgjax.vision")

FORMAT_NAME = "atgjax-alexnet"
FORMAT_VERSION = 1
ENV_VAR = "ATGJAX_WEIGHTS"
DEFAULT_SEED = 0
ASSETS_DIR = Path(__file__).resolve().parent / "assets"
# name -> bundled file (None: the seeded init). Every name is CaffeNet layout except "untrained" (any arch).
WEIGHTS_NAMES = {"untrained": None, "view-consistent": ASSETS_DIR / "view_consistent_caffenet.npz"}
DEFAULT_WEIGHTS = "untrained"  # the name used when no path, name or $ATGJAX_WEIGHTS is given

# torchvision module index -> our layer name
TORCHVISION_KEYS = {
    "features.0": "conv1", "features.3": "conv2", "features.6": "conv3", "features.8": "conv4",
    "features.10": "conv5", "classifier.1": "fc6", "classifier.4": "fc7", "classifier.6": "fc8",
}
_META_KEY = "__meta__"


class WeightsError(ValueError):
    """A weights file cannot be used (unreadable, wrong keys or shapes, checksum mismatch); the message names the
    file and says what is wrong, on one line."""


class WeightsFileNotFoundError(WeightsError, FileNotFoundError):
    """The weights path names no file (missing, or a folder); also a FileNotFoundError."""


def _one_line(exc: BaseException, limit: int = 300) -> str:
    """`Type: message` of a library's exception on one line (whitespace collapsed, at most `limit` characters).

    PyTorch's weights_only refusals are long multi-line texts that suggest loading with weights_only=False;
    only the reason (after "WeightsUnpickler error:") is kept.
    """
    text = str(exc)
    if "WeightsUnpickler error:" in text:
        text = text.split("WeightsUnpickler error:", 1)[1]
        text = re.split(r"Please use `torch\.serialization|Check the documentation", text)[0]
    text = re.sub(r"\x1b\[[0-9;]*m", "", " ".join(text.split()))
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def params_sha256(params: Mapping) -> str:
    """Hex SHA-256 of the parameter tensors (layer/name, dtype, shape and bytes, in sorted order).

    The same weights give the same digest whatever file format they came from.
    """
    h = hashlib.sha256()
    for layer in sorted(params):
        for name in sorted(params[layer]):
            arr = np.ascontiguousarray(np.asarray(params[layer][name]))
            h.update(f"{layer}/{name}|{arr.dtype.str}|{arr.shape}|".encode())
            h.update(arr.tobytes())
    return h.hexdigest()


def _expected_shapes(arch: str) -> dict[str, dict[str, tuple[int, ...]]]:
    spec = arch_spec(arch)
    shapes = {**spec.conv_shapes(), **spec.fc_shapes()}
    return {layer: {"w": w, "b": b} for layer, (w, b) in shapes.items()}


def check_params(params: Mapping, arch: str, where: str = "params") -> None:
    """Check that `params` holds conv1..conv5 (and all or none of fc6..fc8) with `arch`'s shapes.

    Raises:
      WeightsError (a ValueError): naming `where`, the layer and what is wrong.
    """
    expected = _expected_shapes(arch)
    unknown = sorted(set(params) - set(expected))
    if unknown:
        raise WeightsError(f"{where}: unknown layers {unknown} for arch {arch!r}")
    missing = [layer for layer in CONV_LAYERS if layer not in params]
    if missing:
        raise WeightsError(f"{where}: missing conv layers {missing} for arch {arch!r}")
    fc_present = [layer for layer in FC_LAYERS if layer in params]
    if fc_present and len(fc_present) != len(FC_LAYERS):
        raise WeightsError(f"{where}: partial fully-connected layers {fc_present}; expected all of {FC_LAYERS} or none")
    for layer in params:
        if set(params[layer]) != {"w", "b"}:
            raise WeightsError(f"{where}: layer {layer!r} must have exactly 'w' and 'b', got {sorted(params[layer])}")
        for name in ("w", "b"):
            shape = tuple(np.shape(params[layer][name]))
            if shape != expected[layer][name]:
                raise WeightsError(f"{where}: {layer}/{name} has shape {shape}, expected {expected[layer][name]} "
                                   f"for arch {arch!r}")


def _to_float32(where: str, key: str, arr) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.dtype.kind != "f":
        raise WeightsError(f"{where}: tensor {key!r} has dtype {arr.dtype}, expected floating point")
    with np.errstate(over="ignore", invalid="ignore"):  # float64 beyond float32's range becomes inf: refused below
        arr = arr.astype(np.float32)
    if not np.all(np.isfinite(arr)):
        raise WeightsError(f"{where}: tensor {key!r} has NaN or inf values (or values beyond float32's range)")
    return arr


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    try:
        f = np.load(path, allow_pickle=False)
    except Exception as e:  # BadZipFile, ValueError (pickled data refused), OSError, EOFError, ...
        raise WeightsError(f"{path}: cannot read as .npz (truncated or corrupt?): {_one_line(e)}") from None
    if not isinstance(f, np.lib.npyio.NpzFile):  # a bare .npy array saved under an .npz name
        raise WeightsError(f"{path}: is a single .npy array, not an .npz archive of named tensors")
    try:
        with f:
            return {k: np.array(f[k]) for k in f.files}
    except Exception as e:  # BadZipFile (CRC), zlib.error, MemoryError (a header claiming a huge shape), ...
        raise WeightsError(f"{path}: cannot read as .npz (truncated or corrupt?): {_one_line(e)}") from None


def _read_safetensors(path: Path) -> tuple[dict[str, np.ndarray], dict[str, str]]:
    from safetensors import safe_open

    try:
        with safe_open(str(path), framework="np") as f:
            meta = f.metadata() or {}
            return {k: f.get_tensor(k) for k in f.keys()}, meta
    except Exception as e:  # SafetensorError, OSError, ...
        raise WeightsError(f"{path}: cannot read as .safetensors (truncated or corrupt?): {_one_line(e)}") from None


def _read_pth(path: Path) -> dict[str, np.ndarray]:
    try:
        import torch
    except ImportError:
        raise WeightsError(f"{path}: reading a .pth needs PyTorch; convert it to .safetensors or .npz with "
                           "torchvision's key names instead") from None
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols it then reads fine
            warnings.simplefilter("ignore", UserWarning)
            obj = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as e:  # UnpicklingError for non-tensor objects, RuntimeError/EOFError for damaged files
        raise WeightsError(f"{path}: cannot read as a PyTorch state_dict with weights_only=True (not only tensors, "
                           f"or damaged): {_one_line(e)}") from None
    if not isinstance(obj, Mapping):
        raise WeightsError(f"{path}: expected a state_dict (a mapping of names to tensors), got {type(obj).__name__}")
    out = {}
    for key, value in obj.items():
        if not isinstance(key, str) or not isinstance(value, torch.Tensor):
            raise WeightsError(f"{path}: not a state_dict: entry {key!r} is a {type(value).__name__}, not a tensor")
        if value.layout != torch.strided or value.is_quantized or value.is_complex() or not value.is_floating_point():
            raise WeightsError(f"{path}: tensor {key!r} is {value.dtype} ({value.layout}), expected a dense "
                               f"floating-point tensor")
        try:
            out[key] = value.detach().to(torch.float32).cpu().numpy()
        except Exception as e:  # meta or otherwise unreadable storage
            raise WeightsError(f"{path}: tensor {key!r} cannot be read: {_one_line(e)}") from None
    return out


def _read_tensors(path) -> tuple[Path, dict[str, np.ndarray], dict | None]:
    """Read a file into {key: array} plus atgjax metadata (None for foreign files)."""
    path = Path(path)
    if not path.is_file():
        what = "is a folder, not a file" if path.is_dir() else "no such file"
        raise WeightsFileNotFoundError(f"weights: {str(path)!r} {what}")
    suffix = path.suffix.lower()
    if suffix in (".pth", ".pt"):
        return path, _read_pth(path), None
    if suffix == ".safetensors":
        tensors, meta = _read_safetensors(path)
        return path, tensors, (_check_meta(path, meta, strings=True) if meta.get("format") == FORMAT_NAME else None)
    if suffix == ".npz":
        tensors = _read_npz(path)
        meta = None
        if _META_KEY in tensors:
            raw = tensors.pop(_META_KEY)
            if raw.dtype != np.uint8 or raw.ndim != 1:
                raise WeightsError(f"{path}: the {_META_KEY} entry is {raw.dtype}{list(raw.shape)}, expected 1-D "
                                   f"uint8 (UTF-8 JSON)")
            try:
                meta = json.loads(raw.tobytes().decode("utf-8"))
            except (ValueError, UnicodeDecodeError, RecursionError) as e:
                raise WeightsError(f"{path}: unreadable {_META_KEY} entry: {_one_line(e)}") from None
            meta = _check_meta(path, meta, strings=False)
        return path, tensors, meta
    raise WeightsError(f"{path}: unknown weights file type {suffix!r}; expected .npz, .safetensors, .pth or .pt")


def _check_meta(path: Path, meta, *, strings: bool) -> dict:
    """Validate atgjax-format metadata (`strings`: as safetensors stores it, every value a string).

    Returns a copy with typed values: version int, trained bool, provenance dict (when present).
    """
    if not isinstance(meta, dict):
        raise WeightsError(f"{path}: the metadata is a {type(meta).__name__}, expected a JSON object")
    if meta.get("format") != FORMAT_NAME:
        raise WeightsError(f"{path}: metadata format {meta.get('format')!r}, expected {FORMAT_NAME!r}")
    meta = dict(meta)
    version = meta.get("version")
    if strings and isinstance(version, str) and version.isdigit() and version.isascii():
        version = int(version)
    if not (isinstance(version, int) and not isinstance(version, bool) and 1 <= version <= FORMAT_VERSION):
        raise WeightsError(f"{path}: unsupported format version {meta.get('version')!r} (this atgjax reads "
                           f"1..{FORMAT_VERSION})")
    meta["version"] = version
    trained = meta.get("trained")
    if strings and trained in ("true", "false"):
        trained = trained == "true"
    if not isinstance(trained, bool):
        raise WeightsError(f"{path}: metadata 'trained' is {meta.get('trained')!r}, expected true or false")
    meta["trained"] = trained
    if meta.get("arch") not in ARCHS:
        raise WeightsError(f"{path}: metadata arch {meta.get('arch')!r} is not one of {ARCHS}")
    sha = meta.get("sha256")
    if not (isinstance(sha, str) and len(sha) == 64):
        raise WeightsError(f"{path}: metadata sha256 {sha!r} is not a hex SHA-256")
    if "provenance" in meta:
        prov = meta["provenance"]
        if strings and isinstance(prov, str):
            try:
                prov = json.loads(prov)
            except (ValueError, RecursionError) as e:
                raise WeightsError(f"{path}: unreadable provenance metadata: {_one_line(e)}") from None
        if not isinstance(prov, dict):
            raise WeightsError(f"{path}: provenance metadata is a {type(prov).__name__}, expected a JSON object")
        meta["provenance"] = prov
    if not isinstance(meta.get("note", ""), str):
        raise WeightsError(f"{path}: metadata note is a {type(meta['note']).__name__}, expected text")
    return meta


def _from_foreign(path: Path, tensors: dict[str, np.ndarray], names: Mapping[str, str], arch: str) -> dict:
    """Map foreign keys `<prefix>.weight/.bias` (OIHW / (out, in)) to our layout, checking every key."""
    expected_keys = {f"{prefix}.{kind}" for prefix in names for kind in ("weight", "bias")}
    unknown = sorted(set(tensors) - expected_keys)
    if unknown:
        raise WeightsError(f"{path}: unexpected keys {unknown[:8]}{' ...' if len(unknown) > 8 else ''} for a "
                           f"{arch} file; expected {sorted(expected_keys)[:4]} ...")
    params = {}
    for prefix, layer in names.items():
        have = [f"{prefix}.{kind}" in tensors for kind in ("weight", "bias")]
        if not any(have):
            continue
        if not all(have):
            raise WeightsError(f"{path}: {prefix} has only one of '.weight' / '.bias'")
        w = _to_float32(str(path), f"{prefix}.weight", tensors[f"{prefix}.weight"])
        b = _to_float32(str(path), f"{prefix}.bias", tensors[f"{prefix}.bias"])
        if layer in CONV_LAYERS:
            if w.ndim != 4:
                raise WeightsError(f"{path}: {prefix}.weight has shape {w.shape}, expected 4-D (out, in, kh, kw)")
            w = w.transpose(2, 3, 1, 0)  # OIHW -> HWIO
        else:
            if w.ndim != 2:
                raise WeightsError(f"{path}: {prefix}.weight has shape {w.shape}, expected 2-D (out, in)")
            w = w.T  # (out, in) -> (in, out)
        params[layer] = {"w": np.ascontiguousarray(w), "b": b}
    try:
        check_params(params, arch, where=str(path))
    except WeightsError as e:  # restate shapes in the file's own layout
        raise WeightsError(f"{e} (our HWIO / (in, out) layout; the file stores OIHW / (out, in))") from None
    return params


def _as_jax(params: Mapping) -> dict:
    return {layer: {k: jnp.asarray(v) for k, v in d.items()} for layer, d in params.items()}


def load_torchvision_alexnet(path) -> dict:
    """Load a torchvision `alexnet` state_dict (`.pth`/`.pt` via torch, or `.npz`/`.safetensors` without torch).

    Returns:
      The parameter dict (float32, HWIO convs, (in, out) fc) for arch "torchvision".

    Raises:
      WeightsFileNotFoundError (a WeightsError and a FileNotFoundError): no such file, or a folder.
      WeightsError (ValueError): unreadable/truncated file, a pickle that is not a state_dict, unknown or
        missing keys, wrong shapes.
    """
    path, tensors, meta = _read_tensors(path)
    if meta is not None:
        raise WeightsError(f"{path}: is an atgjax-format file; use load_params / resolve_weights")
    return _as_jax(_from_foreign(path, tensors, TORCHVISION_KEYS, "torchvision"))


def load_caffenet(path) -> dict:
    """Load CaffeNet weights from `.npz` (or `.safetensors`) with Caffe layer names and layouts.

    Keys `conv1.weight` (96, 3, 11, 11), `conv1.bias`, ..., `conv5.weight` (256, 192, 3, 3), and optionally
    `fc6.weight` (4096, 9216) ... `fc8.bias`. conv1 filters act on BGR input (Caffe's channel order).

    Raises:
      WeightsError (ValueError; WeightsFileNotFoundError for a missing file): as `load_torchvision_alexnet`.
    """
    path, tensors, meta = _read_tensors(path)
    if meta is not None:
        raise WeightsError(f"{path}: is an atgjax-format file; use load_params / resolve_weights")
    names = {layer: layer for layer in CONV_LAYERS + FC_LAYERS}
    return _as_jax(_from_foreign(path, tensors, names, "caffenet"))


def save_params(path, params: Mapping, arch: str, *, trained: bool, note: str = "",
                provenance: Mapping | None = None) -> Path:
    """Save parameters in atgjax's own format (`.npz` or `.safetensors`), atomically, with a checked SHA-256.

    Args:
      path: destination ending in .npz or .safetensors.
      params: parameter dict for `arch` (checked).
      arch: "caffenet" or "torchvision".
      trained: whether these weights were trained (recorded and reported on load).
      note: free text (e.g. where the weights came from).
      provenance: optional JSON-able dict (how they were made: method, data seeds, steps, commit, device,
        date); stored as metadata key "provenance" and returned by `load_params`.

    Returns:
      The path written.
    """
    check_params(params, arch, where="params")
    path = Path(path)
    arrays = {f"{layer}/{k}": np.asarray(v, np.float32) for layer, d in params.items() for k, v in d.items()}
    meta = {"format": FORMAT_NAME, "version": FORMAT_VERSION, "arch": arch, "trained": bool(trained),
            "sha256": params_sha256({layer: {k: np.asarray(v, np.float32) for k, v in d.items()}
                                     for layer, d in params.items()}), "note": note}
    if provenance is not None:
        meta["provenance"] = json.loads(json.dumps(dict(provenance)))  # must be JSON-able; a plain copy
    suffix = path.suffix.lower()
    if suffix == ".npz":
        arrays[_META_KEY] = np.frombuffer(json.dumps(meta).encode("utf-8"), np.uint8)
        return atomic_savez(path, arrays)
    if suffix == ".safetensors":
        from safetensors.numpy import save

        def text(v):
            if isinstance(v, bool):
                return "true" if v else "false"
            return json.dumps(v) if isinstance(v, Mapping) else str(v)

        return atomic_write_bytes(path, save(arrays, metadata={k: text(v) for k, v in meta.items()}))
    raise ValueError(f"path: expected a .npz or .safetensors file name, got {str(path)!r}")


def load_params(path) -> tuple[dict, dict]:
    """Load atgjax-format weights, checking format, version, keys, shapes and the SHA-256 of the tensors.

    Returns:
      (params, meta) with meta {"format", "version", "arch", "trained", "sha256", "note"} and "provenance"
      (a dict) where the file has one.

    Raises:
      WeightsError (ValueError; WeightsFileNotFoundError, also a FileNotFoundError, for a missing file).
    """
    path, tensors, meta = _read_tensors(path)
    if meta is None:
        raise WeightsError(f"{path}: not an atgjax-format weights file (no {FORMAT_NAME!r} metadata)")
    arch = meta["arch"]  # format, version, arch, trained, sha256 and provenance checked by _check_meta
    params: dict = {}
    for key, arr in tensors.items():
        layer, sep, name = key.partition("/")
        if not sep:
            raise WeightsError(f"{path}: unexpected key {key!r}; expected '<layer>/w' or '<layer>/b'")
        params.setdefault(layer, {})[name] = _to_float32(str(path), key, arr)
    check_params(params, arch, where=str(path))
    digest = params_sha256(params)
    if digest != meta.get("sha256"):
        raise WeightsError(f"{path}: checksum mismatch: tensors hash to {digest}, metadata says "
                           f"{meta.get('sha256')!r} (file modified or corrupt)")
    return _as_jax(params), meta


@functools.lru_cache(maxsize=4)
def _default_params(arch: str, include_fc: bool) -> tuple[dict, str]:
    params = init_params(jax.random.PRNGKey(DEFAULT_SEED), arch, include_fc=include_fc)
    return params, params_sha256(params)


def _load_any(path: Path, arch: str) -> tuple[dict, dict]:
    """Load any supported file; returns (params, identity)."""
    path = Path(path)
    if path.suffix.lower() in (".pth", ".pt"):
        file_arch, meta = "torchvision", None
    else:
        _, tensors, meta = _read_tensors(path)
        if meta is not None:
            file_arch = meta.get("arch")
        elif any(k.startswith("features.") for k in tensors):
            file_arch = "torchvision"
        elif any(k.startswith("conv1.") for k in tensors):
            file_arch = "caffenet"
        else:
            raise WeightsError(f"{path}: neither atgjax, torchvision (features.0.weight ...) nor CaffeNet "
                               f"(conv1.weight ...) weights; keys start {sorted(tensors)[:4]}")
    if file_arch != arch:
        raise WeightsError(f"{path}: holds {file_arch!r} weights but arch {arch!r} was requested")
    if meta is not None:
        params, meta = load_params(path)
        trained, kind = bool(meta["trained"]), FORMAT_NAME
    elif arch == "torchvision":
        params, trained, kind = load_torchvision_alexnet(path), True, "torchvision-state-dict"
    else:
        params, trained, kind = load_caffenet(path), True, "caffenet-npz"
    identity = {"arch": arch, "source": str(path), "sha256": params_sha256(params), "trained": trained,
                "format": kind, "file_sha256": sha256_file(path)}
    if meta is not None and "provenance" in meta:
        identity["provenance"] = meta["provenance"]
    return params, identity


def _untrained(arch: str, include_fc: bool, origin: str) -> tuple[dict, dict]:
    params, digest = _default_params(arch, include_fc)
    identity = {"arch": arch, "source": f"embedded default: seeded He init, seed {DEFAULT_SEED} (UNTRAINED)",
                "sha256": digest, "trained": False, "format": "seeded-init", "origin": origin, "name": "untrained"}
    log.warning("atgjax weights: using the embedded %s default, seeded and UNTRAINED (%s)", arch, origin)
    return params, identity


def weights_file(name: str) -> Path | None:
    """The bundled file of weights `name` (None for "untrained", the seeded init).

    Raises:
      ValueError: `name` is not one of `WEIGHTS_NAMES`.
    """
    if name not in WEIGHTS_NAMES:
        raise ValueError(f"weights: expected a file path or one of the names {sorted(WEIGHTS_NAMES)}, got {name!r}")
    return WEIGHTS_NAMES[name]


def resolve_weights(path=None, arch: str = "caffenet", *, include_fc: bool = True) -> tuple[dict, dict]:
    """Find the weights to use: `path` (a file or a name) → `$ATGJAX_WEIGHTS` → the name `DEFAULT_WEIGHTS`.

    Args:
      path: explicit weights file or weights name (`WEIGHTS_NAMES`: "untrained", "view-consistent"; a config's
        `weights` key), or None.
      arch: "caffenet" or "torchvision"; a file holding the other architecture is an error.
      include_fc: keep fc6..fc8 (when the source has them); False drops them (conv features only, less memory).

    Returns:
      (params, identity) with identity {"arch", "source", "sha256" (of the tensors), "trained": bool, ...} (plus
      "name" for named weights and "provenance" for atgjax files that carry one); external torchvision/CaffeNet
      files are reported as trained, atgjax files as recorded in their metadata.

    Raises:
      WeightsFileNotFoundError (a WeightsError and a FileNotFoundError): the path (or `$ATGJAX_WEIGHTS`) names
        neither a file nor a weights name (or names a folder), or a named weights file is missing from the package.
      WeightsError (ValueError): the file is unusable (see the loaders).
    """
    arch_spec(arch)
    if path is not None and not isinstance(path, (str, os.PathLike)):
        raise WeightsError(f"weights: expected a file path or one of the names {sorted(WEIGHTS_NAMES)}, got "
                           f"{type(path).__name__} {path!r}"[:300])
    chosen, origin = (path, "argument") if path else (os.environ.get(ENV_VAR) or None, ENV_VAR)
    if not chosen:
        chosen, origin = DEFAULT_WEIGHTS, "default"
    name = chosen if isinstance(chosen, str) and chosen in WEIGHTS_NAMES else None
    if name == "untrained":
        return _untrained(arch, include_fc, origin)
    if name is not None:
        bundled = weights_file(name)
        if not bundled.is_file():
            raise WeightsFileNotFoundError(f"weights ({origin}): the bundled file of {name!r} is missing: "
                                           f"{str(bundled)!r}")
        params, identity = _load_any(bundled, arch)
        identity.update(origin=origin, name=name)
        if not include_fc:
            params = {k: v for k, v in params.items() if k in CONV_LAYERS}
        log.info("atgjax weights: %r (%s, %s, sha256 %s)", name, arch, "trained" if identity["trained"] else
                 "UNTRAINED", identity["sha256"][:12])
        return params, identity
    if not Path(chosen).is_file():
        what = "is a folder, not a weights file" if Path(chosen).is_dir() else "no such file"
        raise WeightsFileNotFoundError(f"weights ({origin}): {str(chosen)!r} {what} (nor one of the weights names "
                                       f"{sorted(WEIGHTS_NAMES)})")
    params, identity = _load_any(Path(chosen), arch)
    identity["origin"] = origin
    if not include_fc:
        params = {k: v for k, v in params.items() if k in CONV_LAYERS}
    log.info("atgjax weights: %s %s from %s (sha256 %s)", arch, "trained" if identity["trained"] else
             "UNTRAINED", chosen, identity["sha256"][:12])
    return params, identity
