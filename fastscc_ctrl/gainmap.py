"""Gain maps for a real-time computer: FITS, ``.npy`` and JSON, written atomically.

A gain map is one of the per-mode controller files (:mod:`fastscc_ctrl.controller_file`,
whose :func:`~fastscc_ctrl.controller_file.read_controller_file` reads it as controllers):
it carries the core keys TS, DELAY, MODEL, CONTROL (``integrator`` or ``leaky``), MSHAPE,
VERSION and DATE.

FITS layout: the primary HDU holds the gain map in the telemetry's mode layout, with the
loop and estimation parameters in its header (TS, DELAY, MODEL, CONTROL, MSHAPE, NPERSEG,
WINDOW, COMBINE, GMAX, GMIN, MINGM, MINPM, MINIMPR, PSDMETH, NTAPERS, OPTGAIN, NFILLED,
OBJECTIV, POLPATH, NFRAMES, CONSTANT, COMMAND, DATE, VERSION); image extensions LEAK (leaky
controller only), OPTICAL_GAIN (a per-mode optical gain only; OPTGAIN is then its median),
PHASE_MARGIN (deg) and GAIN_MARGIN (linear) of the loop (optical gain x controller gain),
and FLAGS, a bit field per mode:

- bit 0 (1), masked: not controlled by request (``--mask``), gain 0;
- bit 1 (2), low SNR: the optimum of J(g) is the lower gain bound (GMIN);
- bit 2 (4), no signal: a constant or zero series, gain 0;
- bit 3 (8), switched off: control does not lower the measured variance by the fraction
  MINIMPR of its open-loop value, so the gain is 0 (open loop) rather than a tiny floor;
- bit 4 (16), margin-bounded: the optimum is the upper gain bound (GMAX, set by the required
  stability margins or by ``--gain-max``); more gain would reject more, the margins forbid it.

``.npy`` holds the gain map alone (integrator maps only: a leaky map needs its leaks, so
:meth:`GainMap.write` refuses ``.npy`` for it); JSON holds everything as flat lists in C
order plus the mode shape.
"""

import datetime
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from ._version import __version__
from .controller_file import CORE_KEYS, fits_card, format_mode_shape, parse_mode_shape
from .telemetry import FITS_SUFFIXES, load_mode_array

__all__ = ["GainMap", "read_gains", "now_utc", "FLAG_MASKED", "FLAG_LOW_SNR", "FLAG_NO_SIGNAL",
           "FLAG_SWITCHED_OFF", "FLAG_MARGIN_BOUND"]

FLAG_MASKED, FLAG_LOW_SNR, FLAG_NO_SIGNAL, FLAG_SWITCHED_OFF, FLAG_MARGIN_BOUND = 1, 2, 4, 8, 16

_HEADER = {"ts": "TS", "delay": "DELAY", "model": "MODEL", "controller": "CONTROL",
           "nperseg": "NPERSEG", "window": "WINDOW", "combine": "COMBINE", "gain_max": "GMAX",
           "gain_min": "GMIN", "min_gain_margin": "MINGM", "min_phase_margin": "MINPM",
           "min_improvement": "MINIMPR", "psd_method": "PSDMETH", "n_tapers": "NTAPERS",
           "optical_gain": "OPTGAIN", "n_filled": "NFILLED", "objective": "OBJECTIV", "spectrum": "SPECTRUM", "path": "POLPATH",
           "n_frames": "NFRAMES", "constant": "CONSTANT", "command": "COMMAND", "date": "DATE", "version": "VERSION"}
