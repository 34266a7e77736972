"""Modal telemetry files: ``.npy``, ``.npz`` and FITS, single modes or cosine/sine pairs.

:func:`load_telemetry` reads every format below; :func:`write_telemetry` writes the FITS one.

Layouts (the package's conventions, :doc:`/architecture`): time on axis 0, then the mode layout, ``(n_frames,
n_modes)`` or ``(n_frames, ny, nx)``. A Fourier mode's cosine and sine coefficients share one
gain; they come as the ``cos`` and ``sin`` arrays of an ``.npz`` file.

- ``.npy``: the coefficient array.
- ``.npz``: key ``coeffs`` (optional scalar keys ``ts``, ``delay``, ``gain``), or keys ``cos``
  and ``sin`` of equal shape (same optional keys).
- FITS (``.fits``, ``.fit``, ``.fts``, optionally ``.gz``): the first HDU holding an image;
  optional header keywords TS, DELAY, GAIN. Axis order as numpy reads it (NAXIS1 = x last).
  Cosine/sine pairs: image extensions named COS and SIN of equal shape (TS, DELAY, GAIN in
  the primary header).

``ts`` and ``delay`` are in seconds; ``gain`` is the loop gain while the record was taken
(absent or 0: an open-loop record).
"""

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = ["Telemetry", "load_telemetry", "write_telemetry", "load_mode_array", "FITS_SUFFIXES"]

FITS_SUFFIXES = (".fits", ".fit", ".fts", ".fits.gz", ".fit.gz", ".fts.gz")


@dataclass(frozen=True)
class Telemetry:
    """Modal coefficients read from a file.

    Parameters
    ----------
    coeffs : ndarray or None
        (n_frames, *mode_shape) single-mode series; None for pairs.
    cos, sin : ndarray or None
        (n_frames, *mode_shape) cosine and sine series of Fourier-mode pairs.
    ts, delay, gain : float or None
        Loop parameters stored with the data, if any.
    source : str
        The file read.
    """

    coeffs: np.ndarray = None
    cos: np.ndarray = None
    sin: np.ndarray = None
    ts: float = None
    delay: float = None
    gain: float = None
    source: str = ""

    def plant(self, model="discrete"):
        """The :class:`~fastscc_ctrl.loop.Plant` of the stored frame period and delay.

        Parameters
        ----------
        model : {"discrete", "hybrid"}
            Loop model.

        Returns
        -------
        Plant

        Raises
        ------
        ValueError
            The file stores no frame period or no delay.
        """
        from .loop import Plant

        missing = [k for k in ("ts", "delay") if getattr(self, k) is None]
        if missing:
            raise ValueError(f"{self.source or 'telemetry'}: no {' and no '.join(missing)} stored "
                             "with the data")
        return Plant(self.ts, self.delay, model)

    @property
    def is_pair(self):
        """True for cosine/sine pairs."""
        return self.cos is not None

    @property
    def series(self):
        """The series as one array, or a (cos, sin) tuple for pairs."""
        return (self.cos, self.sin) if self.is_pair else self.coeffs

    @property
    def n_frames(self):
        """Number of frames."""
        return (self.cos if self.is_pair else self.coeffs).shape[0]

    @property
    def mode_shape(self):
        """Shape of the mode layout."""
        return (self.cos if self.is_pair else self.coeffs).shape[1:]


def _scalar(value, name, source):
    if value is None:
        return None
    try:
        return float(np.asarray(value).reshape(()))
    except (TypeError, ValueError):
        raise ValueError(f"{source}: {name} must be a scalar number, got {value!r}") from None


def _is_fits(path):
    name = str(path).lower()
    return name.endswith(FITS_SUFFIXES)


def _read_fits(path):
    from astropy.io import fits

    with fits.open(path, memmap=False) as hdul:
        for hdu in hdul:
            if hdu.data is not None and hdu.is_image:
                header = hdu.header
                data = np.array(hdu.data)
                return data, {k: header.get(k.upper()) for k in ("ts", "delay", "gain")}
    raise ValueError(f"{path}: no image HDU found")


def _read_fits_pair(path):
    """(cos, sin, meta) from the COS and SIN extensions of a FITS file, or None without them."""
    from astropy.io import fits

    with fits.open(path, memmap=False) as hdul:
        names = [h.name for h in hdul]
        if "COS" not in names or "SIN" not in names:
            return None
        header = hdul[0].header
        meta = {k: header.get(k.upper()) for k in ("ts", "delay", "gain")}
        return np.array(hdul["COS"].data), np.array(hdul["SIN"].data), meta


def _readable(reader):
    """Turn a failure to parse a file into one ValueError naming the file."""

    @functools.wraps(reader)
    def wrapped(path, *args):
        try:
            return reader(path, *args)
        except FileNotFoundError:
            raise
        except (ValueError, OSError, EOFError, KeyError, TypeError) as exc:
            if isinstance(exc, ValueError) and str(path) in str(exc):
                raise  # already names the file
            raise ValueError(f"{path}: cannot read it ({exc})") from None

    return wrapped


