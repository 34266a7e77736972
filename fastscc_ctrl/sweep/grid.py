"""Sweep grids: ``KEY=V1,V2,...`` specifications, their checking, and what identifies a run.

A grid is the Cartesian product of the values given for each key; every point runs once per
seed. Keys are those of the target's configuration dict (``section.key`` inside nested
tables) plus ``seed``. Each value is parsed with the type of the key's value in the base
configuration (integer, number, true/false, text; a tuple's elements separated by ``/``), and
every point's configuration is built, and so validated, by the target before any task starts.

A run is identified by a hash of its target, its whole configuration (not just the swept
keys, so an edited CONFIG.toml changes the points it touches), its seed and the package
version: a sweep re-run into the same folder skips exactly the runs whose results would be
the same.
"""

import hashlib
import itertools
import json
import math
from dataclasses import dataclass

__all__ = ["SweepPoint", "parse_grid", "expand_grid", "run_id", "flatten", "cell_value",
           "SEED_KEY"]

#: The grid key that sets the random seed instead of a configuration field.
SEED_KEY = "seed"

_TRUE = ("true", "yes", "on", "1")
_FALSE = ("false", "no", "off", "0")


def flatten(data, prefix=""):
    """Flatten nested dicts to one level with ``outer.inner`` keys.

    Parameters
    ----------
    data : dict
        Nested dicts; other values are leaves.
    prefix : str
        Prepended to every key (used by the recursion).

    Returns
    -------
    dict
        ``{"a.b": leaf, ...}`` in the order of ``data``.
    """
    out = {}
    for key, value in data.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten(value, name + "."))
        else:
            out[name] = value
    return out


def _unflatten_set(data, dotted, value):
    """A copy of nested dict ``data`` with the leaf at ``dotted`` replaced by ``value``."""
    head, _, rest = dotted.partition(".")
    out = dict(data)
    out[head] = _unflatten_set(data[head], rest, value) if rest else value
    return out


def _parse_value(key, text, like):
    """Parse ``text`` as a value of the type of ``like`` (the base configuration's value)."""
    where = f"--grid {key}={text}"
    if isinstance(like, bool):
        low = text.strip().lower()
        if low in _TRUE or low in _FALSE:
            return low in _TRUE
        raise ValueError(f"{where}: expected true or false")
    if isinstance(like, int):
        try:
            return int(text)
        except ValueError:
            raise ValueError(f"{where}: expected an integer") from None
    if isinstance(like, float):
        try:
            value = float(text)
        except ValueError:
            raise ValueError(f"{where}: expected a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{where}: expected a finite number")
        return value
    if isinstance(like, (tuple, list)):
        items = [t for t in text.split("/") if t != ""]
        if not items:
            raise ValueError(f"{where}: expected values separated by '/'")
        element = like[0] if len(like) else 0.0
        return tuple(_parse_value(key, t, element) for t in items)
    if like is None:  # an optional field left unset: take the text as it reads
        for kind in (int, float):
            try:
                return kind(text)
            except ValueError:
                pass
        return None if text.lower() == "none" else text
    return text


