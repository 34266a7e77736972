"""The residual the science camera integrates: exact within-frame mean square of the sampled loop.

The telemetry sees the frame average of the residual; a science exposure integrates the
continuous residual e(t) = phi(t) - d(t) (phi: turbulence, d: the DM, which holds each command
for one frame, applied tau after the end of the frame it was computed from). Its time-averaged
mean square is (derivation and assumptions: ``docs/science_residual.rst``)

    E[e^2] = E[phi^2] - 2 E[phi d] + E[u^2],

    E[u^2]    = integral_0^{f_n} |H_u(f)|^2 S_y(f) df,
    E[phi d]  = integral_0^{f_n} Re(H_u(f) X(f)) df,
    S_y(f)    = sum_k S(|f + k/T|) sinc^2((f + k/T) T) + S_n(f)       (frame-averaged + noise),
    X(f)      = sum_k S(|f + k/T|) sinc^2((f + k/T) T) e^{-2 pi i (f + k/T) (T + tau)},

with S the one-sided continuous PSD of phi, S_n that of the measurement noise, k over all
integers, f_n = 1/(2T), and H_u = C / (1 + P C) the commands per unit of frame-averaged
disturbance in the exact discrete model, P(z) = z^-(1+m) ((1 - a) + a z^-1), tau = (m + a) T
(:doc:`/loop_models`). Every controller enters only through H_u, so the residual is a
quadratic form in H_u; for an integrator family it is the ratio of quadratics in the gain used
by :func:`minimize_science_cost`.

:class:`ScienceSpectra` holds S_y, X and E[phi^2] of every mode on a grid of the frame band:

- :meth:`ScienceSpectra.from_psd`: exact for a known continuous PSD (the alias sums are
  truncated at ``n_alias`` frames' worth of bands);
- :meth:`ScienceSpectra.from_measured`: from measured (pseudo) open-loop PSDs, with a stated
  model above the frame Nyquist frequency: a power law A f^-p continuing the top of the band,
  fitted there together with a white noise floor (:func:`fit_tail`). With the DM update on a
  frame boundary (a = 0) the tail drops out and the residual follows from the telemetry alone.

The formulas hold for a stable closed loop in its stationary regime (check it with
:func:`fastscc_ctrl.stability.is_stable`); for an unstable one they return a finite number that
means nothing. This module is part of the core: it imports neither matplotlib nor cvxpy nor
the simulators.
"""

from dataclasses import dataclass

import numpy as np

from .loop import LoopModel, Plant, as_plant
from .psd import psd_weights
from .quadratic_cost import QuadraticCost, _OnGrid, integrator_cost_curves, minimize_science_cost
from .spectra import DEFAULT_ESTIMATOR, open_loop_spectrum

__all__ = [
    "TailModel",
    "fit_tail",
    "QuadraticCost",
    "ScienceSpectra",
    "spectra_from_telemetry",
    "science_residual",
    "integrator_cost_curves",
    "minimize_science_cost",
]


