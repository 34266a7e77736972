"""Per-mode controller files: one reader for gain maps and synthesised controllers.

Two writers make files of one controller per mode: :meth:`fastscc_ctrl.gainmap.GainMap.write`
(integrator and leaky-integrator gain maps: FITS, JSON or ``.npy``; ``fastscc-ctrl gains``)
and :meth:`fastscc_ctrl.synthesis.SynthesisResult.write` (any C(z) = B(z^-1)/A(z^-1): a FITS
binary table CONTROLLERS or JSON; ``fastscc-ctrl synthesize``). Both write the same core
keys, :data:`CORE_KEYS`: TS, DELAY, MODEL, CONTROL (``integrator``, ``leaky`` or
``filter``), MSHAPE (the mode layout, C order, e.g. ``32,16``), VERSION and DATE, in the
primary FITS header (and, for a CONTROLLERS table, in its header too) or as the lower-case
JSON keys ``ts``, ``delay``, ``model``, ``controller``, ``mode_shape``, ``version``,
``date``. :func:`read_controller_file` reads any of these files, also those written before
the core keys existed (``reports/``), and gives a :class:`ControllerFile`: the controllers
in the file's mode layout, the plant of its header, the per-mode flags and the provenance.

The gains of a gain map are controller gains, as stored; an optical gain G recorded in the
map (OPTGAIN, OPTICAL_GAIN) stays in ``meta``: the loop gain is G x g.

This module holds the format (keys, table columns); :mod:`fastscc_ctrl.gainmap` and
:mod:`fastscc_ctrl.synthesis` write it.
"""

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .controllers import FilterController, Integrator, LeakyIntegrator, LinearController
from .loop import DEFAULT_MODEL, LoopModel, Plant

__all__ = [
    "ControllerFile",
    "read_controller_file",
    "CORE_KEYS",
    "CONTROL_KINDS",
    "FILTER_KEYS",
    "PROVENANCE_KEYS",
    "TABLE_COLUMNS",
    "SUFFIXES",
    "core_cards",
    "fits_card",
    "format_mode_shape",
    "parse_mode_shape",
]

#: What CONTROL names: C(z) = g/(1 - z^-1), g/(1 - l z^-1), or any B(z^-1)/A(z^-1).
CONTROL_KINDS = ("integrator", "leaky", "filter")

#: The core header keywords of every per-mode controller file: keyword -> (meta / JSON key,
#: meaning). A keyword is written when its value is known (TS, DELAY and MODEL of a gain map
#: made from bare gains are not).
CORE_KEYS = {
    "TS": ("ts", "frame period (s)"),
    "DELAY": ("delay", "loop delay (s)"),
    "MODEL": ("model", "loop model: discrete or hybrid"),
    "CONTROL": ("controller", "integrator, leaky or filter"),
    "MSHAPE": ("mode_shape", "mode layout (C order)"),
    "VERSION": ("version", "fastscc_ctrl version"),
    "DATE": ("date", "UTC creation time"),
}

#: Header keywords of synthesised controllers (the CONTROLLERS table) beyond the core.
FILTER_KEYS = {
    "ORDER": ("order", "Youla FIR taps"),
    "OBJECTIV": ("objective", "frame (paper eq. 2) or science"),
    "MINMM": ("min_modulus_margin", "required modulus margin"),
    "MAXHN": ("max_noise_gain", "bound on |H_n| (0: none)"),
    "NCONSTR": ("n_constraint", "constraint grid points on [0, f_n]"),
}

#: Provenance keywords a writer adds when it knows them (the commands do).
PROVENANCE_KEYS = {
    "PSDMETH": ("psd_method", "PSD estimator"),
    "NPERSEG": ("nperseg", "Welch segment length (frames)"),
    "NTAPERS": ("n_tapers", "multitaper: sine tapers"),
    "COMMAND": ("command", "command that wrote the file"),
}