@_readable
def load_mode_array(path, name="file"):
    """Read a single array (mask, gain map, commands) from ``.npy``, ``.npz`` or FITS.

    An ``.npz`` must hold exactly one array or a key named like ``name``.

    Parameters
    ----------
    path : str or Path
        The file.
    name : str
        What the array is (named in errors; the ``.npz`` key looked for).

    Returns
    -------
    ndarray
        The array.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"{name}: {path} is a folder, not a file")
    if not path.is_file():
        raise FileNotFoundError(f"{name}: no such file: {path}")
    if _is_fits(path):
        return _read_fits(path)[0]
    if path.suffix == ".npy":
        return np.load(path, allow_pickle=False)
    if path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            keys = list(z.keys())
            key = name if name in keys else (keys[0] if len(keys) == 1 else None)
            if key is None:
                raise ValueError(f"{path}: expected one array or key {name!r}, found {keys}")
            return z[key]
    raise ValueError(f"{name}: unsupported file type {path.suffix!r} (use .npy, .npz or .fits)")


def write_telemetry(path, series, plant=None, gain=0.0, force=False):
    """Write telemetry as the FITS file :func:`load_telemetry` reads, atomically.

    Parameters
    ----------
    path : str or Path
        Output ``.fits`` file.
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        The coefficients, time on axis 0; a (cos, sin) tuple is written as the COS and SIN
        image extensions, one array as the primary image.
    plant : Plant, optional
        The loop's frame period and delay, written as TS and DELAY (s).
    gain : float
        The loop gain the record was taken with, GAIN (0: an open-loop record), >= 0.
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
        The file written.
    """
    from astropy.io import fits

    from ._atomic import atomic_path

    path = Path(path)
    if not str(path).lower().endswith(FITS_SUFFIXES):
        raise ValueError(f"path must end in .fits, got {path.name!r}")
    if not (np.isfinite(gain) and gain >= 0):
        raise ValueError(f"gain must be a finite number >= 0, got {gain!r}")
    pair = isinstance(series, tuple)
    if pair and (len(series) != 2 or np.shape(series[0]) != np.shape(series[1])):
        raise ValueError("series must be one array or a (cos, sin) pair of equal shapes")
    primary = fits.PrimaryHDU(None if pair else np.asarray(series))
    if plant is not None:
        primary.header["TS"] = (plant.ts, "frame period (s)")
        primary.header["DELAY"] = (plant.delay, "loop delay (s)")
    primary.header["GAIN"] = (float(gain), "loop gain of the record (0: open loop)")
    hdus = [primary]
    if pair:
        hdus += [fits.ImageHDU(np.asarray(series[0]), name="COS"),
                 fits.ImageHDU(np.asarray(series[1]), name="SIN")]
    with atomic_path(path, force=force) as tmp:
        fits.HDUList(hdus).writeto(tmp)
    return path


@_readable
def load_telemetry(path):
    """Read telemetry (module docstring) and check its layout.

    Parameters
    ----------
    path : str or Path
        A ``.npy``, ``.npz`` or FITS file.

    Returns
    -------
    Telemetry
        The series and the loop parameters stored with them.

    Raises
    ------
    ValueError
        For an unknown format, missing keys, or cos/sin of different shapes.
    """
    path = Path(path)
    if path.is_dir():
        raise ValueError(f"telemetry: {path} is a folder, not a telemetry file")
    if not path.is_file():
        raise FileNotFoundError(f"telemetry: no such file: {path}")
    meta = {}
    pair = _read_fits_pair(path) if _is_fits(path) else None
    if pair is not None:
        arrays, meta = {"cos": pair[0], "sin": pair[1]}, pair[2]
    elif _is_fits(path):
        data, meta = _read_fits(path)
        arrays = {"coeffs": data}
    elif path.suffix == ".npy":
        arrays = {"coeffs": np.load(path, allow_pickle=False)}
    elif path.suffix == ".npz":
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.keys()}
        meta = {k: arrays.pop(k, None) for k in ("ts", "delay", "gain")}
        if "coeffs" not in arrays and not {"cos", "sin"} <= set(arrays):
            raise ValueError(f"{path}: an .npz needs key 'coeffs' or keys 'cos' and 'sin'; "
                             f"found {sorted(arrays)}")
    else:
        raise ValueError(f"telemetry: unsupported file type {path.suffix!r} "
                         "(use .npy, .npz or .fits)")
    meta = {k: _scalar(meta.get(k), k, path) for k in ("ts", "delay", "gain")}
    for key, value in meta.items():
        if value is not None and not (np.isfinite(value) and value >= 0):
            where = f"header keyword {key.upper()}" if _is_fits(path) else f"key {key!r}"
            raise ValueError(f"{path}: {where} = {value:g} must be a finite number >= 0"
                             + (" (0 or absent: an open-loop record)" if key == "gain" else ""))
    if "coeffs" in arrays:
        return Telemetry(coeffs=arrays["coeffs"], source=str(path), **meta)
    cos, sin = arrays["cos"], arrays["sin"]
    if cos.shape != sin.shape:
        raise ValueError(f"{path}: 'cos' and 'sin' must have equal shapes, got {cos.shape} "
                         f"and {sin.shape}")
    return Telemetry(cos=cos, sin=sin, source=str(path), **meta)
