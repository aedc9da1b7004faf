"""ATG files: one versioned `.npz` (arrays + a JSON header), written atomically, loaded with validation;
GraphML and DOT export for other tools.

File layout (uncompressed npz, never pickled objects):
  "__header__"  uint8 UTF-8 JSON: {"format": "atgjax.atg", "version", "name", "metadata", "nodes": [...],
                "edges": [...], "equivalences": [...], "arrays": {key: {"sha256", "dtype", "shape"}}}
  "__digest__"  uint8 hex SHA-256 of the header bytes (so a changed header is refused too)
  "n<i>.aspect.<field>", "n<i>.thumbnail", "e<i>.action.<field>"   the arrays, each checksummed in the header.
Loading checks the format name, version, every array's presence, dtype, shape and SHA-256, and the header digest,
and raises `ATGFileError` (a ValueError) naming the file and the problem for a truncated, tampered or foreign file. The checksums only show that
the file is as written; the header is also checked for sense (anyone can recompute a digest): node ids of edges
and equivalences in range, a_VV partner edges (`pair`) in range and mutual, and aspect / action record types
from fixed whitelists (a file never names an arbitrary attribute to call). `load_atg(..., expected_weights=...)`
also checks the CNN weights identity the aspects were computed with (`atgjax.graph.identity`).
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from atgjax.actions.types import KIND_RV, KIND_VV, ActionArrays, RobotProprio, RobotVisual, VisualVisual
from atgjax.graph.atg import ATG, Edge, Node
from atgjax.graph.identity import check_weights, weights_record
from atgjax.utils.io import atomic_savez, atomic_write_text, sha256_bytes

FORMAT = "atgjax.atg"
VERSION = 1
_ACTION_TYPES = {"RobotVisual": RobotVisual, "RobotProprio": RobotProprio, "VisualVisual": VisualVisual,
                 "ActionArrays": ActionArrays}


def _aspect_types() -> dict:
    """Aspect record types a file may name (imported late: atgjax.aspects is heavier than the graph)."""
    from atgjax.aspects import Aspect

    return {"Aspect": Aspect}


class ATGFileError(ValueError):
    """An ATG file cannot be loaded (missing, truncated, tampered, foreign, newer, or senseless); the message
    names the file and what is wrong, on one line."""


class ATGFileNotFoundError(ATGFileError, FileNotFoundError):
    """The ATG path names no file (missing, or a folder); also a FileNotFoundError."""


# Field schemas of the record types a file may hold: field -> (shape with named sizes, dtype kinds). The loader
# checks every record against its schema (sizes agree across the record's fields) before building it, and the
# saver refuses what the loader would refuse. Finite: the float fields that must be finite (where the named
# mask is True, or everywhere for None).
_ASPECT_SCHEMA = {
    "ids": (("K", 3), "iu"), "level": (("K",), "iu"), "response": (("K",), "f"), "xyz": (("K", 3), "f"),
    "valid": (("K",), "b"), "centroid": ((3,), "f"), "frames_xyz": (("F", 3), "f"), "frames_valid": (("F",), "b"),
    "force": ((3,), "f"), "force_valid": ((), "b"), "proprio": (("P", 3), "f"), "proprio_valid": (("P",), "b"),
}
_ASPECT_FINITE = {"response": "valid", "xyz": "valid", "centroid": None, "frames_xyz": "frames_valid",
                  "force": "force_valid", "proprio": "proprio_valid"}
_ACTION_SCHEMAS = {
    "RobotVisual": {"frame_ids": (("R",), "iu"), "frame_valid": (("R",), "b"), "ref_ids": (("R", "K", 3), "iu"),
                    "ref_valid": (("R", "K"), "b"), "offset_pos": (("R", 3), "f"), "goal_quat": (("R", 4), "f"),
                    "orient_valid": (("R",), "b"), "search_cov": ((3, 3), "f")},
    "RobotProprio": {"frame_ids": (("R",), "iu"), "frame_valid": (("R",), "b"), "offset_pos": (("R", 3), "f"),
                     "offset_quat": (("R", 4), "f"), "orient_valid": (("R",), "b"), "reference": ((), "iu"),
                     "search_cov": ((3, 3), "f")},
    "VisualVisual": {"tool_ids": (("M", 3), "iu"), "tool_valid": (("M",), "b"), "target_ids": (("M", "K", 3), "iu"),
                     "target_valid": (("M", "K"), "b"), "offset": (("M", 3), "f"), "frame_id": ((), "iu"),
                     "converge_tol_m": ((), "f"), "max_repeats": ((), "iu"), "search_cov": ((3, 3), "f")},
    "ActionArrays": {"kind": ((), "iu"), "frame_ids": (("R",), "iu"), "slot_valid": (("R",), "b"),
                     "ctrl_ids": (("R", 3), "iu"), "ref_ids": (("R", "K", 3), "iu"), "ref_valid": (("R", "K"), "b"),
                     "offset_pos": (("R", 3), "f"), "offset_quat": (("R", 4), "f"), "orient_valid": (("R",), "b"),
                     "reference": ((), "iu"), "search_cov": ((3, 3), "f"), "converge_tol_m": ((), "f"),
                     "max_repeats": ((), "iu")},
}
_INT_RANGES = {"reference": (0, 1), "kind": (KIND_RV, KIND_VV)}  # the small enumerations of the actions


def _fields(obj) -> dict[str, np.ndarray]:
    # The typed actions carry `kind` as a static class field; ActionArrays carries it as an array leaf.
    static_kind = not isinstance(obj, ActionArrays) and hasattr(type(obj), "kind")
    return {k: np.asarray(v) for k, v in vars(obj).items() if not (static_kind and k == "kind")}


def _check_record(type_name: str, fields: dict[str, np.ndarray], where: str) -> None:
    """Check a record's arrays against its schema: the exact field set, dtypes, consistent sizes, finite values,
    enumerations and filter-id ranges. Raises ATGFileError naming `where` and the field."""
    from atgjax.aspects.aspect import MAX_FILTER_INDEX

    schema = _ASPECT_SCHEMA if type_name == "Aspect" else _ACTION_SCHEMAS[type_name]
    if set(fields) != set(schema):
        missing, extra = sorted(set(schema) - set(fields)), sorted(set(fields) - set(schema))
        raise ATGFileError(f"{where}: {type_name} arrays missing {missing}, unexpected {extra}")
    sizes: dict[str, int] = {}
    for name, (shape, kinds) in schema.items():
        v = fields[name]
        if v.dtype.kind not in kinds:
            raise ATGFileError(f"{where}: {type_name}.{name} has dtype {v.dtype}, expected kind {kinds!r}")
        if v.ndim != len(shape):
            raise ATGFileError(f"{where}: {type_name}.{name} has shape {list(v.shape)}, expected {len(shape)} "
                               f"dimensions {list(shape)}")
        for dim, want in zip(v.shape, shape):
            if isinstance(want, str):
                want = sizes.setdefault(want, dim)
            if dim != want:
                raise ATGFileError(f"{where}: {type_name}.{name} has shape {list(v.shape)}, expected {list(shape)} "
                                   f"with {sizes}")
        if name in _INT_RANGES and not _INT_RANGES[name][0] <= int(v) <= _INT_RANGES[name][1]:
            raise ATGFileError(f"{where}: {type_name}.{name} is {int(v)}, expected one of "
                               f"{list(range(_INT_RANGES[name][0], _INT_RANGES[name][1] + 1))}")
        if name.endswith("ids") and v.size and (v.min() < -1 or v.max() > MAX_FILTER_INDEX):
            raise ATGFileError(f"{where}: {type_name}.{name} holds ids outside [-1, {MAX_FILTER_INDEX}]")
    finite = _ASPECT_FINITE if type_name == "Aspect" else {k: None for k, (_, kd) in schema.items() if kd == "f"}
    for name, mask in finite.items():
        v = fields[name]
        m = np.ones(v.shape, bool) if mask is None else np.broadcast_to(
            np.asarray(fields[mask]).reshape(fields[mask].shape + (1,) * (v.ndim - fields[mask].ndim)), v.shape)
        if not np.all(np.isfinite(v[m])):
            raise ATGFileError(f"{where}: {type_name}.{name} has NaN or inf values")


def save_atg(atg: ATG, path: str | os.PathLike) -> Path:
    """Write `atg` (aspects, actions, thumbnails, equivalences, metadata such as the CNN weights identity in
    metadata["weights"], see `atgjax.graph.identity`) to one `.npz` file atomically. Returns the path.

    Raises:
      ValueError: metadata that is not JSON-serialisable, a node aspect of a type `load_atg` would refuse, or a
        record `load_atg` would refuse (shapes that disagree, NaN/inf, a thumbnail that is not (H, W, 3)).
    """
    arrays: dict[str, np.ndarray] = {}
    nodes, edges = [], []
    for i, n in enumerate(atg.nodes):
        rec = {"atg_id": n.atg_id, "cluster_id": n.cluster_id, "name": n.name, "eps_radius": n.eps_radius,
               "roa_radius": n.roa_radius, "background": n.background, "aspect": None, "thumbnail": n.thumbnail is not None}
        if n.aspect is not None:
            rec["aspect"] = type(n.aspect).__name__
            if _aspect_types().get(rec["aspect"]) is not type(n.aspect):
                raise ValueError(f"atg: node {i} carries a {rec['aspect']} (saveable aspect types: "
                                 f"{sorted(_aspect_types())})")
            fields = _fields(n.aspect)
            _check_record("Aspect", fields, f"atg: node {i} aspect")
            for k, v in fields.items():
                arrays[f"n{i}.aspect.{k}"] = v
        if n.thumbnail is not None:
            arrays[f"n{i}.thumbnail"] = _check_thumbnail(np.asarray(n.thumbnail), f"atg: node {i}")
        _check_node_record(rec, f"atg: node {i}")
        nodes.append(rec)
    for i, e in enumerate(atg.edges):
        rec = {"src": e.src, "dst": e.dst, "name": e.name, "cost": e.cost, "pair": e.pair,
               "action": type(e.action).__name__}
        if rec["action"] not in _ACTION_TYPES:
            raise ValueError(f"atg: edge {i} carries a {rec['action']} (saveable action types: {sorted(_ACTION_TYPES)})")
        fields = _fields(e.action)
        _check_record(rec["action"], fields, f"atg: edge {i} action")
        _check_edge_record(rec, f"atg: edge {i}")
        edges.append(rec)
        for k, v in fields.items():
            arrays[f"e{i}.action.{k}"] = v
    header = {
        "format": FORMAT, "version": VERSION, "name": atg.name, "metadata": atg.metadata, "nodes": nodes,
        "edges": edges, "equivalences": [list(p) for p in atg.equivalences],
        "arrays": {k: {"sha256": sha256_bytes(np.ascontiguousarray(v).tobytes()), "dtype": v.dtype.str,
                       "shape": list(v.shape)} for k, v in arrays.items()},
    }
    try:
        hbytes = json.dumps(header, sort_keys=True, allow_nan=False).encode("utf-8")
    except (TypeError, ValueError) as err:
        raise ValueError(f"atg.metadata: must be JSON-serialisable, without NaN or inf ({err})") from None
    arrays["__header__"] = np.frombuffer(hbytes, np.uint8)
    arrays["__digest__"] = np.frombuffer(sha256_bytes(hbytes).encode("ascii"), np.uint8)
    return atomic_savez(path, arrays)


def _check_thumbnail(t: np.ndarray, where: str) -> np.ndarray:
    if t.ndim != 3 or t.shape[-1] != 3 or t.dtype.kind not in "uif":
        raise ATGFileError(f"{where}: thumbnail is {t.dtype}{list(t.shape)}, expected a numeric (H, W, 3) image")
    if t.dtype.kind == "f" and not np.all(np.isfinite(t)):
        raise ATGFileError(f"{where}: thumbnail has NaN or inf values")
    return t


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


_NODE_KEYS = {"atg_id", "cluster_id", "name", "eps_radius", "roa_radius", "background", "aspect", "thumbnail"}
_EDGE_KEYS = {"src", "dst", "name", "cost", "pair", "action"}


def _check_keys(rec, keys: set, where: str) -> None:
    if not isinstance(rec, dict):
        raise ATGFileError(f"{where} is a {type(rec).__name__}, expected a JSON object")
    if set(rec) != keys:
        raise ATGFileError(f"{where} has keys missing {sorted(keys - set(rec))}, unexpected {sorted(set(rec) - keys)}")


def _check_node_record(rec, where: str) -> None:
    _check_keys(rec, _NODE_KEYS, where)
    if not (_is_int(rec["atg_id"]) and _is_int(rec["cluster_id"]) and rec["atg_id"] >= 0 and rec["cluster_id"] >= 0):
        raise ATGFileError(f"{where} has atg_id={rec['atg_id']!r}, cluster_id={rec['cluster_id']!r}: expected "
                           f"integers >= 0")
    if not isinstance(rec["name"], str):
        raise ATGFileError(f"{where} has name {rec['name']!r}: expected text")
    for key in ("eps_radius", "roa_radius"):
        if not (_is_number(rec[key]) and rec[key] >= 0):
            raise ATGFileError(f"{where} has {key}={rec[key]!r}: expected a finite number >= 0")
    if not isinstance(rec["background"], bool) or not isinstance(rec["thumbnail"], bool):
        raise ATGFileError(f"{where} has background={rec['background']!r}, thumbnail={rec['thumbnail']!r}: "
                           f"expected true or false")


def _check_edge_record(rec, where: str) -> None:
    _check_keys(rec, _EDGE_KEYS, where)
    if not isinstance(rec["name"], str):
        raise ATGFileError(f"{where} has name {rec['name']!r}: expected text")
    if not (_is_number(rec["cost"]) and rec["cost"] > 0):
        raise ATGFileError(f"{where} has cost={rec['cost']!r}: expected a finite number > 0")


def _read(path) -> tuple[dict, dict]:
    path = Path(path)
    if not path.is_file():
        what = "is a folder, not an ATG file" if path.is_dir() else "no such file"
        raise ATGFileNotFoundError(f"{path}: {what}")
    try:
        f = np.load(path, allow_pickle=False)
    except Exception as err:  # BadZipFile, pickled data refused, OSError, EOFError, ...
        raise ATGFileError(f"{path}: not a readable ATG file (truncated or corrupt: {_one_line(err)})") from None
    if not isinstance(f, np.lib.npyio.NpzFile):
        raise ATGFileError(f"{path}: a single .npy array, not an ATG file")
    try:
        with f:
            data = {k: f[k] for k in f.files}
    except Exception as err:  # CRC errors, zlib.error, MemoryError for a header claiming a huge shape, ...
        raise ATGFileError(f"{path}: not a readable ATG file (truncated or corrupt: {_one_line(err)})") from None
    if "__header__" not in data or "__digest__" not in data:
        raise ATGFileError(f"{path}: has no ATG header (not an atgjax ATG file)")
    for key in ("__header__", "__digest__"):
        if data[key].dtype != np.uint8 or data[key].ndim != 1:
            raise ATGFileError(f"{path}: {key} is {data[key].dtype}{list(data[key].shape)}, expected 1-D uint8")
    hbytes = data.pop("__header__").tobytes()
    digest = data.pop("__digest__").tobytes().decode("ascii", "replace")
    if sha256_bytes(hbytes) != digest:
        raise ATGFileError(f"{path}: header checksum mismatch (file tampered or corrupt)")
    try:
        header = json.loads(hbytes.decode("utf-8"))
    except (ValueError, RecursionError) as err:  # UnicodeDecodeError and JSONDecodeError are ValueErrors
        raise ATGFileError(f"{path}: the header is not UTF-8 JSON ({_one_line(err)})") from None
    if not isinstance(header, dict):
        raise ATGFileError(f"{path}: the header is a {type(header).__name__}, expected a JSON object")
    if header.get("format") != FORMAT:
        raise ATGFileError(f"{path}: has format {header.get('format')!r}, expected {FORMAT!r}")
    if not (_is_int(header.get("version")) and header["version"] == VERSION):
        raise ATGFileError(f"{path}: has version {header.get('version')!r}; this atgjax reads version {VERSION}")
    want = {"format", "version", "name", "metadata", "nodes", "edges", "equivalences", "arrays"}
    if set(header) != want:
        raise ATGFileError(f"{path}: header keys missing {sorted(want - set(header))}, unexpected "
                           f"{sorted(set(header) - want)}")
    spec = header["arrays"]
    if not isinstance(spec, dict):
        raise ATGFileError(f"{path}: header 'arrays' is a {type(spec).__name__}, expected a JSON object")
    if set(spec) != set(data):
        missing, extra = sorted(set(spec) - set(data)), sorted(set(data) - set(spec))
        raise ATGFileError(f"{path}: arrays do not match the header (missing {missing[:5]}, unexpected {extra[:5]})")
    for k, s in spec.items():
        v = data[k]
        if not (isinstance(s, dict) and set(s) == {"sha256", "dtype", "shape"}):
            raise ATGFileError(f"{path}: header entry of array {k!r} is {s!r}, expected sha256, dtype and shape")
        if v.dtype.str != s["dtype"] or list(v.shape) != s["shape"]:
            raise ATGFileError(f"{path}: array {k!r} has {v.dtype.str}{list(v.shape)}, header says "
                               f"{s['dtype']}{s['shape']}")
        if v.dtype.kind not in "biuf":
            raise ATGFileError(f"{path}: array {k!r} has dtype {v.dtype}, expected bool, integer or float")
        if sha256_bytes(np.ascontiguousarray(v).tobytes()) != s["sha256"]:
            raise ATGFileError(f"{path}: array {k!r} checksum mismatch (file tampered or corrupt)")
    return header, data


def _one_line(err: BaseException, limit: int = 200) -> str:
    text = " ".join(str(err).split())
    text = text if len(text) <= limit else text[: limit - 3] + "..."
    return f"{type(err).__name__}: {text}" if text else type(err).__name__


def _build(cls, fields: dict, what: str):
    try:
        return cls(**fields)
    except TypeError as err:  # missing or unexpected fields
        raise ATGFileError(f"{what}: arrays do not fit {cls.__name__} ({err})") from None


def load_atg(path: str | os.PathLike, expected_weights=None) -> ATG:
    """Read an ATG written by `save_atg`, validating format, version, shapes, dtypes, checksums and the graph.

    Args:
      path: the `.npz` file.
      expected_weights: None (no check), or the weights identity (`atgjax.vision.resolve_weights`'s identity
        dict, or its sha256 string) the caller computes observations with: the file's metadata["weights"]
        must name the same weights (`atgjax.graph.identity.check_weights`).

    Raises:
      ATGFileError (a ValueError; ATGFileNotFoundError, also a FileNotFoundError, for a missing file): missing,
        truncated, tampered, foreign or newer-version file; node or edge records with missing, unexpected or
        ill-typed fields; aspect / action arrays that do not fit their type (shapes, dtypes, NaN/inf, ids out of
        range); edge / equivalence node ids or a_VV `pair` out of range or not mutual; an aspect or action type
        outside the whitelists; arrays the header lists that no record uses. The message names the file.
      ValueError: with `expected_weights`, a file with no weights identity or different weights (the message
        names both identities).
    """
    import jax.numpy as jnp

    header, data = _read(path)
    if not isinstance(header["metadata"], dict):
        raise ATGFileError(f"{path}: header metadata is {type(header['metadata']).__name__}, expected a dict")
    if not isinstance(header["name"], str):
        raise ATGFileError(f"{path}: header name is {header['name']!r}, expected text")
    for key in ("nodes", "edges", "equivalences"):
        if not isinstance(header[key], list):
            raise ATGFileError(f"{path}: header {key!r} is a {type(header[key]).__name__}, expected a list")
    if expected_weights is not None:
        weights_record(expected_weights, "expected_weights")  # a bad argument stays a plain ValueError
        try:
            check_weights(header["metadata"].get("weights"), expected_weights, "expected_weights", f"ATG file {path}")
        except ValueError as err:
            raise ATGFileError(" ".join(str(err).split())) from None
    g = ATG(header["name"], header["metadata"])
    used: set[str] = set()

    def group(prefix, type_name, where):
        fields = {k[len(prefix):]: v for k, v in data.items() if k.startswith(prefix)}
        used.update(prefix + k for k in fields)
        _check_record(type_name, fields, where)
        return {k: jnp.asarray(v) for k, v in fields.items()}

    aspect_types = _aspect_types()
    for i, rec in enumerate(header["nodes"]):
        _check_node_record(rec, f"{path}: node {i}")
        aspect = None
        if rec["aspect"] is not None:
            cls = aspect_types.get(rec["aspect"]) if isinstance(rec["aspect"], str) else None
            if cls is None:
                raise ATGFileError(f"{path}: node {i} has unknown aspect type {rec['aspect']!r} (expected one of "
                                   f"{sorted(aspect_types)})")
            aspect = _build(cls, group(f"n{i}.aspect.", "Aspect", f"{path}: node {i} aspect"), f"{path}: node {i} aspect")
        thumb = None
        if rec["thumbnail"]:
            key = f"n{i}.thumbnail"
            if key not in data:
                raise ATGFileError(f"{path}: node {i} says it has a thumbnail, but the file has no array {key!r}")
            thumb = _check_thumbnail(data[key], f"{path}: node {i}")
            used.add(key)
        g.nodes.append(Node(aspect, rec["atg_id"], rec["cluster_id"], rec["name"], thumb, rec["eps_radius"],
                            rec["roa_radius"], rec["background"]))
    n, n_edges = len(g.nodes), len(header["edges"])
    for i, rec in enumerate(header["edges"]):
        _check_edge_record(rec, f"{path}: edge {i}")
        cls = _ACTION_TYPES.get(rec["action"]) if isinstance(rec["action"], str) else None
        if cls is None:
            raise ATGFileError(f"{path}: edge {i} has unknown action type {rec['action']!r} (expected one of "
                               f"{sorted(_ACTION_TYPES)})")
        if not (_is_int(rec["src"]) and _is_int(rec["dst"]) and 0 <= rec["src"] < n and 0 <= rec["dst"] < n):
            raise ATGFileError(f"{path}: edge {i} joins nodes {rec['src']!r} -> {rec['dst']!r} outside [0, {n})")
        pair = rec["pair"]
        if not (_is_int(pair) and (pair == -1 or (0 <= pair < n_edges and pair != i))):
            raise ATGFileError(f"{path}: edge {i} has a_VV partner edge pair={pair!r}: expected -1 or another edge "
                               f"id in [0, {n_edges})")
        action = _build(cls, group(f"e{i}.action.", rec["action"], f"{path}: edge {i} action"),
                        f"{path}: edge {i} action")
        g.edges.append(Edge(rec["src"], rec["dst"], action, rec["name"], rec["cost"], pair))
    unused = sorted(set(data) - used)
    if unused:
        raise ATGFileError(f"{path}: arrays {unused[:5]} belong to no node or edge")
    for i, e in enumerate(g.edges):
        if (e.kind == KIND_VV) != (e.pair >= 0):
            raise ATGFileError(f"{path}: edge {i} is {'an' if e.kind == KIND_VV else 'not an'} a_VV edge but has "
                               f"pair={e.pair} (a_VV edges, and only they, name their partner)")
        if e.pair >= 0:
            p = g.edges[e.pair]
            if p.pair != i or p.dst != e.dst or p.kind != KIND_VV:
                raise ATGFileError(f"{path}: edge {i} names edge {e.pair} as its a_VV partner, but edge {e.pair} "
                                   f"has pair={p.pair}, dst={p.dst} (expected pair={i}, dst={e.dst}, both a_VV)")
    equivalences = []
    for k, p in enumerate(header["equivalences"]):
        if not (isinstance(p, list) and len(p) == 2 and all(_is_int(x) and 0 <= x < n for x in p) and p[0] != p[1]):
            raise ATGFileError(f"{path}: equivalence {k} is {p!r}: expected two different node ids in [0, {n})")
        equivalences.append(tuple(p))
    if len({frozenset(p) for p in equivalences}) != len(equivalences):
        raise ATGFileError(f"{path}: the equivalences list a pair twice")
    g.equivalences = equivalences
    return g


# ------------------------------------------------------------------------------------------------ export
def _esc(s: str) -> str:
    return str(s).replace("\\", "\\\\").replace('"', '\\"')


def to_dot(atg: ATG) -> str:
    """Graphviz DOT text: one cluster subgraph per ATG, edges labelled with the action type, equivalence links
    dashed and undirected."""
    from atgjax.actions.types import kind_name

    lines = [f'digraph "{_esc(atg.name)}" {{', "  rankdir=LR;", "  node [shape=box];"]
    for aid in atg.atg_ids():
        lines.append(f'  subgraph "cluster_atg{aid}" {{ label="ATG {aid}";')
        for i in atg.nodes_of(aid):
            n = atg.nodes[i]
            style = ' style="dashed"' if n.background else ""
            lines.append(f'    n{i} [label="{_esc(n.name)}"{style}];')
        lines.append("  }")
    for i, e in enumerate(atg.edges):
        lines.append(f'  n{e.src} -> n{e.dst} [label="{kind_name(e.kind)}" id="e{i}"];')
    for a, b in atg.equivalences:
        lines.append(f'  n{a} -> n{b} [dir=none style=dashed label="≡"];')
    lines.append("}")
    return "\n".join(lines) + "\n"


def to_graphml(atg: ATG) -> str:
    """GraphML text (networkx), node attributes atg_id / cluster_id / name, edge attributes kind / cost."""
    import networkx as nx

    g = atg.to_networkx(include_equivalences=True)
    for _, _, d in g.edges(data=True):
        d.pop("pair", None)
    return "\n".join(nx.generate_graphml(g)) + "\n"


def export(atg: ATG, path: str | os.PathLike) -> Path:
    """Write `.dot`/`.gv` or `.graphml` atomically (chosen by the extension)."""
    path = Path(path)
    if path.suffix in (".dot", ".gv"):
        return atomic_write_text(path, to_dot(atg))
    if path.suffix == ".graphml":
        return atomic_write_text(path, to_graphml(atg))
    raise ValueError(f"path: expected a .dot, .gv or .graphml file, got {path.name!r}")
