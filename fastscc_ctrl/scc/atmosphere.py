"""Post-AO atmospheres for the SCC loop: layers with boiling, an XAO residual, phase cubes.

Three models beside the paper's single frozen-flow screen (:class:`~fastscc_ctrl.scc.
aberrations.FrozenFlowScreen`), chosen by the ``[atmosphere]`` table of a simulation's
configuration (:class:`AtmosphereConfig`):

``"layers"``
    Several layers, each a periodic Fourier screen translated by frozen flow (exact Fourier
    shift, Poyneer, van Dam & Veran 2009, JOSA A 26, 833) and *boiling*: every Fourier
    coefficient of a layer evolves as a complex AR(1) (Ornstein-Uhlenbeck) process of
    coherence time tau_b, sampled at the SCC's frame period T (rho = exp(-T / tau_b) per
    frame, the coefficient held over the frame; e.g. Srinath et al. 2015, Opt. Express 23,
    33335, for boiling as an AR(1) of each Fourier coefficient). A layer's PSD is the
    configuration's power law ``atmosphere_exponent`` (von Karman-ised by ``outer_scale``), its
    share of the variance its ``weight``; the sum is scaled to ``atmosphere_rms`` over the
    pupil (in expectation).
``"xao"``
    The residual of an extreme-AO loop upstream of the SCC (Fourier-domain AO model, Rigaut,
    Veran & Lai 1998, SPIE 3353, 1038; Jolissaint 2010, JEOS 5, 10055): each layer of von
    Karman turbulence (exponent 11/3, Fried parameter ``r0`` at 500 nm, ``outer_scale``) is
    multiplied, inside the AO's control region |k_x|, |k_y| < N_ao / (2 D), by the AO loop's
    rejection H_rej(k . v) at the layer's temporal frequency (exact for frozen flow: a Fourier
    coefficient of a frozen-flow layer is one complex exponential in time); outside it stays
    (fitting error). The AO's Shack-Hartmann aliasing adds, at each controlled k, the
    frequencies k' = k + m / d (d = D / N_ao, m in {-1, 0, 1}^2 without 0) weighted by
    w_m(k) = (k . k') sinc(d k'_x) sinc(d k'_y) / (|k|^2 sinc(d k_x) sinc(d k_y)) (the ideal
    Fourier reconstructor of slopes averaged over a sub-aperture) and by -H_n(k' . v), moving
    with the layer; the WFS noise is a field on the control region with the gradient sensor's
    1 / |k|^2 propagation (Rigaut et al. 1998), white per AO frame and filtered by the AO's
    noise transfer H_n(z) at the AO rate, held between AO frames, of rms ``noise_rms`` over the
    pupil. The loop is an integrator (gain, frame rate, delay) in the package's ``hybrid``
    model for the phase (:class:`~fastscc_ctrl.loop.Plant`) and its ``discrete`` model for the
    noise. With boiling, H_rej is taken at the carrier k . v (the boiling's width
    1 / (2 pi tau_b) against the AO's bandwidth is the error). ``r0 = 0`` scales the
    turbulent residual to ``atmosphere_rms`` instead.
``"cube"``
    A phase or OPD cube written by another simulator (OOPAO, SPECULA, COMPASS, HCIPy; format
    in :doc:`/formats`), resampled onto the SCC's pupil (bilinear) and interpolated linearly
    in time; tip and tilt removed on request.

Every model is a :class:`FourierAtmosphere` or a :class:`CubeAtmosphere` with the interface
the SCC engine uses: ``opd(t)`` (the pupil's OPD in metres at time t, piston removed; any t,
in any order), ``wrap_time`` and, for the MAP reconstructor's prior,
``projection_variance(patterns)``.

A periodic screen of L pupil diameters repeats after L D / v. A frozen layer must not
cross its screen during the run; a boiling layer may wrap once its correlation at the wrap,
exp(-L D / (v tau_b)), is below exp(-5) = 0.7 % (the screen has decorrelated: a 60 s run of
boiling layers never sees the same turbulence twice).

Why periodic Fourier screens rather than extruded "infinite" ones: measured by
``benchmarks/bench_atmosphere.py`` against HCIPy's ``InfiniteAtmosphericLayer`` (Assemat et al.
2006 extrusion) on the 128-px, 8 m pupil, three layers cost 2.6 ms per instant here (boiling
included) against 13.8 ms for HCIPy's (frozen; its sub-pixel spline interpolation is most of
it, and it lowers D(1 px) by 4.6 % at half-pixel offsets, a flicker at the pixel-crossing
rate, where the Fourier shift is exact); the structure function of the 2-diameter screen is
within 2-3 % of von Karman's at 2-16 px (9.6 % low at 1 px: no power beyond the grid's Nyquist
frequency; HCIPy's extruded screen 1-3 % at every lag). The boiling, which any post-AO residual
has, is what lets a small screen serve a run of any length; a frozen layer's screen grows with
the run (41 ms per instant for the 2048^2 screen of 10 s at 10 m/s), where HCIPy's does not.
"""

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.fft
import scipy.signal

from .aberrations import wind_vector
from .config import _check_int, _check_range
from .optics import pupil_support

__all__ = ["Layer", "AOConfig", "AtmosphereConfig", "FourierAtmosphere", "CubeAtmosphere", "make_atmosphere_model",
           "write_phase_cube", "read_phase_cube", "screen_size_for", "ATMOSPHERE_MODELS", "DECORRELATED"]

ATMOSPHERE_MODELS = ("frozen", "layers", "xao", "cube")
#: A boiling layer may wrap around its screen once its correlation there is below exp(-DECORRELATED).
DECORRELATED = 5.0
#: Boiling states kept for rewinding (every this many frames).
_CHECKPOINT = 128
#: Kolmogorov's constant of the phase PSD, 0.023 r0^(-5/3) k^(-11/3) (Roddier 1981 / Noll 1976).
_KOLMOGOROV = 0.0229
_R0_WAVELENGTH = 500e-9