#: Columns of the CONTROLLERS table (one row per mode, C order of the mode layout).
TABLE_COLUMNS = {"B": "numerator b of C(z), ascending powers of z^-1",
                 "A": "denominator a of C(z), ascending powers of z^-1",
                 "PRED_COST": "predicted cost of the written (b, a)",
                 "INT_GAIN": "optimal integrator gain (same modulus margin)",
                 "INT_COST": "its predicted cost",
                 "LEAKY_GAIN": "optimal leaky integrator gain", "LEAKY_LEAK": "its leak",
                 "LEAKY_COST": "its predicted cost",
                 "MOD_MARGIN": "modulus margin of the written (b, a), discrete model",
                 "FALLBACK": "true: the mode keeps its integrator (or C = 0 without signal)",
                 "METHOD": "integrator, lqg, youla or off (synthesize --method)",
                 "LIMIT": "limit of any causal controller on the fitted model",
                 "MODEL_COST": "frame residual of (b, a) on the fitted model",
                 "MODEL_SE": "its standard error"}

#: File names :func:`read_controller_file` reads (FITS, possibly gzipped; JSON; numpy).
SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz", ".fts.gz", ".json", ".npy", ".npz")


def format_mode_shape(shape):
    """The MSHAPE text of a mode layout: ``(32, 16)`` -> ``"32,16"``.

    Parameters
    ----------
    shape : tuple of int

    Returns
    -------
    str
    """
    return ",".join(str(int(k)) for k in shape)


def parse_mode_shape(text):
    """The mode layout of an MSHAPE text: ``"32,16"`` -> ``(32, 16)``.

    Parameters
    ----------
    text : str

    Returns
    -------
    tuple of int

    Raises
    ------
    ValueError
        If the text is not positive integers separated by commas.
    """
    try:
        shape = tuple(int(k) for k in str(text).split(","))
    except ValueError:
        raise ValueError(f"MSHAPE must be positive integers separated by commas, got {text!r}") from None
    if not shape or min(shape) < 1:
        raise ValueError(f"MSHAPE must be positive integers separated by commas, got {text!r}")
    return shape


def fits_card(value, comment):
    """A header card's (value, comment) that FITS can hold without a warning.

    A text becomes ASCII (other characters as escapes), and its comment is dropped where the
    two would not fit one 80-character card (a text over 68 characters goes on CONTINUE cards,
    with the comment on the last).

    Parameters
    ----------
    value : str, float, int or bool
    comment : str

    Returns
    -------
    tuple
        ``(value, comment)``.
    """
    if not isinstance(value, str):
        return value, comment
    value = value.encode("ascii", "backslashreplace").decode("ascii")
    quoted = len(value.replace("'", "''")) + 2
    if quoted <= 70 and 10 + max(quoted, 10) + 3 + len(comment) > 80:
        comment = ""
    return value, comment


def core_cards(meta, keys=CORE_KEYS):
    """FITS header cards of the keys known in ``meta``.

    Parameters
    ----------
    meta : dict
        Lower-case keys (``ts``, ``delay``, ``model``, ``controller``, ``mode_shape``,
        ``version``, ``date``, or those of ``keys``); a key that is absent or None is left out.
    keys : dict
        Keyword -> (meta key, meaning), default :data:`CORE_KEYS`.

    Returns
    -------
    list of tuple
        ``(keyword, value, comment)`` in the order of ``keys``.
    """
    cards = []
    for card, (key, comment) in keys.items():
        value = meta.get(key)
        if value is None:
            continue
        if key == "mode_shape":
            value = format_mode_shape(value)
        elif key == "controller" and value not in CONTROL_KINDS:
            raise ValueError(f"controller must be one of {CONTROL_KINDS}, got {value!r}")
        cards.append((card, *fits_card(value, comment)))
    return cards


def _meta_equal(x, y):
    if x.keys() != y.keys():
        return False
    for k, v in x.items():
        w = y[k]
        if isinstance(v, np.ndarray) or isinstance(w, np.ndarray):
            if not (np.shape(v) == np.shape(w) and np.array_equal(v, w, equal_nan=True)):
                return False
        elif v != w:
            return False
    return True