def parse_grid(specs, base, seed_values=None):
    """Parse ``KEY=V1,V2,...`` specifications against a base configuration dict.

    Parameters
    ----------
    specs : sequence of str
        One ``KEY=V1,V2,...`` per key.
    base : dict
        The target's base configuration as a (possibly nested) dict.
    seed_values : sequence of int, optional
        Seeds given separately (``--seeds``); a ``seed`` key in ``specs`` then is an error.

    Returns
    -------
    grid : dict
        Key -> tuple of parsed values, in the order given; ``seed`` excluded.
    seeds : tuple of int or None
        The seeds of the ``seed`` key or ``seed_values``; ``None`` if neither was given.

    Raises
    ------
    ValueError
        One line naming the specification: no ``=``, an unknown key (the message lists the
        accepted ones), a key or value given twice, a value of the wrong type.
    """
    fields = flatten(base)
    grid, seeds = {}, None if seed_values is None else tuple(seed_values)
    for spec in specs:
        key, sep, values = spec.partition("=")
        key = key.strip()
        if not sep or not key or not values.strip():
            raise ValueError(f"--grid {spec!r}: expected KEY=V1,V2,...")
        texts = [v.strip() for v in values.split(",")]
        if "" in texts:
            raise ValueError(f"--grid {spec}: empty value")
        if key == SEED_KEY:
            if seeds is not None:
                raise ValueError("--grid seed=...: the seeds are given twice (--seeds or a second "
                                 "seed grid); give one")
            parsed = tuple(_parse_value(key, t, 0) for t in texts)
            if any(s < 0 for s in parsed):
                raise ValueError(f"--grid {spec}: seeds must be integers >= 0")
            seeds = parsed
        elif key not in fields:
            raise ValueError(f"--grid {key}: unknown key; accepted: {', '.join(fields)}, "
                             f"{SEED_KEY}")
        elif key in grid:
            raise ValueError(f"--grid {key}: key given twice; give all its values in one --grid")
        else:
            grid[key] = tuple(_parse_value(key, t, fields[key]) for t in texts)
            parsed = grid[key]
        dup = next((v for i, v in enumerate(parsed) if v in parsed[:i]), None)
        if dup is not None:
            raise ValueError(f"--grid {key}: value {dup} given twice")
    return grid, seeds


@dataclass(frozen=True)
class SweepPoint:
    """One run of a sweep: a grid point and a seed.

    Parameters
    ----------
    run_id : str
        Identity of the run (:func:`run_id`).
    params : dict
        The swept keys and their values at this point.
    seed : int
        Seed of the run.
    config : object
        The target's validated configuration at this point.
    config_dict : dict
        The same as a plain dict.
    """

    run_id: str
    params: dict
    seed: int
    config: object
    config_dict: dict


def run_id(target_name, config_dict, seed, version):
    """Identity of a run: a hash of its target, whole configuration, seed and package version.

    Parameters
    ----------
    target_name : str
    config_dict : dict
        The run's whole configuration (JSON-serialisable).
    seed : int
    version : str
        Package version the run was (or will be) computed with.

    Returns
    -------
    str
        16 hexadecimal digits (the first 64 bits of a SHA-256 of the canonical JSON).
    """
    text = json.dumps({"target": target_name, "config": config_dict, "seed": int(seed),
                       "version": version}, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def expand_grid(target, base_config, grid, seeds, version):
    """All runs of a sweep, each configuration validated by the target.

    Parameters
    ----------
    target : Target
    base_config : object
        The target's base configuration.
    grid : dict
        Key -> values (from :func:`parse_grid`), ``seed`` excluded.
    seeds : sequence of int
        Seeds; every grid point runs once with each.
    version : str
        Package version (part of each run's identity).

    Returns
    -------
    list of SweepPoint
        Grid points in the order given (last key fastest), each for every seed.

    Raises
    ------
    ValueError
        One line naming the first grid point whose configuration the target refuses, with the
        target's own message (the key and its accepted range).
    """
    base = target.to_dict(base_config)
    keys = list(grid)
    points = []
    for values in itertools.product(*(grid[k] for k in keys)):
        params = dict(zip(keys, values))
        data = base
        for k, v in params.items():
            data = _unflatten_set(data, k, list(v) if isinstance(v, tuple) else v)
        try:
            config = target.from_dict(data)
        except (ValueError, TypeError) as exc:
            where = (", ".join(f"{k}={_text(v)}" for k, v in params.items())
                     or "the base configuration")
            raise ValueError(f"--grid {where}: {exc}") from None
        config_dict = _jsonable(target.to_dict(config))
        for seed in seeds:
            points.append(SweepPoint(run_id(target.name, config_dict, seed, version), params,
                                     int(seed), config, config_dict))
    return points


def cell_value(value):
    """A parameter value as the table holds it: a tuple as its grid text (``0.2/1.1``).

    Parameters
    ----------
    value : object
        A parsed grid value (a tuple or list for a tuple field).

    Returns
    -------
    object
        ``value``, or ``"/"``-joined text for a tuple or list.
    """
    return "/".join(map(str, value)) if isinstance(value, (tuple, list)) else value


def _text(value):
    return str(cell_value(value))


def _jsonable(data):
    """A configuration dict as JSON would give it back (tuples -> lists)."""
    return json.loads(json.dumps(data))