@dataclass(frozen=True)
class TailModel:
    """The continuous PSD above the frame Nyquist frequency, for :meth:`ScienceSpectra.from_measured`.

    S(f) = A f^-p for f >= ``fit_from`` f_n, continued to infinity; A (and, unless the noise is
    given, a white noise floor) is fitted to the measured PSD on [``fit_from`` f_n, f_n],
    where the model is aliased exactly as the frame average aliases (:func:`fit_tail`).

    Parameters
    ----------
    slope : float
        Power-law index p > 1 (default 17/3: Fourier modes of frozen-flow Kolmogorov
        turbulence above their knee, Conan, Rousset & Madec 1995, JOSA A 12, 1559).
    fit_from : float
        Lower end of the fitted band as a fraction of f_n, in (0, 1) (default 0.5: the top
        octave).
    """

    slope: float = 17.0 / 3.0
    fit_from: float = 0.5

    def __post_init__(self):
        if not (np.isfinite(self.slope) and self.slope > 1):
            raise ValueError(f"slope must be > 1 (an integrable power law), got {self.slope}")
        if not 0 < self.fit_from < 1:
            raise ValueError(f"fit_from must be in (0, 1) (fraction of the Nyquist frequency), "
                             f"got {self.fit_from}")

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {"slope": self.slope, "fit_from": self.fit_from}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        TailModel
        """
        return cls(d["slope"], d["fit_from"])


#: Alias bands on each side summed for a power-law tail (terms fall as k^-(p + 2)).
_TAIL_ALIASES = 64


def _aliased_power_law(f, ts, slope, skip_zero=False, phase_a=None):
    """sum_k |f + k/T|^-p sinc^2((f + k/T) T) [e^{-2 pi i k a} - 1], k in [-64, 64].

    Without ``phase_a`` the bracket is 1 (the plain aliased sum); ``skip_zero`` drops k = 0.
    """
    out = np.zeros(f.shape, dtype=float if phase_a is None else complex)
    for k in range(-_TAIL_ALIASES, _TAIL_ALIASES + 1):  # a loop over alias bands
        if k == 0 and skip_zero:
            continue
        nu = f + k / ts
        term = np.abs(nu) ** (-slope) * np.sinc(nu * ts) ** 2
        out += term if phase_a is None else term * (np.exp(-2j * np.pi * k * phase_a) - 1.0)
    return out


def fit_tail(f, psd, ts, tail=TailModel(), noise_psd=None):
    """Fit S_y(f) = S_n + A g_p(f) to the top of the measured band, every mode at once.

    g_p(f) = sum_k |f + k/T|^-p sinc^2((f + k/T) T) is the frame-averaged (aliased) PSD of a
    unit power law (:doc:`/loop_models`; the box average of a frame is sinc(f T), the
    sampling folds every band k/T onto f). The fit is a weighted linear least-squares fit on
    the bins f >= ``tail.fit_from`` f_n with weights 1/model^2 (Welch estimates have a
    relative scatter, Welch 1967), iteratively reweighted: the first pass weights by the data,
    which biases the level low by about one over the degrees of freedom, the next two by the
    fitted model (McCullagh & Nelder, *Generalized Linear Models*, sec. 2.5); constrained to
    A >= 0 and S_n >= 0.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies of the measured PSD (Hz), ending at f_n = 1/(2T).
    psd : ndarray (K, ...)
        Measured one-sided PSD of each mode (frequency first), noise included.
    ts : float
        Frame period T (s).
    tail : TailModel
        Slope and fitted band.
    noise_psd : float or ndarray (...), optional
        Known one-sided white noise PSD per mode (2 sigma^2 T for noise rms sigma); fitted if
        not given.

    Returns
    -------
    amplitude, noise : ndarray, shape psd.shape[1:]
        A (units^2 Hz^(p-1)) and S_n (units^2/Hz).
    """
    f = np.asarray(f, dtype=float)
    s = np.moveaxis(np.asarray(psd, dtype=float), 0, -1)
    sel = f >= tail.fit_from * (0.5 / ts) * (1 - 1e-12)
    if sel.sum() < 2:
        raise ValueError(f"the tail fit needs >= 2 frequency bins above {tail.fit_from} f_n; "
                         "use a longer PSD segment or a lower fit_from")
    g = _aliased_power_law(f[sel], ts, tail.slope)
    y = s[..., sel]
    known = noise_psd is not None
    if known:
        noise = np.broadcast_to(np.asarray(noise_psd, dtype=float), s.shape[:-1]).copy()
        if not np.all(np.isfinite(noise)) or np.any(noise < 0):
            raise ValueError(f"noise_psd must be finite and >= 0, got {noise_psd!r}")
    model = y
    for _ in range(_IRLS_PASSES):
        amp_new, noise_new = _weighted_fit(g, y, model, noise if known else None)
        model = noise_new[..., None] + amp_new[..., None] * g
        amp, noise = amp_new, noise_new
    return amp, noise


#: Passes of the tail fit: the first weights by the data, the others by the model (IRLS).
_IRLS_PASSES = 3


def _weighted_fit(g, y, model, noise=None):
    """One weighted least-squares pass of :func:`fit_tail`, weights 1 / model^2."""
    with np.errstate(divide="ignore"):
        w = np.where(model > 0, 1.0 / np.where(model > 0, model, 1.0) ** 2, 0.0)
    sw, sg, sgg = w.sum(-1), (w * g).sum(-1), (w * g * g).sum(-1)
    sy, sgy = (w * y).sum(-1), (w * g * y).sum(-1)
    safe = (lambda x: np.where(x > 0, x, 1.0))
    if noise is not None:
        return np.maximum((sgy - noise * sg) / safe(sgg), 0.0), noise
    det = sw * sgg - sg * sg
    amp = (sw * sgy - sg * sy) / safe(det)
    noise = (sgg * sy - sg * sgy) / safe(det)
    only_tail = noise < 0  # the floor would be negative: a pure (aliased) power law
    only_noise = amp < 0
    amp = np.where(only_tail, sgy / safe(sgg), np.where(only_noise, 0.0, amp))
    noise = np.where(only_tail, 0.0, np.where(only_noise, sy / safe(sw), noise))
    amp, noise = np.maximum(amp, 0.0), np.maximum(noise, 0.0)
    no_data = ~(sw > 0)
    return np.where(no_data, 0.0, amp), np.where(no_data, 0.0, noise)


@dataclass(frozen=True)
class ScienceSpectra(_OnGrid):
    """Per-mode spectra of the within-frame residual on a grid of the frame band [0, f_n].

    E[e^2] = variance - 2 sum_j w_j Re(H_u(f_j) cross_j) + sum_j w_j |H_u(f_j)|^2 s_y_j
    (module docstring). Build with :meth:`from_psd` or :meth:`from_measured`.

    Parameters
    ----------
    plant : Plant
        Frame period T and delay tau (the discrete model is used).
    f : ndarray (K,)
        Grid on [0, f_n] (Hz).
    weights : ndarray (K,)
        Quadrature weights (Hz).
    s_y : ndarray (..., K)
        One-sided PSD of the open-loop measurement, frame-averaged turbulence plus noise.
    cross : ndarray of complex (..., K)
        X(f) (module docstring): the turbulence against the DM's continuous response.
    variance : ndarray (...)
        E[phi^2], the turbulence variance.
    noise_psd : ndarray (...)
        One-sided white noise PSD S_n in ``s_y`` (for the frame-averaged residual).
    """

    plant: Plant
    f: np.ndarray
    weights: np.ndarray
    s_y: np.ndarray
    cross: np.ndarray
    variance: np.ndarray
    noise_psd: np.ndarray

    def __post_init__(self):
        self._validate("s_y")

    @property
    def shape(self):
        """Mode shape (the leading axes of ``s_y``)."""
        return np.shape(self.s_y)[:-1]

    @property
    def nyquist_hz(self):
        """Frame Nyquist frequency f_n = 1/(2T) (Hz)."""
        return 0.5 / self.ts


    def science_cost(self):
        """The within-frame residual as a :class:`QuadraticCost` in H_u (module docstring).

        Returns
        -------
        QuadraticCost
            s_uu = S_y, cross = X, constant = E[phi^2].
        """
        return QuadraticCost(self.plant, self.f, self.weights, self.s_y, self.cross,
                             self.variance)

    def frame_cost(self):
        """Paper eq. 2 on the measured PSD, sum w S_y |1 - P H_u|^2, as a :class:`QuadraticCost`.

        With |1 - P H_u|^2 = 1 - 2 Re(P H_u) + |P|^2 |H_u|^2. For white noise it differs
        from the frame-averaged residual by a constant for any causal controller
        (Gendron & Léna 1994, A&A 291, 337; the integral of Re(H_rej) over the band is f_n
        because H_rej's impulse response starts with 1).

        Returns
        -------
        QuadraticCost
            s_uu = S_y |P|^2, cross = S_y P, constant = sum w S_y.
        """
        p = self.plant_response()
        return QuadraticCost(self.plant, self.f, self.weights,
                             self.s_y * np.abs(p) ** 2, self.s_y * p,
                             np.sum(self.weights * self.s_y, axis=-1))

    def cost(self, objective):
        """:meth:`science_cost` or :meth:`frame_cost` by name.

        Parameters
        ----------
        objective : {"science", "frame"}

        Returns
        -------
        QuadraticCost
        """
        if objective not in ("science", "frame"):
            raise ValueError(f"objective must be 'frame' or 'science', got {objective!r}")
        return self.science_cost() if objective == "science" else self.frame_cost()

    def residual(self, controller):
        """Within-frame mean square of the residual (what a science exposure integrates).

        Parameters
        ----------
        controller : LinearController or tuple (b, a)
            Its shape broadcasts against the modes.

        Returns
        -------
        ndarray
            E[e^2] (units^2), broadcast shape of the controller and the modes.
        """
        return self.science_cost().of(controller)

    def frame_residual(self, controller):
        """Variance of the frame-averaged residual (what the telemetry sees), discrete model.

        Parameters
        ----------
        controller : LinearController or tuple (b, a)

        Returns
        -------
        ndarray
            sum w [|H_rej|^2 (S_y - S_n) + |H_n|^2 S_n] with H_rej = 1 - P H_u, H_n = P H_u
            (paper eq. 1 in the discrete model).
        """
        hn = self.plant_response() * self.commands(controller)
        hr = 1.0 - hn
        sn = np.asarray(self.noise_psd)[..., None]
        return np.sum(self.weights * (np.abs(hr) ** 2 * (self.s_y - sn) + np.abs(hn) ** 2 * sn),
                      axis=-1)

    @classmethod
    def from_psd(cls, psd, plant, noise_psd=0.0, variance=None, n_freq=2048, n_alias=32):
        """Exact spectra for a known continuous turbulence PSD.

        Parameters
        ----------
        psd : callable
            ``psd(f)`` -> one-sided continuous PSD (units^2/Hz), shape ``mode shape + f.shape``
            for an array f >= 0 (e.g. ``FrozenFlowTurbulence(...).psd``).
        plant : Plant
            Frame period T and delay tau.
        noise_psd : float or array_like (...)
            One-sided white noise PSD S_n per mode (2 sigma^2 T for noise rms sigma).
        variance : float or array_like (...), optional
            E[phi^2]; default the integral of ``psd`` over [0, (n_alias + 1/2)/T].
        n_freq : int
            Midpoints on [0, f_n], >= 16 (resolve the narrowest feature of H_u and the PSD).
        n_alias : int
            Alias bands k in [-n_alias, n_alias]: frequencies up to (n_alias + 1/2)/T. The
            terms fall as S(f) sinc^2(f T) ~ S(f) / (pi f T)^2.

        Returns
        -------
        ScienceSpectra
            S_y = sum_k S(|nu_k|) sinc^2(nu_k T) + S_n and
            X = sum_k S(|nu_k|) sinc^2(nu_k T) e^{-2 pi i nu_k (T + tau)}, nu_k = f + k/T
            (module docstring; ``docs/science_residual.rst``).
        """
        if int(n_freq) != n_freq or n_freq < 16:
            raise ValueError(f"n_freq must be an integer >= 16, got {n_freq!r}")
        if int(n_alias) != n_alias or n_alias < 0:
            raise ValueError(f"n_alias must be an integer >= 0, got {n_alias!r}")
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a Plant, got {type(plant).__name__}")
        ts, delay = plant.ts, plant.delay
        df = 0.5 / ts / int(n_freq)
        f = (np.arange(int(n_freq)) + 0.5) * df
        s_bar, cross, total = 0.0, 0.0, 0.0
        for k in range(-int(n_alias), int(n_alias) + 1):  # a loop over alias bands
            nu = f + k / ts
            s = np.asarray(psd(np.abs(nu)), dtype=float)
            box = s * np.sinc(nu * ts) ** 2
            s_bar = s_bar + box
            cross = cross + box * np.exp(-2j * np.pi * nu * (ts + delay))
            total = total + np.sum(s, axis=-1) * df
        shape = np.shape(s_bar)[:-1]
        sn = np.broadcast_to(np.asarray(noise_psd, dtype=float), shape)
        if not np.all(np.isfinite(sn)) or np.any(sn < 0):
            raise ValueError(f"noise_psd must be finite and >= 0, got {noise_psd!r}")
        var = total if variance is None else np.broadcast_to(np.asarray(variance, float), shape)
        return cls(plant, f, np.full(f.size, df), s_bar + sn[..., None], cross,
                   np.asarray(var, dtype=float), np.asarray(sn, dtype=float))

    @classmethod
    def from_measured(cls, f, psd, plant, noise_psd=None, tail=TailModel(), weights=None):
        """Spectra from measured (pseudo) open-loop PSDs and a power-law model above f_n.

        Parameters
        ----------
        f : ndarray (K,)
            Welch frequencies (Hz), k / (nperseg T), k = 1 .. nperseg/2 (DC dropped).
        psd : ndarray (K, ...)
            Measured one-sided PSD of each mode, noise included (frequency first, as
            :func:`~fastscc_ctrl.psd.welch_psd` returns it).
        plant : Plant
            Frame period T and delay tau.
        noise_psd : float or array_like (...), optional
            Known white noise PSD per mode; fitted with the tail if not given (:func:`fit_tail`).
        tail : TailModel
            The model of the continuous PSD above the fitted band.
        weights : ndarray (K,), optional
            Quadrature weights of the PSD's frequencies (Hz), e.g. a multitaper estimate's
            band widths; default the trapezoid rule of Welch bins,
            :func:`~fastscc_ctrl.psd.psd_weights`.

        Returns
        -------
        ScienceSpectra
            S_y = the measured PSD; X = P S_y + z^-(1+m) [kappa (S_y - S_n) + e^{-i theta a}
            sum_{k != 0} A |f + k/T|^-p sinc^2((f + k/T) T) (e^{-2 pi i k a} - 1)], with
            theta = 2 pi f T, kappa = e^{-i theta a} - (1 - a) - a e^{-i theta}; the variance
            integrates S = (S_y - S_n - tail aliases) / sinc^2(f T) below f_n and A f^-p above
            (``docs/science_residual.rst``, "From telemetry").
        """
        f = np.asarray(f, dtype=float)
        s_y = np.moveaxis(np.asarray(psd, dtype=float), 0, -1)
        if f.ndim != 1 or s_y.shape[-1] != f.size:
            raise ValueError(f"psd must have the frequencies ({f.size}) on its first axis, "
                             f"got shape {np.shape(psd)}")
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a Plant, got {type(plant).__name__}")
        plant = plant.with_model("discrete")
        ts, m, a = plant.ts, plant.m, plant.a
        amp, sn = fit_tail(f, psd, ts, tail, noise_psd)
        theta = 2 * np.pi * f * ts
        zm = np.exp(-1j * theta * (1 + m))
        s_turb = s_y - sn[..., None]  # not clipped: an unbiased estimate, negative in places
        kappa = np.exp(-1j * theta * a) - (1 - a) - a * np.exp(-1j * theta)
        cross = plant.response(f) * s_y + zm * kappa * s_turb
        if a > 0:
            alias = _aliased_power_law(f, ts, tail.slope, skip_zero=True, phase_a=a)
            cross = cross + zm * np.exp(-1j * theta * a) * amp[..., None] * alias
        w = psd_weights(f) if weights is None else np.asarray(weights, dtype=float)
        folded = _aliased_power_law(f, ts, tail.slope, skip_zero=True)
        s_low = (s_turb - amp[..., None] * folded) / np.sinc(f * ts) ** 2
        f_n = 0.5 / ts
        variance = np.sum(w * s_low, axis=-1) + amp * f_n ** (1 - tail.slope) / (tail.slope - 1)
        return cls(plant, f, w, s_y, cross, variance, sn)


def spectra_from_telemetry(series, loop, commands=None, estimator=DEFAULT_ESTIMATOR,
                           noise_psd=None, tail=TailModel()):
    """:class:`ScienceSpectra` of every mode of a telemetry record.

    The record goes through the package's one telemetry-to-spectrum pipeline
    (:func:`~fastscc_ctrl.spectra.open_loop_spectrum`); the spectra are those of its modes,
    flattened in C order (a cosine/sine pair is one mode: the pair shares one controller).

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        Modal telemetry, time on axis 0.
    loop : Plant or LoopModel
        A plant for open-loop telemetry, or the loop (controller per mode) that recorded it;
        closed-loop records are turned into pseudo open-loop data in the time domain.
    commands : ndarray or tuple, optional
        Recorded DM commands of a closed-loop record (like ``series``).
    estimator : Estimator
        The PSD estimator (:data:`~fastscc_ctrl.spectra.DEFAULT_ESTIMATOR` by default).
    noise_psd, tail
        As in :meth:`ScienceSpectra.from_measured`.

    Returns
    -------
    ScienceSpectra
    """
    spec = open_loop_spectrum(series, loop, commands, estimator, pair_sum_dtype=np.float64).spectrum
    plant = as_plant(loop)
    return ScienceSpectra.from_measured(spec.f, spec.flat().astype(float), plant, noise_psd, tail,
                                        weights=spec.weights)


def science_residual(loop, psd, noise_psd=0.0, variance=None, n_freq=2048, n_alias=32):
    """Exact within-frame mean square of the residual for a known continuous turbulence PSD.

    Parameters
    ----------
    loop : LoopModel
        The loop: frame period, delay and any linear controller C(z) (its shape broadcasts
        against the modes); the sampled loop is the discrete model's.
    psd : callable
        One-sided continuous PSD, ``psd(f)`` of shape ``mode shape + f.shape``.
    noise_psd : float or array_like
        One-sided white noise PSD per mode.
    variance, n_freq, n_alias
        As in :meth:`ScienceSpectra.from_psd`.

    Returns
    -------
    ndarray or float
        E[e^2] = E[phi^2] - 2 E[phi d] + E[u^2] (module docstring).

    Examples
    --------
    >>> import numpy as np
    >>> from fastscc_ctrl import Integrator, LoopModel
    >>> psd = lambda f: 1e-2 / (1 + (f / 5.0) ** 2)   # an Ornstein-Uhlenbeck-like mode
    >>> loop = LoopModel(0.004, 0.0, Integrator(0.0))
    >>> float(science_residual(loop, psd, variance=1e-2 * 5 * np.pi / 2))
    0.07853981633974483
    """
    if not isinstance(loop, LoopModel):
        raise ValueError(f"loop must be a LoopModel, got {type(loop).__name__}")
    spectra = ScienceSpectra.from_psd(psd, loop.plant, noise_psd, variance, n_freq, n_alias)
    return spectra.residual(loop.controller)[()]