@dataclass(frozen=True, eq=False)
class ControllerFile:
    """What a per-mode controller file holds (:func:`read_controller_file`).

    Parameters
    ----------
    controller : LinearController
        One controller per mode, in the file's mode layout: an
        :class:`~fastscc_ctrl.controllers.Integrator` or
        :class:`~fastscc_ctrl.controllers.LeakyIntegrator` of the stored (controller) gains
        for a gain map, a :class:`~fastscc_ctrl.controllers.FilterController` for synthesised
        controllers.
    plant : Plant or None
        From the file's TS, DELAY and MODEL (the default model without MODEL); None when the
        file has no TS and DELAY (a bare ``.npy`` gain map).
    flags : ndarray
        Per mode, in the mode layout: the FLAGS bit field of a gain map (uint8,
        ``fastscc_ctrl.gainmap.FLAG_*``; zeros for a bare ``.npy``), or FALLBACK of
        synthesised controllers (bool: the mode kept its integrator, or C = 0 without signal).
    meta : dict
        ``controller`` (CONTROL), ``mode_shape``, ``format`` (``"fits"``, ``"json"``,
        ``"npy"`` or ``"npz"``), and what the file records of ``ts``, ``delay``,
        ``model``, ``version``, ``date``, ``objective``, ``psd_method``, ``nperseg``,
        ``n_tapers``, ``command``; a gain map's other header values
        (:class:`~fastscc_ctrl.gainmap.GainMap` ``meta``: ``optical_gain``, ``gain_max``,
        ..., and ``optical_gain_map`` for a per-mode optical gain); synthesised
        controllers' ``order``, ``min_modulus_margin``, ``max_noise_gain``,
        ``n_constraint``.
    path : Path, optional
        The file read (named in messages; not compared by ``==``).
    """

    controller: LinearController
    plant: Plant = None
    flags: np.ndarray = None
    meta: dict = None
    path: Path = None

    def __post_init__(self):
        if not isinstance(self.controller, LinearController):
            raise ValueError(f"controller must be a LinearController, got {type(self.controller).__name__}")
        if self.plant is not None and not isinstance(self.plant, Plant):
            raise ValueError(f"plant must be a Plant or None, got {type(self.plant).__name__}")
        flags = np.zeros(self.controller.shape, np.uint8) if self.flags is None else np.asarray(self.flags)
        if flags.shape != self.controller.shape:
            raise ValueError(f"flags have shape {flags.shape}, expected the mode layout {self.controller.shape}")
        object.__setattr__(self, "flags", flags)
        meta = dict(self.meta or {})
        kind = _kind_of(self.controller)
        if meta.setdefault("controller", kind) != kind:
            raise ValueError(f"meta controller {meta['controller']!r} disagrees with the "
                             f"{type(self.controller).__name__} ({kind!r})")
        meta.setdefault("mode_shape", tuple(self.controller.shape))
        object.__setattr__(self, "meta", meta)
        if self.path is not None:
            object.__setattr__(self, "path", Path(self.path))

    def __eq__(self, other):
        """Same controllers, plant, flags and meta (a bool; the path is not compared)."""
        if not isinstance(other, ControllerFile):
            return NotImplemented
        return (type(self.controller) is type(other.controller)
                and bool(self.controller == other.controller) and self.plant == other.plant
                and self.flags.dtype == other.flags.dtype
                and np.array_equal(self.flags, other.flags) and _meta_equal(self.meta, other.meta))

    __hash__ = None  # arrays inside: not hashable

    @property
    def control(self):
        """CONTROL: ``"integrator"``, ``"leaky"`` or ``"filter"``."""
        return self.meta["controller"]

    @property
    def mode_shape(self):
        """The mode layout (shape of the controllers)."""
        return tuple(self.controller.shape)

    @property
    def controlled(self):
        """Modes with feedback (a non-zero numerator), in the mode layout."""
        return ~self.controller.is_zero()

    def loop(self, plant=None):
        """The :class:`~fastscc_ctrl.loop.LoopModel` of every mode.

        Parameters
        ----------
        plant : Plant, optional
            Instead of the file's plant (another delay or model, or a file without TS and
            DELAY).

        Returns
        -------
        LoopModel
            Its controller has the file's mode layout.

        Raises
        ------
        ValueError
            Without ``plant`` when the file records no TS and DELAY.
        """
        plant = self.plant if plant is None else plant
        if plant is None:
            raise ValueError(f"{self.path or 'the controller file'}: records no frame period "
                             "and delay (TS, DELAY): give a plant")
        return LoopModel(plant, self.controller)