def _range(name, value, low, high, low_open=False, high_open=False, allow_inf=False):
    """The value as a float, checked by the configuration's range check (:mod:`~fastscc_ctrl.scc.config`)."""
    _check_range(name, value, low, high, low_open, high_open, allow_inf)
    return float(value)


def _from_table(cls, data, where):
    """Build a frozen dataclass from a TOML table, naming unknown keys."""
    if isinstance(data, cls):
        return data
    if not isinstance(data, dict):
        raise ValueError(f"{where} must be a table, got {data!r}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r} in {where}; accepted: {', '.join(sorted(names))}")
    return cls(**data)


@dataclass(frozen=True)
class Layer:
    """One turbulent layer: its share of the variance, its wind and its boiling.

    Parameters
    ----------
    weight : float
        Share of the turbulence variance, in (0, 1e6] (normalised over the layers).
    speed : float
        Wind speed (m/s), in [0, 100].
    direction_deg : float
        Wind direction, degrees counter-clockwise from +x, in [-360, 360].
    coherence_time : float
        Boiling e-folding time tau_b (s) of every Fourier coefficient, in (0, inf]; ``inf``
        (default; TOML writes ``inf``) is pure frozen flow.
    """

    weight: float = 1.0
    speed: float = 10.0
    direction_deg: float = 0.0
    coherence_time: float = math.inf

    def __post_init__(self):
        object.__setattr__(self, "weight", _range("layer weight", self.weight, 0, 1e6, low_open=True))
        object.__setattr__(self, "speed", _range("layer speed", self.speed, 0, 100))
        object.__setattr__(self, "direction_deg", _range("layer direction_deg", self.direction_deg, -360, 360))
        object.__setattr__(self, "coherence_time", _range("layer coherence_time", self.coherence_time, 0, math.inf,
                                                          low_open=True, allow_inf=True))

    @property
    def velocity(self):
        """Wind vector (m/s), (v_x, v_y) (:func:`~fastscc_ctrl.scc.aberrations.wind_vector`)."""
        return wind_vector(self.speed, self.direction_deg)


@dataclass(frozen=True)
class AOConfig:
    """The extreme-AO loop upstream of the SCC (``[atmosphere.ao]``).

    Parameters
    ----------
    n_actuators : int
        Actuators (and Shack-Hartmann sub-apertures) across D, in [4, 256]; the AO controls
        |k_x|, |k_y| < n_actuators / (2 D). Default 40. Its aliases k + n_actuators / D must
        lie within the pupil grid's Nyquist frequency (those beyond are left out).
    frame_rate : float
        AO frame rate (Hz), in [10, 1e5]. Default 1000.
    delay : float
        AO loop delay (s) from the end of a WFS frame to the DM update, in [0, 10 / frame_rate].
        Default 1e-3 (one frame: read-out and computation).
    gain : float
        Integrator gain, in (0, 2). Default 0.5.
    noise_rms : float
        Rms (m OPD) over the pupil of the WFS noise the AO writes on its DM, in [0, 1e-6].
        Default 0.
    aliasing : bool
        Include the Shack-Hartmann's aliasing. Default True.
    """

    n_actuators: int = 40
    frame_rate: float = 1000.0
    delay: float = 1e-3
    gain: float = 0.5
    noise_rms: float = 0.0
    aliasing: bool = True

    def __post_init__(self):
        _check_int("ao n_actuators", self.n_actuators, 4, 256)
        object.__setattr__(self, "frame_rate", _range("ao frame_rate", self.frame_rate, 10, 1e5))
        object.__setattr__(self, "delay", _range("ao delay", self.delay, 0, 10 / self.frame_rate))
        object.__setattr__(self, "gain", _range("ao gain", self.gain, 0, 2, low_open=True, high_open=True))
        object.__setattr__(self, "noise_rms", _range("ao noise_rms", self.noise_rms, 0, 1e-6))
        if not isinstance(self.aliasing, bool):
            raise ValueError(f"ao aliasing must be true or false, got {self.aliasing!r}")

    def plant(self, model):
        """The AO loop's plant: frame period 1 / ``frame_rate`` and ``delay``.

        Parameters
        ----------
        model : {"hybrid", "discrete"}
            Loop model (:class:`~fastscc_ctrl.loop.Plant`).

        Returns
        -------
        Plant
        """
        from ..loop import Plant

        return Plant(1.0 / self.frame_rate, self.delay, model)

    def loop(self, model="hybrid"):
        """The AO loop: an integrator of ``gain`` on :meth:`plant`.

        Parameters
        ----------
        model : {"hybrid", "discrete"}
            Loop model; ``"hybrid"`` (default) for the continuous phase.

        Returns
        -------
        LoopModel
        """
        from ..controllers import Integrator
        from ..loop import LoopModel

        return LoopModel(self.plant(model), Integrator(self.gain))


