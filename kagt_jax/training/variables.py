"""A model's variables as a flat npz: one array per leaf, keyed ``params/<module path>`` and
``batch_stats/<module path>`` (the committed ``best.npz`` of ``results/runs/``)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from kagt_jax.errors import UserError


def flatten_variables(variables: dict) -> dict:
    """``{'params': {...}, 'batch_stats': {...}}`` -> ``{'params/a/b': array}`` (a
    ``jax.ShapeDtypeStruct`` leaf, of a template, is kept as it is)."""
    out = {}
    for path, leaf in jax.tree_util.tree_leaves_with_path(variables):
        key = "/".join(str(getattr(p, "key", p)) for p in path)
        out[key] = leaf if isinstance(leaf, jax.ShapeDtypeStruct) else np.asarray(leaf)
    return out


def unflatten_variables(flat: dict[str, np.ndarray]) -> dict:
    out: dict = {}
    for key, arr in flat.items():
        node = out
        parts = key.split("/")
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = arr
    return out


def save_variables_npz(path, variables: dict) -> None:
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **flatten_variables(variables))
    tmp.replace(path)


def load_variables_npz(path, like: dict) -> dict:
    """Variables from ``best.npz``, checked leaf by leaf against the structure of ``like``."""
    path = Path(path)
    try:
        with np.load(path) as z:
            flat = {k: z[k] for k in z.files}
    except Exception as e:  # zip/pickle/format errors all mean the same thing to a user
        raise UserError(f"{path}: not a readable npz file ({e})") from e
    want = flatten_variables(like)
    missing = sorted(set(want) - set(flat))
    extra = sorted(set(flat) - set(want))
    if missing or extra:
        raise UserError(f"{path}: does not match the run's model config "
                         f"(missing {missing[:4]}, unexpected {extra[:4]})")
    for k, a in want.items():
        if flat[k].shape != a.shape:
            raise UserError(f"{path}: {k} has shape {flat[k].shape}, the model needs {a.shape}")
        if flat[k].dtype.kind not in "fiu":
            raise UserError(f"{path}: {k} holds {flat[k].dtype} values, expected "
                             "floating-point numbers")
        if not np.all(np.isfinite(flat[k])):
            raise UserError(f"{path}: {k} holds non-finite values")
    return unflatten_variables({k: flat[k].astype(want[k].dtype) for k in want})
