"""Exact restart of ``jaxves.simulate``: the whole integrator state after every chunk, in one file.

A checkpoint (``.npz``, written atomically after every chunk) holds everything the next
chunk reads: the integrator ``State`` (current and previous shape, TMP and pore density,
the tension, the previous step size, the reference area and volume, the status), the
step ``History`` of the multistep scheme, the index of the next chunk and the record of the
steps and frames so far. ``simulate(..., checkpoint=PATH)`` writes it and, when PATH exists,
continues from it: the same compiled chunks on the same inputs, so an interrupted run resumed
is bitwise identical to an uninterrupted one. A ``fingerprint`` of every input that
determines the result (the step schedule, the initial shape, the physics, the numerics,
the frame times and the chunking) refuses a checkpoint of another run.
"""
from __future__ import annotations

import dataclasses
import hashlib
import os
import zipfile

import jax
import numpy as np

from ._atomic import replace_atomically

__all__ = ["fingerprint", "settings", "save", "load"]

#: value of the ``format`` entry of a checkpoint file
FORMAT = "jaxves-checkpoint-1"


def fingerprint(*parts) -> str:
    """SHA-256 of the inputs of a run: the leaves of arrays and pytrees by their bytes, their structure
    (static fields included) and the rest by repr."""
    digest = hashlib.sha256()
    for part in parts:
        digest.update(repr(jax.tree.structure(part)).encode())
        for leaf in jax.tree.leaves(part):
            array = np.asarray(leaf)
            if array.dtype.kind in "biuf":
                digest.update(str(array.dtype).encode() + str(array.shape).encode() + array.tobytes())
            else:
                digest.update(repr(leaf).encode())
        digest.update(b"|")
    return digest.hexdigest()


def settings(module) -> tuple:
    """The fields of a settings module (e.g. jaxves.Numerics) as (name, value) with numbers as float64,
    so that 0.05 read from a file and the default 0.05, or 1 and 1.0, give one fingerprint."""
    def canonical(value):
        is_number = isinstance(value, (int, float, np.number)) and not isinstance(value, (bool, np.bool_))
        return np.float64(value) if is_number else repr(value)
    return tuple((f.name, canonical(getattr(module, f.name))) for f in dataclasses.fields(module))


def save(path, key: str, next_chunk: int, carry, record: dict) -> None:
    """Write the checkpoint ``path`` atomically: the run's fingerprint ``key``, the chunk to run next,
    the leaves of ``carry`` (the (State, History) pytree) and the record {name: array}."""
    leaves = {f"carry_{i}": np.asarray(leaf) for i, leaf in enumerate(jax.tree.leaves(carry))}
    recorded = {f"record_{name}": np.asarray(value) for name, value in record.items()}

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, format=FORMAT, key=key, next_chunk=next_chunk, **leaves, **recorded)

    replace_atomically(path, write)


def load(path, key: str, carry_like):
    """(next chunk, carry, record) of the checkpoint ``path``, with the carry rebuilt on the structure of
    ``carry_like``; ValueError if the file is not a checkpoint of the run with fingerprint ``key``."""
    try:
        data = np.load(os.fspath(path))
    except (OSError, ValueError, zipfile.BadZipFile):
        data = {}
    if not hasattr(data, "files") or "format" not in data.files or str(data["format"]) != FORMAT:
        raise ValueError(f"checkpoint {os.fspath(path)!r} is not a jaxves checkpoint")
    with data:
        if str(data["key"]) != key:
            raise ValueError(f"checkpoint {os.fspath(path)!r} belongs to a different run (other inputs, "
                             "numerics or chunking): remove it to start again")
        like, treedef = jax.tree.flatten(carry_like)
        leaves = [data[f"carry_{i}"] for i in range(len(like))]
        for old, new in zip(like, leaves):
            if np.shape(old) != new.shape or np.asarray(old).dtype != new.dtype:
                raise ValueError(f"checkpoint {os.fspath(path)!r} does not match the run's state")
        record = {name[len("record_"):]: data[name] for name in data.files if name.startswith("record_")}
        return int(data["next_chunk"]), jax.tree.unflatten(treedef, [jax.numpy.asarray(x) for x in leaves]), record