@dataclass(frozen=True)
class AtmosphereConfig:
    """The ``[atmosphere]`` table: which atmosphere the SCC loop sees (module docstring).

    Parameters
    ----------
    model : str
        ``"frozen"`` (default: the paper's one k^-p screen of ``atmosphere_rms`` in frozen flow
        at ``wind_speed``), ``"layers"``, ``"xao"`` or ``"cube"``.
    layers : tuple of Layer
        The layers of ``"layers"`` and ``"xao"`` (TOML: ``[[atmosphere.layers]]`` tables with
        ``weight``, ``speed``, ``direction_deg``, ``coherence_time``); empty: one frozen layer
        at the configuration's ``wind_speed`` and ``wind_direction_deg``.
    outer_scale : float
        Von Karman outer scale L0 (m), in (0, inf]: the PSD (k^2 + L0^-2)^(-p/2). Default
        inf for ``"layers"`` (the pure power law); use 25-50 m for ``"xao"``.
    r0 : float
        Fried parameter (m at 500 nm), in [0, 10]: with r0 > 0 the layers are von Karman
        turbulence of this strength (exponent 11/3; for ``"xao"`` ahead of the AO), not
        rescaled; 0 (default) keeps the shape (the configuration's ``atmosphere_exponent`` for
        ``"layers"``, 11/3 for ``"xao"``) and scales the turbulence (residual) to
        ``atmosphere_rms`` over the pupil.
    ao : AOConfig
        The AO loop of ``"xao"``.
    cube : str
        The phase cube of ``"cube"`` (FITS, :func:`read_phase_cube`); relative paths are
        relative to the TOML file.
    remove_tiptilt : bool
        ``"cube"``: remove each frame's least-squares tip and tilt over the pupil (piston is
        always removed). Default False.
    """

    model: str = "frozen"
    layers: tuple = ()
    outer_scale: float = math.inf
    r0: float = 0.0
    ao: AOConfig = dataclasses.field(default_factory=AOConfig)
    cube: str = ""
    remove_tiptilt: bool = False

    def __post_init__(self):
        if self.model not in ATMOSPHERE_MODELS:
            raise ValueError(f"atmosphere model must be one of {ATMOSPHERE_MODELS}, got {self.model!r}")
        if isinstance(self.layers, (str, bytes, dict)) or not hasattr(self.layers, "__len__") \
                or len(self.layers) > 16:
            raise ValueError(f"atmosphere layers must be a list of at most 16 tables, got {self.layers!r}")
        object.__setattr__(self, "layers", tuple(_from_table(Layer, x, "[[atmosphere.layers]]")
                                                 for x in self.layers))
        object.__setattr__(self, "outer_scale", _range("atmosphere outer_scale", self.outer_scale, 0, math.inf,
                                                       low_open=True, allow_inf=True))
        object.__setattr__(self, "r0", _range("atmosphere r0", self.r0, 0, 10))
        object.__setattr__(self, "ao", _from_table(AOConfig, self.ao, "[atmosphere.ao]"))
        if not isinstance(self.cube, str):
            raise ValueError(f"atmosphere cube must be a file name, got {self.cube!r}")
        if self.model == "cube" and not self.cube:
            raise ValueError("atmosphere model 'cube' needs cube = \"FILE.fits\"")
        if self.cube and self.model != "cube":
            raise ValueError(f"atmosphere cube is read only with model = 'cube', got model {self.model!r}")
        if self.cube and not Path(self.cube).is_file():
            raise ValueError(f"atmosphere cube: no such file: {self.cube}")
        if not isinstance(self.remove_tiptilt, bool):
            raise ValueError(f"atmosphere remove_tiptilt must be true or false, got {self.remove_tiptilt!r}")

    def to_dict(self):
        """The table as a plain ``dict`` (TOML/JSON-ready; an infinite value as ``"inf"``).

        Returns
        -------
        dict
        """
        def clean(d):
            return {k: ("inf" if isinstance(v, float) and math.isinf(v) else v) for k, v in d.items()}

        d = clean({f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name not in ("layers", "ao")})
        d["layers"] = [clean(dataclasses.asdict(x)) for x in self.layers]
        d["ao"] = clean(dataclasses.asdict(self.ao))
        return d

    @classmethod
    def from_dict(cls, data):
        """Build from a table (``"inf"`` accepted for infinite values); unknown keys named.

        Parameters
        ----------
        data : mapping or AtmosphereConfig

        Returns
        -------
        AtmosphereConfig
        """
        if isinstance(data, cls):
            return data
        if not isinstance(data, dict):
            raise ValueError(f"[atmosphere] must be a table, got {data!r}")

        def num(d):
            return {k: (math.inf if v == "inf" else v) for k, v in d.items()}

        data = num(data)
        if "layers" in data and isinstance(data["layers"], (list, tuple)):
            data["layers"] = [num(x) if isinstance(x, dict) else x for x in data["layers"]]
        if isinstance(data.get("ao"), dict):
            data["ao"] = num(data["ao"])
        return _from_table(cls, data, "[atmosphere]")


def screen_size_for(layers, diameter, duration, requested=0):
    """Screen side (pupil diameters, a power of two in [2, 64]) for ``layers`` over ``duration``.

    A frozen layer must not cross the screen (crossing + 1 pupil < L); a boiling layer may wrap
    once exp(-L D / (v tau_b)) < exp(-:data:`DECORRELATED`) (module docstring).

    Parameters
    ----------
    layers : sequence of Layer
    diameter : float
        Pupil diameter D (m).
    duration : float
        Seconds of atmosphere the run needs.
    requested : int
        A given size (0: the smallest that serves); a given size is checked the same way.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        No size up to 64 diameters serves (naming the layer and what would).
    """
    def need(layer):
        crossing = layer.speed * duration / diameter + 1
        if math.isinf(layer.coherence_time) or layer.speed == 0:
            return crossing
        return min(crossing, DECORRELATED * layer.speed * layer.coherence_time / diameter)

    needs = [need(x) for x in layers]
    size = requested or 2
    while not requested and size < max(needs) and size < 64:
        size *= 2
    for i, (x, n) in enumerate(zip(layers, needs)):
        if n > size:
            what = (f"crosses {x.speed * duration / diameter:.1f} pupil diameters in {duration:.1f} s"
                    if math.isinf(x.coherence_time) else
                    f"(coherence_time {x.coherence_time:g} s) stays correlated over {n:.1f} pupil diameters")
            raise ValueError(f"atmosphere layer {i + 1} at {x.speed:g} m/s {what}, more than the "
                             f"{size}-diameter screen{'' if requested else ' (the largest)'}: give it a "
                             f"coherence_time <= {size * diameter / (DECORRELATED * max(x.speed, 1e-300)):.3g} s, "
                             "shorten the run or lower its speed")
    return size