_COMMENTS = {**{card: comment for card, (_, comment) in CORE_KEYS.items()},
             "NPERSEG": "Welch segment length (frames)",
             "WINDOW": "PSD window (Welch) or tapers (multitaper)", "COMBINE": "cos/sin pair PSD combination",
             "GMAX": "upper loop-gain bound", "GMIN": "lower loop-gain bound",
             "MINGM": "required gain margin", "MINPM": "required phase margin (deg)",
             "MINIMPR": "least variance cut for a mode to be on",
             "PSDMETH": "PSD estimator", "NTAPERS": "multitaper: sine tapers",
             "OPTGAIN": "optical gain (median if per mode)",
             "NFILLED": "telemetry samples filled (dropouts)", "OBJECTIV": "what the gains minimise",
             "SPECTRUM": "eq. 2 on the measured PSD or the fitted model",
             "POLPATH": "telemetry path used",
             "NFRAMES": "telemetry frames", "CONSTANT": "constant gain, modes filtered (no search)", "COMMAND": "command that wrote the file"}


@dataclass(frozen=True, eq=False)
class GainMap:
    """A per-mode gain map and what it was made from.

    Parameters
    ----------
    gains : ndarray
        Controller gains in the telemetry's mode layout (0 for masked, silent and switched-off
        modes); the loop gain is ``optical_gain`` x gain.
    leaks : ndarray or None
        Leaks (leaky controller), same layout.
    phase_margin_deg, gain_margin : ndarray
        Margins of each mode's loop (NaN / inf for a zero gain).
    flags : ndarray of uint8
        Bit field (module docstring): FLAG_MASKED, FLAG_LOW_SNR, FLAG_NO_SIGNAL,
        FLAG_SWITCHED_OFF, FLAG_MARGIN_BOUND.
    meta : dict
        ts, delay, model, controller, nperseg, window, combine, gain_max, min_gain_margin,
        min_phase_margin, path, n_frames, date, version (and command, when a command wrote
        the map). :meth:`write` fills in controller, version and date when they are absent.
    diagnostics : dict
        Not written: the PSDs, frequencies and cost data a report draws (may be empty).
    optical_gain : ndarray or None
        Per-mode optical gain (mode layout) when it is not one number (that is in ``meta``).
    """

    gains: np.ndarray
    leaks: np.ndarray = None
    phase_margin_deg: np.ndarray = None
    gain_margin: np.ndarray = None
    flags: np.ndarray = None
    meta: dict = field(default_factory=dict)
    diagnostics: dict = field(default_factory=dict, compare=False, repr=False)
    optical_gain: np.ndarray = None

    def __eq__(self, other):
        """Same arrays (NaN equal to NaN) and the same metadata (a bool; diagnostics ignored)."""
        if not isinstance(other, GainMap):
            return NotImplemented
        names = ("gains", "leaks", "phase_margin_deg", "gain_margin", "flags", "optical_gain")
        for name in names:
            x, y = getattr(self, name), getattr(other, name)
            if (x is None) != (y is None):
                return False
            if x is not None and not (np.shape(x) == np.shape(y)
                                      and np.array_equal(x, y, equal_nan=np.asarray(x).dtype.kind == "f")):
                return False
        return self.meta == other.meta

    __hash__ = None  # mutable arrays inside: not hashable

    @property
    def plant(self):
        """The loop's :class:`~fastscc_ctrl.loop.Plant` (from ``meta``: ts, delay, model)."""
        from .loop import Plant

        missing = [k for k in ("ts", "delay") if k not in self.meta]
        if missing:
            raise ValueError(f"gain map meta lacks {', '.join(missing)}: no plant")
        return Plant(self.meta["ts"], self.meta["delay"], self.meta.get("model", "discrete"))

    @property
    def low_snr(self):
        """Modes whose optimum sits on the lower gain bound."""
        return (self.flags & FLAG_LOW_SNR).astype(bool)

    @property
    def masked(self):
        """Modes not controlled (masked or without signal)."""
        return (self.flags & (FLAG_MASKED | FLAG_NO_SIGNAL)).astype(bool)

    @property
    def switched_off(self):
        """Modes left in open loop because control would not beat it by the margin."""
        return (self.flags & FLAG_SWITCHED_OFF).astype(bool)

    @property
    def margin_bounded(self):
        """Modes whose gain is held by the upper bound (the stability margins)."""
        return (self.flags & FLAG_MARGIN_BOUND).astype(bool)

    @property
    def controlled(self):
        """Modes with a non-zero gain."""
        return np.asarray(self.gains) > 0

    def write(self, path, force=False):
        """Write to ``.fits`` (see module docstring), ``.npy`` or ``.json``, atomically.

        FITS and JSON carry the core keys of every per-mode controller file
        (:data:`fastscc_ctrl.controller_file.CORE_KEYS`; controller, version and date are
        filled in when ``meta`` lacks them). An existing file is kept unless ``force``.

        Parameters
        ----------
        path : str or Path
            Output file; its suffix chooses the format.
        force : bool
            Replace an existing file.

        Returns
        -------
        Path
            The file written.
        """
        path = Path(path)
        name = path.name.lower()
        if name.endswith(FITS_SUFFIXES):
            writer = self._write_fits
        elif name.endswith(".npy"):
            if self.leaks is not None:
                raise ValueError(f"path {path.name!r}: a .npy file holds the gains alone and would "
                                 "drop the leaks of this leaky-integrator map; use .fits or .json")
            writer = self._write_npy
        elif name.endswith(".json"):
            writer = self._write_json
        else:
            raise ValueError(f"path must end in .fits, .npy or .json, got {path.name!r}")
        with atomic_path(path, force) as tmp:
            writer(tmp)
        return path

    def _file_meta(self):
        """``meta`` with the core keys of every controller file: controller, version, date."""
        meta = dict(self.meta)
        kind = "integrator" if self.leaks is None else "leaky"
        if meta.setdefault("controller", kind) != kind:
            raise ValueError(f"meta controller {meta['controller']!r} disagrees with the map "
                             f"({'no leaks' if self.leaks is None else 'leaks'}: {kind!r})")
        meta.setdefault("version", __version__)
        meta.setdefault("date", now_utc())
        return meta

    def _write_npy(self, tmp):
        with open(tmp, "wb") as fh:
            np.save(fh, np.asarray(self.gains, dtype=float))

    def _write_json(self, tmp):
        tmp.write_text(json.dumps({**self._file_meta(), **self.to_dict()}, indent=1))

    def _write_fits(self, tmp):
        from astropy.io import fits

        meta = self._file_meta()
        prim = fits.PrimaryHDU(np.asarray(self.gains, dtype=np.float64))
        for key, card in _HEADER.items():
            if meta.get(key) is not None:
                prim.header[card] = fits_card(meta[key], _COMMENTS[card])
            if card == "CONTROL" and np.ndim(self.gains):
                prim.header["MSHAPE"] = (format_mode_shape(np.shape(self.gains)), _COMMENTS["MSHAPE"])
        prim.header["BUNIT"] = ("", "loop gain (dimensionless)")
        hdus = [prim]
        if self.leaks is not None:
            hdus.append(fits.ImageHDU(np.asarray(self.leaks, dtype=np.float64), name="LEAK"))
        if self.optical_gain is not None:
            hdus.append(fits.ImageHDU(np.asarray(self.optical_gain, dtype=np.float64), name="OPTICAL_GAIN"))
        for data, name in ((self.phase_margin_deg, "PHASE_MARGIN"), (self.gain_margin, "GAIN_MARGIN")):
            if data is not None:
                hdus.append(fits.ImageHDU(np.asarray(data, dtype=np.float64), name=name))
        hdus.append(fits.ImageHDU(np.asarray(self.flags, dtype=np.uint8), name="FLAGS"))
        fits.HDUList(hdus).writeto(tmp, overwrite=True)

    def to_dict(self):
        """Everything written to JSON: meta plus flat C-order lists and the mode shape.

        The file adds the core keys that ``meta`` lacks (controller, version, date).

        Returns
        -------
        dict
            ``meta``, ``mode_shape`` and the per-mode arrays as lists (NaN/inf as None).
        """

        def flat(a):
            if a is None:
                return None
            return [None if not np.isfinite(v) else float(v) for v in np.asarray(a, float).ravel()]

        return {**self.meta, "mode_shape": list(np.shape(self.gains)),
                "gains": flat(self.gains), "leaks": flat(self.leaks),
                "phase_margin_deg": flat(self.phase_margin_deg),
                "gain_margin": flat(self.gain_margin),
                "optical_gain_map": flat(self.optical_gain),
                "flags": np.asarray(self.flags).ravel().astype(int).tolist()}

    @classmethod
    def read(cls, path):
        """Read a gain map written by :meth:`write` (FITS or JSON; ``.npy`` gives gains only).

        Parameters
        ----------
        path : str or Path
            A ``.fits``, ``.json``, ``.npy`` or ``.npz`` gain map.

        Returns
        -------
        GainMap
            Without ``diagnostics``.
        """
        path = Path(path)
        name = path.name.lower()
        if name.endswith(FITS_SUFFIXES):
            from astropy.io import fits

            with fits.open(path) as hdul:
                hdr = hdul[0].header
                if hdul[0].data is None and "CONTROLLERS" in [h.name for h in hdul]:
                    raise ValueError(f"{path}: synthesised controllers (a CONTROLLERS table), not a "
                                     "gain map; read it with fastscc_ctrl.controller_file.read_controller_file")
                meta = {k: hdr[c] for k, c in _HEADER.items() if c in hdr}
                ext = {h.name: np.array(h.data) for h in hdul[1:]}
                gains = np.array(hdul[0].data)
                if "MSHAPE" in hdr and parse_mode_shape(hdr["MSHAPE"]) != gains.shape:
                    raise ValueError(f"{path}: MSHAPE {hdr['MSHAPE']!r} disagrees with the gain "
                                     f"image's shape {gains.shape}")
            return cls(gains, ext.get("LEAK"), ext.get("PHASE_MARGIN"), ext.get("GAIN_MARGIN"),
                       ext.get("FLAGS"), meta, optical_gain=ext.get("OPTICAL_GAIN"))
        if name.endswith(".json"):
            d = json.loads(path.read_text())
            if "modes" in d and "gains" not in d:
                raise ValueError(f"{path}: synthesised controllers ('modes'), not a gain map; read it "
                                 "with fastscc_ctrl.controller_file.read_controller_file")
            shape = tuple(d.pop("mode_shape"))

            def arr(key, dtype=float):
                v = d.pop(key)
                return None if v is None else np.array(
                    [np.nan if x is None else x for x in v], dtype=dtype).reshape(shape)

            gains, leaks, pm, gm = (arr(k) for k in ("gains", "leaks", "phase_margin_deg", "gain_margin"))
            flags = arr("flags", np.uint8)
            og = arr("optical_gain_map") if "optical_gain_map" in d else None
            gm = None if gm is None else np.where(np.isnan(gm), np.inf, gm)
            return cls(gains, leaks, pm, gm, flags, d, optical_gain=og)
        gains = load_mode_array(path, "gains")
        return cls(gains, flags=np.zeros(gains.shape, np.uint8))


def read_gains(path):
    """Gains and leaks (None unless stored) of a gain-map file (.fits, .json, .npy, .npz).

    Parameters
    ----------
    path : str or Path
        The gain-map file.

    Returns
    -------
    gains : ndarray
        Per-mode gains (float64, mode layout).
    leaks : ndarray or None
        Per-mode leaks of a leaky map.
    """
    gm = GainMap.read(path)
    return np.asarray(gm.gains, dtype=float), gm.leaks


def now_utc():
    """ISO-8601 UTC time stamp for the DATE keyword.

    Returns
    -------
    str
        ``YYYY-MM-DDThh:mm:ss``.
    """
    return datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%dT%H:%M:%S")