def _kind_of(controller):
    if isinstance(controller, Integrator):
        return "integrator"
    if isinstance(controller, LeakyIntegrator):
        return "leaky"
    return "filter"


def _plant(meta, path):
    if meta.get("ts") is None or meta.get("delay") is None:
        return None
    try:
        return Plant(meta["ts"], meta["delay"], meta.get("model") or DEFAULT_MODEL)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None


def _clean(meta):
    return {k: v for k, v in meta.items() if v is not None}


def read_controller_file(path):
    """Read any per-mode controller file: a gain map or synthesised controllers.

    Parameters
    ----------
    path : str or Path
        A gain map (``.fits``, ``.json``, ``.npy``, ``.npz``; :mod:`fastscc_ctrl.gainmap`) or
        the controllers of ``fastscc-ctrl synthesize`` (``.fits`` with a CONTROLLERS table,
        ``.json`` with ``modes``), also files written before the core keys existed.

    Returns
    -------
    ControllerFile
        The controllers in the file's mode layout, its plant (or None), flags and meta.

    Raises
    ------
    ValueError
        An unknown suffix, or a file that is none of these (the message starts with the path).
    FileNotFoundError
        No such file.

    Examples
    --------
    >>> import pathlib, tempfile
    >>> import numpy as np
    >>> from fastscc_ctrl.gainmap import GainMap
    >>> gm = GainMap(np.array([[0.5, 0.0]]), flags=np.zeros((1, 2), np.uint8),
    ...              meta={"ts": 0.004, "delay": 0.001})
    >>> with tempfile.TemporaryDirectory() as folder:
    ...     cf = read_controller_file(gm.write(pathlib.Path(folder) / "g.json"))
    >>> cf.control, cf.mode_shape, cf.plant
    ('integrator', (1, 2), Plant(ts=0.004, delay=0.001, model='discrete'))
    """
    path = Path(path)
    name = path.name.lower()
    if not name.endswith(SUFFIXES):
        raise ValueError(f"{path}: a per-mode controller file is a gain map (.fits, .json, .npy, "
                         f".npz) or synthesised controllers (.fits, .json), got {path.suffix or path.name!r}")
    if path.is_dir():
        raise ValueError(f"{path} is a folder, not a file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    try:
        if name.endswith(".json"):
            try:
                d = json.loads(path.read_text())
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise ValueError(f"{path}: not valid JSON ({exc})") from None
            if not isinstance(d, dict):
                raise ValueError(f"{path}: not a gain map or controllers file (no JSON object)")
            if "modes" in d:
                return _filter_from_json(d, path)
            if "gains" in d:
                return _gain_map(path, "json")
            raise ValueError(f"{path}: not a gain map ('gains') or synthesised controllers ('modes')")
        if name.endswith((".npy", ".npz")):
            return _gain_map(path, name.rsplit(".", 1)[-1])
        from astropy.io import fits

        with fits.open(path) as hdul:
            names = [h.name for h in hdul]
            if "CONTROLLERS" in names or hdul[0].header.get("CONTROL") == "filter":
                return _filter_from_fits(hdul, path)
            if hdul[0].data is None:
                raise ValueError(f"{path}: not a gain map (no image in the primary HDU) or "
                                 "synthesised controllers (no CONTROLLERS table)")
        return _gain_map(path, "fits")
    except (KeyError, IndexError, TypeError) as exc:
        raise ValueError(f"{path}: not a complete gain map or controllers file (missing or bad "
                         f"{exc})") from None


def _gain_map(path, fmt):
    """A gain map through :meth:`GainMap.read` (gainmap imports this module: a late import)."""
    from .gainmap import GainMap

    gm = GainMap.read(path)
    gains = np.asarray(gm.gains, dtype=float)
    if gains.ndim == 0 or gains.size == 0:
        raise ValueError(f"{path}: the gain map holds no modes")
    kind = gm.meta.get("controller")
    if kind not in (None, "integrator", "leaky"):
        raise ValueError(f"{path}: CONTROL = {kind!r} in a gain map (integrator or leaky expected)")
    if kind == "leaky" and gm.leaks is None:
        raise ValueError(f"{path}: CONTROL = 'leaky' but the map has no LEAK")
    try:
        ctrl = Integrator(gains) if gm.leaks is None else LeakyIntegrator(gains, np.asarray(gm.leaks, float))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    flags = np.zeros(gains.shape, np.uint8) if gm.flags is None else np.asarray(gm.flags, np.uint8)
    if flags.shape != gains.shape:
        raise ValueError(f"{path}: FLAGS have shape {flags.shape}, the gains {gains.shape}")
    meta = dict(gm.meta, controller=_kind_of(ctrl), mode_shape=gains.shape, format=fmt)
    if gm.optical_gain is not None:
        meta["optical_gain_map"] = np.asarray(gm.optical_gain, dtype=float)
    return ControllerFile(ctrl, _plant(meta, path), flags, meta, path)


def _filter(b, a, fallback, shape, meta, path):
    n = b.shape[0]
    if int(np.prod(shape)) != n or a.shape[0] != n or np.size(fallback) != n:
        raise ValueError(f"{path}: {n} controllers do not fill the mode layout {shape}")
    if (meta.get("controller") or "filter") != "filter":
        raise ValueError(f"{path}: CONTROL = {meta['controller']!r} beside a table of (b, a) "
                         "(filter expected)")
    try:
        ctrl = FilterController(b.reshape(shape + b.shape[-1:]), a.reshape(shape + a.shape[-1:]))
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}") from None
    meta = _clean(dict(meta, controller="filter", mode_shape=shape))
    return ControllerFile(ctrl, _plant(meta, path), np.asarray(fallback, bool).reshape(shape), meta, path)