def _irfft_window(half, n, n_screen):
    """The n x n corner of the real field whose half-plane spectrum is ``half``.

    ``half`` has shape (N, N // 2 + 1) (k_y full, k_x >= 0, numpy's ``rfft2`` layout) and
    holds N^2 times the field's Fourier coefficients: the pupil's rows of the inverse FFT
    along y, then the real inverse FFT along x.
    """
    rows = scipy.fft.ifft(half, axis=0, workers=1)[:n]
    return scipy.fft.irfft(rows, n=n_screen, axis=1, overwrite_x=True, workers=1)[:, :n]


def _unit_normals(rng, shape):
    z = np.empty(shape, np.complex64)
    z.real = rng.standard_normal(shape, dtype=np.float32)
    z.imag = rng.standard_normal(shape, dtype=np.float32)
    return z


class _Boiling:
    """Complex AR(1) coefficients b_n: E|b|^2 = 2, E[b_(n+m) b_n^*] = 2 rho^|m|; any n, any order.

    Step n's innovation comes from a generator seeded by (entropy, n), so the sequence does not
    depend on the order of access; the states of every :data:`_CHECKPOINT`-th step are kept
    for rewinds (the closed loops replay the open loop's last seconds).
    """

    def __init__(self, shape, rho, entropy):
        self.shape, self.rho, self.entropy = shape, float(rho), tuple(entropy)
        self._scale = np.float32(math.sqrt(1.0 - self.rho**2))
        self._n = 0
        self._b = _unit_normals(np.random.default_rng([*self.entropy, 0]), shape)
        self._checkpoints = {0: self._b.copy()}

    def __call__(self, n):
        if n < self._n:
            start = (n // _CHECKPOINT) * _CHECKPOINT
            self._n, self._b = start, self._checkpoints[start].copy()
        rho = np.float32(self.rho)
        while self._n < n:
            self._n += 1
            self._b *= rho
            self._b += self._scale * _unit_normals(np.random.default_rng([*self.entropy, self._n]), self.shape)
            if self._n % _CHECKPOINT == 0:
                self._checkpoints.setdefault(self._n, self._b.copy())
        return self._b


class _FilteredNoise:
    """Complex white noise (E|w|^2 = 2) per coefficient through b(z^-1) / a(z^-1); any step n >= 0.

    The filter starts from rest ``burn`` steps before n = 0 (longer than its memory); blocks of
    :data:`_CHECKPOINT` steps are filtered at once, block j's input seeded by (entropy, j), and
    the filter state at every block start is kept.
    """

    def __init__(self, shape, b, a, entropy, burn):
        self.shape, self.b, self.a, self.entropy = shape, np.asarray(b, float), np.asarray(a, float), tuple(entropy)
        order = max(len(self.a), len(self.b)) - 1
        first = -(-int(burn) // _CHECKPOINT)
        self._states = {-first: np.zeros((order,) + shape, np.complex128)}
        self._block, self._out = None, None

    def __call__(self, n):
        j = n // _CHECKPOINT
        if self._block != j:
            start = max(i for i in self._states if i <= j)
            zi = self._states[start]
            for i in range(start, j + 1):
                rng = np.random.default_rng([*self.entropy, i + 2**40])
                w = rng.standard_normal((_CHECKPOINT,) + self.shape) + 1j * rng.standard_normal((_CHECKPOINT,) + self.shape)
                out, zi = scipy.signal.lfilter(self.b, self.a, w, axis=0, zi=zi)
                self._states.setdefault(i + 1, zi)
            self._block, self._out = j, out.astype(np.complex64)
        return self._out[n - j * _CHECKPOINT]

    def variance(self):
        """E|y|^2 / 2 of the stationary output: the sum of the impulse response's squares."""
        poles = np.roots(self.a)
        r = float(np.max(np.abs(poles))) if poles.size else 0.0
        n = 64 if r == 0 else int(min(10**6, 64 + math.log(1e-12) / math.log(r)))
        x = np.zeros(n)
        x[0] = 1.0
        return float(np.sum(scipy.signal.lfilter(self.b, self.a, x) ** 2))


def _conj_odd(values, f):
    """H(f) for f of either sign from H(|f|): H(-f) = conj H(f) (a real loop)."""
    return np.where(f >= 0, values, np.conj(values))


class FourierAtmosphere:
    """Layers of periodic Fourier screens in frozen flow, boiling, optionally behind an XAO loop.

    Parameters
    ----------
    config : SimulationConfig
        Its ``scc`` (pupil, diameter, frame time, ``atmosphere_rms``/``_exponent``, wind) and
        ``atmosphere`` (:class:`AtmosphereConfig`, model ``"layers"`` or ``"xao"``).
    rng : numpy.random.Generator
        The atmosphere's random stream.
    duration : float
        Seconds of atmosphere the run needs (sizes the screen, :func:`screen_size_for`).
    screen_size : int
        Screen side in pupil diameters (0: chosen by :func:`screen_size_for`).

    Attributes
    ----------
    power : ndarray, shape (N, N)
        Variance (m^2) of each frequency of the N x N grid (``numpy.fft.fftfreq`` order), P_k,
        the same at k and -k; the pupil's mean square is sum_k P_k (1 - |pi_k|^2) with pi_k
        the pupil's mean of e^(2 pi i k . x). The cross terms of a frequency and its alias (a
        few 1e-3 of a probe's transform 1 / d away) are left out.
    size : int
        Screen side in pupil diameters.

    Notes
    -----
    The screen is real: its spectrum is held on the half plane k_x >= 0 (``rfft2`` layout),
    ``S_k = N^2 w_k e^(-2 pi i k . v t) [A_k b_k(t) + aliases]`` summed over the layers, with
    complex coefficients b of E|b|^2 = 2, A_k = sqrt(P_k) and w_k = 1 / sqrt(2) where the
    implicit conjugate -k doubles the term (0 < k_x < N / 2), 1 on the columns k_x = 0 and
    N / 2 (where the real inverse FFT keeps the Hermitian part). One inverse FFT per instant
    serves all layers, over the pupil's rows only.
    """

    def __init__(self, config, rng, duration, screen_size=0):
        c, atm = config.scc, config.atmosphere
        if atm.model not in ("layers", "xao"):
            raise ValueError(f"FourierAtmosphere models 'layers' and 'xao', got {atm.model!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        self.model = atm.model
        self.layers = atm.layers or (Layer(1.0, c.wind_speed, c.wind_direction_deg),)
        self.n_pupil = n = c.n_pupil
        self.diameter, self.frame_time = c.diameter, c.frame_time
        self.size = screen_size_for(self.layers, c.diameter, duration, screen_size)
        self.n_screen = ns = self.size * n
        self.pixel = c.diameter / n
        self._k = np.fft.fftfreq(ns, d=self.pixel)  # cycles/m, full axis
        self._kh = np.abs(self._k[: ns // 2 + 1])  # the half axis k_x >= 0 (Nyquist as +)
        kx, ky = self._k[None, :], self._k[:, None]
        psd = self._input_psd(atm, c, kx**2 + ky**2) / (ns * self.pixel) ** 2  # variance per bin
        weights = np.array([x.weight for x in self.layers]) / sum(x.weight for x in self.layers)
        self._pupil = pupil_support(c) > 0
        pad = np.zeros((ns, ns))
        pad[:n, :n] = self._pupil
        self._piston = np.abs(np.fft.ifft2(pad) * ns * ns / self._pupil.sum()) ** 2
        self._w = np.full(ns // 2 + 1, 1 / math.sqrt(2), np.float32)
        self._w[[0, -1]] = 1.0
        entropy = int(rng.integers(2**62))
        self.ao = atm.ao if atm.model == "xao" else None
        self._cy = self._cx = self._cols = None
        if self.ao is not None:
            kc = self.ao.n_actuators / (2 * c.diameter)
            self._cy = np.flatnonzero(np.abs(self._k) < kc)  # the control region, rows (full k_y)
            self._cx = np.flatnonzero(self._kh < kc)  # and columns on the half plane (k_x >= 0)
            # its columns on the full grid, the half plane's first (the "half" arrays are their head)
            self._cols = np.concatenate([self._cx, np.setdiff1d(self._cy, self._cx)])
            self._sub = np.ix_(self._cy, self._cx)
            loop = self.ao.loop("hybrid")
        self._layers = []
        for i, (layer, w) in enumerate(zip(self.layers, weights)):
            amp = np.sqrt(w * psd).astype(np.complex128)  # full grid
            aliases = []
            if self.ao is not None:
                fv = kx * layer.velocity[0] + ky * layer.velocity[1]
                sub = np.ix_(self._cy, self._cols)
                amp[sub] *= _conj_odd(loop.h_rej(np.abs(fv[sub])), fv[sub])
                if self.ao.aliasing:
                    aliases = self._aliases(layer, np.sqrt(w * psd), loop)
            frozen = math.isinf(layer.coherence_time)
            rho = 1.0 if frozen else math.exp(-self.frame_time / layer.coherence_time)
            self._layers.append({"v": layer.velocity, "amp": amp, "aliases": aliases, "frozen": frozen,
                                 "boil": _Boiling((ns, ns // 2 + 1), rho, (entropy, i)), "cache": None})
        self._noise = self._noise_field(entropy) if self.ao is not None and self.ao.noise_rms > 0 else None
        scale = 1.0
        if atm.r0 == 0:
            ms = self.mean_square(noise=False)
            scale = c.atmosphere_rms / math.sqrt(ms) if ms > 0 else 0.0
        for d in self._layers:
            d["amp"] *= scale
            for a in d["aliases"]:
                a["amp"] *= scale
        self.power = self._power(noise=True)
        # the half-plane coefficients the screen is made of (N^2 w A, float32)
        for d in self._layers:
            d["half"] = (d["amp"][:, : ns // 2 + 1] * self._w * ns**2).astype(np.complex64)
            for a in d["aliases"]:
                a["half"] = (a["amp"][:, : self._cx.size] * self._w[self._cx] * ns**2).astype(np.complex64)
        if self._noise is not None:
            self._noise["half"] = (self._noise["amp"][:, : self._cx.size] * self._w[self._cx] * ns**2
                                   / math.sqrt(self._noise["proc"].variance())).astype(np.complex64)

    # --- construction ---------------------------------------------------------------------
    @staticmethod
    def _input_psd(atm, c, k2):
        """The layers' spatial PSD (m^2 per (cycles/m)^2) before the AO (module docstring)."""
        if atm.r0 > 0:
            exponent, scale = 11.0 / 3.0, _KOLMOGOROV * atm.r0 ** (-5.0 / 3.0) * (_R0_WAVELENGTH / (2 * np.pi)) ** 2
        else:
            exponent, scale = (11.0 / 3.0 if atm.model == "xao" else c.atmosphere_exponent), 1.0
        low = 0.0 if math.isinf(atm.outer_scale) else atm.outer_scale**-2.0
        with np.errstate(divide="ignore"):
            psd = scale * (k2 + low) ** (-exponent / 2.0)
        psd[0, 0] = 0.0
        return psd

    def _aliases(self, layer, amp, loop):
        """Per alias order m: G_m(k) = -H_n(k' . v) w_m(k) A(k') on the control region.

        Each entry holds G_m on the full control region's columns (the half plane's are its
        first ones), where the source k' = k + m / d sits in the half-plane layout (``src``,
        ``conj`` where k' has k_x < 0 and b(k') = conj b(-k')), and the extra temporal
        frequency m / d . v (Hz) of the source's frozen flow.
        """
        d = self.diameter / self.ao.n_actuators
        shift = self.ao.n_actuators * self.size  # 1 / d in grid bins
        ns, cy, cx_full = self.n_screen, self._cy, self._cols
        kx, ky = self._k[cx_full][None, :], self._k[cy][:, None]
        k2 = kx**2 + ky**2
        nyq = self.n_pupil / (2 * self.diameter)
        out = []
        for mx in (-1, 0, 1):
            for my in (-1, 0, 1):
                if mx == 0 and my == 0:
                    continue
                kpx, kpy = kx + mx / d, ky + my / d
                inside = (np.abs(kpx) < nyq) & (np.abs(kpy) < nyq) & (k2 > 0)
                if not inside.any():
                    continue
                with np.errstate(invalid="ignore", divide="ignore"):
                    w = (kx * kpx + ky * kpy) * np.sinc(d * kpx) * np.sinc(d * kpy) / (k2 * np.sinc(d * kx) * np.sinc(d * ky))
                fv = kpx * layer.velocity[0] + kpy * layer.velocity[1]
                hn = _conj_odd(loop.h_n(np.abs(fv)), fv)
                sy, sx = (cy[:, None] + my * shift) % ns, (cx_full[None, :] + mx * shift) % ns
                g = np.where(inside, -hn * np.nan_to_num(w) * amp[sy, sx], 0.0)
                # the source in the half plane: k_x' >= 0 as is, else its conjugate at -k'
                sy, sx = sy[:, : self._cx.size], sx[:, : self._cx.size]
                neg = self._k[sx] < 0
                src = (np.where(neg, (-sy) % ns, sy), np.where(neg, (-sx) % ns, sx))
                out.append({"amp": g, "src": src, "conj": neg, "f": float(mx / d * layer.velocity[0]
                                                                          + my / d * layer.velocity[1])})
        return out

    def _noise_field(self, entropy):
        """The AO's WFS noise on its DM (module docstring): P_k on the control region's columns."""
        ao, cx_full = self.ao, self._cols
        kx, ky = self._k[cx_full][None, :], self._k[self._cy][:, None]
        k2 = kx**2 + ky**2
        with np.errstate(divide="ignore"):
            shape = np.where(k2 > 0, 1.0 / k2, 0.0)
        p = np.asarray(ao.plant("discrete").coefficients(), float)  # P(z^-1) taps
        den = np.zeros(max(len(p), 2))
        den[:2] = [1.0, -1.0]
        den[: len(p)] += ao.gain * p  # H_n(z) = g P / (1 - z^-1 + g P)
        r = float(np.max(np.abs(np.roots(den))))  # < 1: the AO loop is stable
        burn = int(8 + math.log(1e-8) / math.log(r)) if 0 < r < 1 else 64
        proc = _FilteredNoise((self._cy.size, self._cx.size), ao.gain * p, den, (entropy, 1000), burn)
        full = np.zeros((self.n_screen, self.n_screen))
        full[np.ix_(self._cy, cx_full)] = shape
        ms = float(np.sum(full * (1 - self._piston)))
        amp = np.sqrt(shape * (ao.noise_rms**2 / ms if ms > 0 else 0.0))
        return {"amp": amp, "proc": proc}

    def _power(self, noise=True):
        out = np.zeros((self.n_screen, self.n_screen))
        for d in self._layers:
            out += np.abs(d["amp"]) ** 2
            for a in d["aliases"]:
                out[np.ix_(self._cy, self._cols)] += np.abs(a["amp"]) ** 2
        if noise and self._noise is not None:
            out[np.ix_(self._cy, self._cols)] += np.abs(self._noise["amp"]) ** 2
        return out

    # --- statistics -----------------------------------------------------------------------
    def mean_square(self, noise=True):
        """Expected mean square over the pupil, piston removed: sum_k P_k (1 - |pi_k|^2) (m^2).

        Parameters
        ----------
        noise : bool
            Include the AO's noise.

        Returns
        -------
        float
        """
        return float(np.sum(self._power(noise) * (1 - self._piston)))

    def budget(self):
        """Expected rms over the pupil (m, piston removed) of each part of the atmosphere.

        Returns
        -------
        dict
            ``total``; with the AO: ``fitting`` (outside its control region), ``servo`` (its
            rejection of the layers inside it), ``aliasing`` and ``noise``.
        """
        keep = 1 - self._piston
        out = {"total": math.sqrt(self.mean_square())}
        if self.ao is None:
            return out
        inside = np.zeros(keep.shape, bool)
        inside[np.ix_(self._cy, self._cols)] = True
        direct = sum(np.abs(d["amp"]) ** 2 for d in self._layers) * keep
        alias = np.zeros(keep.shape)
        for d in self._layers:
            for a in d["aliases"]:
                alias[np.ix_(self._cy, self._cols)] += np.abs(a["amp"]) ** 2
        out.update(fitting=math.sqrt(float(np.sum(direct[~inside]))), servo=math.sqrt(float(np.sum(direct[inside]))),
                   aliasing=math.sqrt(float(np.sum(alias * keep))),
                   noise=math.sqrt(max(self.mean_square() - self.mean_square(noise=False), 0.0)))
        return out

    def projection_variance(self, patterns):
        """E[<opd, Q>^2] for patterns Q on the pupil grid: sum_k P_k |fft2(Q)_k|^2.

        Parameters
        ----------
        patterns : ndarray, shape (n_patterns, n_pupil, n_pupil)
            Weights of the projections ``sum_x opd(x) Q(x)``, zero-sum over the pupil.

        Returns
        -------
        ndarray, shape (n_patterns,)
        """
        ns, n = self.n_screen, self.n_pupil
        out = np.empty(len(patterns))
        for lo in range(0, len(patterns), 16):
            q = patterns[lo:lo + 16]
            pad = np.zeros((len(q), ns, ns))
            pad[:, :n, :n] = q
            out[lo:lo + 16] = np.einsum("kij,ij->k", np.abs(np.fft.fft2(pad)) ** 2, self.power)
        return out

    @property
    def wrap_time(self):
        """Seconds until a frozen layer repeats (inf if none moves; boiling layers decorrelate)."""
        times = [self.size * self.diameter / float(np.hypot(*d["v"])) for d in self._layers
                 if d["frozen"] and np.hypot(*d["v"]) > 0]
        return min(times, default=math.inf)

    # --- the screen -----------------------------------------------------------------------
    def _coefficients(self, d, step):
        """A layer's half-plane spectrum at boiling step ``step`` and its aliases' terms."""
        if d["cache"] is not None and (d["frozen"] or d["cache"][0] == step):
            return d["cache"][1], d["cache"][2]
        b = d["boil"](0 if d["frozen"] else step)
        base = d["half"] * b
        aliases = []
        for a in d["aliases"]:
            src = b[a["src"]]
            aliases.append((a["half"] * np.where(a["conj"], np.conj(src), src), a["f"]))
        d["cache"] = (step, base, aliases)
        return base, aliases

    def opd(self, t):
        """OPD (m) over the pupil at time ``t`` (s), piston over the pupil removed.

        Parameters
        ----------
        t : float
            Time (s), >= 0.

        Returns
        -------
        ndarray, shape (n_pupil, n_pupil), float32
        """
        t = float(t)
        if t < 0:
            raise ValueError(f"t must be >= 0 s, got {t}")
        step = int(math.floor(t / self.frame_time + 1e-9))
        spec = np.zeros((self.n_screen, self.n_screen // 2 + 1), np.complex64)
        for d in self._layers:
            base, aliases = self._coefficients(d, step)
            ry = np.exp(-2j * np.pi * self._k * (d["v"][1] * t)).astype(np.complex64)
            rx = np.exp(-2j * np.pi * self._kh * (d["v"][0] * t)).astype(np.complex64)
            if aliases:
                base = base.copy()
                for g, f in aliases:
                    base[self._sub] += g * np.complex64(np.exp(-2j * np.pi * f * t))
            spec += base * ry[:, None] * rx[None, :]
        if self._noise is not None:
            spec[self._sub] += self._noise["half"] * self._noise["proc"](int(math.floor(t * self.ao.frame_rate + 1e-9)))
        w = _irfft_window(spec, self.n_pupil, self.n_screen)
        return w - w[self._pupil].mean()


def _tiptilt_basis(pupil):
    n = pupil.shape[0]
    x = (np.arange(n) - (n - 1) / 2) / n
    basis = np.stack([np.broadcast_to(x[None, :], (n, n)), np.broadcast_to(x[:, None], (n, n))])[:, pupil]
    basis = basis - basis.mean(axis=1, keepdims=True)
    return np.linalg.pinv(basis.T), basis


_UNITS = {"m": 1.0, "meter": 1.0, "nm": 1e-9, "um": 1e-6, "micron": 1e-6}


def read_phase_cube(path):
    """Read a phase or OPD cube (format in :doc:`/formats`).

    The first image HDU with three axes holds (n_t, ny, nx) samples; its header gives
    ``PIXSCALE`` (m per pixel; or ``CDELT1``), ``TSTEP`` (s per frame; or ``CDELT3``) and
    ``BUNIT`` (``m``, ``um``, ``nm`` or ``rad``; ``rad`` with ``WAVELEN`` in m).

    Parameters
    ----------
    path : str or Path

    Returns
    -------
    opd : ndarray, shape (n_t, ny, nx), float32
        OPD (m).
    pixel_scale : float
        Metres per pixel.
    time_step : float
        Seconds per frame.
    """
    from astropy.io import fits

    path = Path(path)
    try:
        hdus = fits.open(path, memmap=False)
    except FileNotFoundError:
        raise ValueError(f"cube {path}: no such file") from None
    except OSError as exc:
        raise ValueError(f"cube {path}: not a FITS file ({exc})") from None
    with hdus:
        hdu = next((h for h in hdus if h.data is not None and np.ndim(h.data) == 3), None)
        if hdu is None:
            raise ValueError(f"cube {path}: no image HDU with 3 axes (n_t, ny, nx)")
        head, data = hdu.header, np.asarray(hdu.data, dtype=np.float32)
    scale = head.get("PIXSCALE", head.get("CDELT1"))
    step = head.get("TSTEP", head.get("CDELT3"))
    unit = str(head.get("BUNIT", "m")).strip().lower()
    for name, value in (("PIXSCALE", scale), ("TSTEP", step)):
        if not isinstance(value, (int, float)) or not value > 0:
            raise ValueError(f"cube {path}: header {name} must be a positive number, got {value!r}")
    if unit == "rad":
        lam = head.get("WAVELEN")
        if not isinstance(lam, (int, float)) or not 0 < lam < 1e-3:
            raise ValueError(f"cube {path}: BUNIT = 'rad' needs WAVELEN (m) in (0, 1e-3), got {lam!r}")
        data = data * np.float32(lam / (2 * np.pi))
    elif unit in _UNITS:
        data = data * np.float32(_UNITS[unit])
    else:
        raise ValueError(f"cube {path}: BUNIT must be one of m, um, nm, rad, got {unit!r}")
    if data.shape[0] < 2 or not np.all(np.isfinite(data)):
        raise ValueError(f"cube {path}: needs >= 2 finite frames, got shape {data.shape}")
    return data, float(scale), float(step)


def write_phase_cube(path, opd, pixel_scale, time_step, force=False):
    """Write an OPD cube that :func:`read_phase_cube` reads (BUNIT = 'm').

    Parameters
    ----------
    path : str or Path
        Output FITS file (written atomically; an existing file only with ``force``).
    opd : array_like, shape (n_t, ny, nx)
        OPD (m).
    pixel_scale : float
        Metres per pixel.
    time_step : float
        Seconds per frame.
    force : bool
        Replace an existing file.

    Returns
    -------
    Path
    """
    from astropy.io import fits

    from .._atomic import atomic_path

    opd = np.asarray(opd, dtype=np.float32)
    if opd.ndim != 3:
        raise ValueError(f"opd must have shape (n_t, ny, nx), got {opd.shape}")
    hdu = fits.PrimaryHDU(opd)
    hdu.header["BUNIT"] = ("m", "optical path difference")
    hdu.header["PIXSCALE"] = (float(pixel_scale), "m per pixel")
    hdu.header["TSTEP"] = (float(time_step), "s per frame")
    with atomic_path(path, force) as tmp:
        hdu.writeto(tmp, overwrite=True)
    return Path(path)


class CubeAtmosphere:
    """A phase cube from another simulator, on the SCC's pupil (module docstring).

    Parameters
    ----------
    config : SimulationConfig
        ``atmosphere.cube`` and ``remove_tiptilt``; ``scc.diameter`` and ``n_pupil``.
    duration : float
        Seconds of atmosphere the run needs; the cube must hold them.
    """

    def __init__(self, config, duration):
        c, atm = config.scc, config.atmosphere
        self.path = Path(atm.cube)
        self.data, self.pixel_scale, self.time_step = read_phase_cube(self.path)
        n_t, ny, nx = self.data.shape
        if duration > (n_t - 1) * self.time_step * (1 + 1e-9):
            raise ValueError(f"cube {self.path}: holds {(n_t - 1) * self.time_step:.3f} s, the run needs "
                             f"{duration:.3f} s")
        n = c.n_pupil
        self.n_pupil = n
        x = (np.arange(n) - (n - 1) / 2) * (c.diameter / n)
        cx, cy = x / self.pixel_scale + (nx - 1) / 2, x / self.pixel_scale + (ny - 1) / 2
        if cx.min() < -1e-6 or cx.max() > nx - 1 + 1e-6 or cy.min() < -1e-6 or cy.max() > ny - 1 + 1e-6:
            raise ValueError(f"cube {self.path}: its {nx} x {ny} pixels of {self.pixel_scale:g} m do not cover "
                             f"the {c.diameter:g} m pupil")
        self._identity = nx == n and ny == n and abs(self.pixel_scale - c.diameter / n) < 1e-9 * self.pixel_scale
        self._coords = np.meshgrid(np.clip(cy, 0, ny - 1), np.clip(cx, 0, nx - 1), indexing="ij")
        self._pupil = pupil_support(c) > 0
        self._tt = _tiptilt_basis(self._pupil) if atm.remove_tiptilt else None
        self._cache = {}

    @property
    def wrap_time(self):
        """The cube's length (s): it is never replayed."""
        return (self.data.shape[0] - 1) * self.time_step

    def _frame(self, i):
        if i not in self._cache:
            import scipy.ndimage

            if len(self._cache) > 8:
                self._cache.pop(next(iter(self._cache)))
            f = self.data[i] if self._identity else scipy.ndimage.map_coordinates(
                self.data[i], self._coords, order=1, mode="nearest").astype(np.float32)
            self._cache[i] = f
        return self._cache[i]

    def opd(self, t):
        """OPD (m) over the pupil at time ``t`` (s): linear in time between the cube's frames.

        Parameters
        ----------
        t : float

        Returns
        -------
        ndarray, shape (n_pupil, n_pupil), float32
        """
        u = float(t) / self.time_step
        i = int(math.floor(u + 1e-9))
        w = u - i
        if i < 0 or i >= self.data.shape[0] or (i == self.data.shape[0] - 1 and w > 1e-9):
            raise ValueError(f"cube {self.path}: t = {t:g} s outside its {self.wrap_time:g} s")
        f = self._frame(i) if w <= 1e-9 else (1 - w) * self._frame(i) + w * self._frame(i + 1)
        f = f - f[self._pupil].mean()
        if self._tt is not None:
            inv, basis = self._tt
            f = f.copy()
            f[self._pupil] -= (f[self._pupil] @ inv) @ basis
        return f.astype(np.float32)

    def projection_variance(self, patterns, n_samples=64):
        """E[<opd, Q>^2], averaged over ``n_samples`` frames spread over the cube.

        Parameters
        ----------
        patterns : ndarray, shape (n_patterns, n_pupil, n_pupil)
        n_samples : int

        Returns
        -------
        ndarray, shape (n_patterns,)
        """
        times = np.linspace(0, self.wrap_time, n_samples)
        acc = np.zeros(len(patterns))
        for t in times:
            acc += np.einsum("kij,ij->k", patterns, self.opd(t)) ** 2
        return acc / n_samples


def make_atmosphere_model(config, rng, duration, screen_size=0):
    """The atmosphere of ``config.atmosphere.model`` other than ``"frozen"``.

    Parameters
    ----------
    config : SimulationConfig
    rng : numpy.random.Generator
        The atmosphere's random stream (unused by a cube).
    duration : float
        Seconds of atmosphere the run needs.
    screen_size : int
        Screen side in pupil diameters (0: automatic).

    Returns
    -------
    FourierAtmosphere or CubeAtmosphere
    """
    if config.atmosphere.model == "cube":
        return CubeAtmosphere(config, duration)
    return FourierAtmosphere(config, rng, duration, screen_size)