def _filter_from_json(d, path):
    modes = d["modes"]
    b = np.array([m["b"] for m in modes], dtype=float)
    a = np.array([m["a"] for m in modes], dtype=float)
    if b.ndim != 2 or a.ndim != 2:
        raise ValueError(f"{path}: every mode needs lists b and a of one length")
    spec = d.get("spec", {})
    shape = tuple(int(k) for k in d.get("mode_shape", [len(modes)]))
    meta = {"ts": d.get("ts"), "delay": d.get("delay"), "model": d.get("model", DEFAULT_MODEL),
            "controller": d.get("controller", "filter"), "version": d.get("version"),
            "date": d.get("date"), "order": d.get("order", spec.get("order")),
            "objective": spec.get("objective"), "min_modulus_margin": spec.get("min_modulus_margin"),
            "max_noise_gain": spec.get("max_noise_gain"), "n_constraint": spec.get("n_constraint"),
            "format": "json"}
    meta.update({key: d.get(key) for key, _ in PROVENANCE_KEYS.values()})
    return _filter(b, a, [bool(m.get("fallback", False)) for m in modes], shape, meta, path)


def _filter_from_fits(hdul, path):
    if "CONTROLLERS" not in [h.name for h in hdul]:
        raise ValueError(f"{path}: CONTROL = 'filter' but no CONTROLLERS table")
    t = hdul["CONTROLLERS"]
    h = {**hdul[0].header, **t.header}  # the table's header wins (where older files keep them)
    data = t.data
    n = 0 if data is None else len(data)
    if n == 0:
        raise ValueError(f"{path}: the CONTROLLERS table has no rows")
    b = np.array(data["B"], dtype=float).reshape(n, -1)
    a = np.array(data["A"], dtype=float).reshape(n, -1)
    cols = [c.name for c in t.columns]
    fallback = np.array(data["FALLBACK"], bool) if "FALLBACK" in cols else np.zeros(n, bool)
    shape = parse_mode_shape(h["MSHAPE"]) if "MSHAPE" in h else (n,)
    meta = {key: h.get(card) for card, (key, _) in {**CORE_KEYS, **FILTER_KEYS, **PROVENANCE_KEYS}.items()
            if card != "MSHAPE"}
    meta["model"] = meta["model"] or DEFAULT_MODEL
    if meta["max_noise_gain"] == 0:  # MAXHN 0: no bound
        meta["max_noise_gain"] = None
    meta["format"] = "fits"
    return _filter(b, a, fallback, shape, meta, path)
