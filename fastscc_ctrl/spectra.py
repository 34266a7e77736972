"""From telemetry to the open-loop spectrum of every mode: one pipeline for every consumer.

Gain maps (:func:`fastscc_ctrl.optimize.optimize_gains`), the science objective and synthesis
(:func:`fastscc_ctrl.science.spectra_from_telemetry`), the adaptive loops
(:mod:`fastscc_ctrl.adaptive`) and the command line all turn telemetry into spectra here:

1. closed-loop telemetry becomes pseudo open-loop data (:mod:`fastscc_ctrl.pol`): in the time
   domain, POL_k = y_k + (DM average over frame k), with recorded or rebuilt commands, or in the
   frequency domain, PSD_CL / |H_rej|^2 (floored), both in the sampled (discrete-model) loop;
2. the PSD of each mode, or of each cosine/sine pair, is estimated by an :class:`Estimator`.

The default estimator is the whole-record sine multitaper (:func:`~fastscc_ctrl.psd.multitaper_psd`,
3 tapers): it resolves 1/(N T), which the slow, faint modes' loop bandwidths need. It was chosen
on known truths, for integrator maps (``tests/test_gains_truth.py``, ``reports/gains``) and for
synthesised controllers and the adaptive loops' blocks (``reports/estimators``, made by
``python sims/estimator_study.py``), against Welch segments of 256 and 1024 frames; the paper's
256-frame Welch (:data:`PAPER_ESTIMATOR`) is kept where a study reproduces the paper.
"""

from dataclasses import dataclass

import numpy as np

from .loop import LoopModel, Plant
from .pol import check_closed_loop_controller, pseudo_open_loop, pseudo_open_loop_psd
from .psd import DEFAULT_TAPERS, mode_psd

__all__ = ["Estimator", "DEFAULT_ESTIMATOR", "PAPER_ESTIMATOR", "OpenLoopSpectrum",
           "open_loop_spectrum", "POL_METHODS", "COMBINES"]

POL_METHODS = ("time", "psd")
COMBINES = ("sum", "amplitude")


@dataclass(frozen=True)
class Estimator:
    """How a PSD is estimated from a record.

    Parameters
    ----------
    nperseg : int or None
        None (default): the whole-record sine multitaper estimate with ``n_tapers`` tapers;
        an even integer >= 8: Welch's method with Hann segments of that many frames, 50 %
        overlap (the paper's estimator with 256).
    n_tapers : int
        Sine tapers of the multitaper estimate, in [1, 64].
    combine : {"sum", "amplitude"}
        For cosine/sine pairs: PSD(cos) + PSD(sin) (the pair's exact PSD), or the PSD of
        sqrt(cos^2 + sin^2) (the paper's sec. 3.2.1 step 2; :mod:`fastscc_ctrl.optimize`
        explains what it does to the gains).

    Examples
    --------
    >>> Estimator().method, Estimator(nperseg=256).method
    ('multitaper', 'welch')
    """

    nperseg: int = None
    n_tapers: int = DEFAULT_TAPERS
    combine: str = "sum"

    def __post_init__(self):
        if self.nperseg is not None:
            if isinstance(self.nperseg, bool) or int(self.nperseg) != self.nperseg \
                    or self.nperseg < 8 or self.nperseg % 2:
                raise ValueError(f"nperseg must be None (multitaper) or an even integer >= 8, "
                                 f"got {self.nperseg!r}")
            object.__setattr__(self, "nperseg", int(self.nperseg))
        if isinstance(self.n_tapers, bool) or int(self.n_tapers) != self.n_tapers \
                or not 1 <= self.n_tapers <= 64:
            raise ValueError(f"n_tapers must be an integer in [1, 64], got {self.n_tapers!r}")
        object.__setattr__(self, "n_tapers", int(self.n_tapers))
        if self.combine not in COMBINES:
            raise ValueError(f"combine must be one of {COMBINES}, got {self.combine!r}")

    @property
    def method(self):
        """``"multitaper"`` or ``"welch"``."""
        return "multitaper" if self.nperseg is None else "welch"

    def estimate(self, series, ts, pair_sum_dtype=np.float32):
        """The PSD of every mode (or pair) of ``series`` (:func:`~fastscc_ctrl.psd.mode_psd`).

        Parameters
        ----------
        series : ndarray (n_frames, ...) or tuple (cos, sin)
            Time on axis 0.
        ts : float
            Frame period (s).
        pair_sum_dtype : numpy dtype
            Precision of PSD(cos) + PSD(sin) for ``combine="sum"`` (each PSD is float32):
            float32 (the gain maps') or float64 (the science spectra's and the adaptive
            loops'; the sum is then exact).

        Returns
        -------
        Spectrum
        """
        if isinstance(series, tuple) and self.combine == "sum" and pair_sum_dtype != np.float32:
            sc, ss = (mode_psd(part, ts, self.nperseg, "sum", self.n_tapers) for part in series)
            return sc.with_psd(sc.psd.astype(pair_sum_dtype) + ss.psd.astype(pair_sum_dtype))
        return mode_psd(series, ts, self.nperseg, self.combine, self.n_tapers)

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {"method": self.method, "nperseg": self.nperseg, "n_tapers": self.n_tapers,
                "combine": self.combine}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict` (``method`` is implied by ``nperseg``).

        Parameters
        ----------
        d : dict

        Returns
        -------
        Estimator
        """
        return cls(d.get("nperseg"), d.get("n_tapers", DEFAULT_TAPERS), d.get("combine", "sum"))


#: The package's estimator wherever none is named (module docstring).
DEFAULT_ESTIMATOR = Estimator()
#: Gerard et al. 2018's: Welch, 256-frame Hann segments (to reproduce the paper).
PAPER_ESTIMATOR = Estimator(nperseg=256)


@dataclass(frozen=True)
class OpenLoopSpectrum:
    """The (pseudo) open-loop spectrum of a record, and how it was made.

    Parameters
    ----------
    spectrum : Spectrum
        PSD of every mode or pair (:class:`~fastscc_ctrl.psd.Spectrum`), frequency first.
    series : ndarray or tuple or None
        The (pseudo) open-loop series the PSD was estimated from; None on the frequency-domain
        route (PSD_CL / |H_rej|^2), which has no such series.
    path : str
        ``"open-loop"`` or which pseudo open-loop route was taken (for file headers).
    estimator : Estimator
        The estimator used.
    """

    spectrum: object
    series: object
    path: str
    estimator: Estimator


def _parts(x):
    return x if isinstance(x, tuple) else (x,)


def open_loop_spectrum(telemetry, loop, commands=None, estimator=DEFAULT_ESTIMATOR,
                       pol_method="time", pair_sum_dtype=np.float32):
    """The open-loop spectrum of every mode from open- or closed-loop telemetry.

    Parameters
    ----------
    telemetry : ndarray (n_frames, ...) or tuple (cos, sin)
        Modal telemetry, time on axis 0; a (cos, sin) tuple for Fourier-mode pairs.
    loop : Plant or LoopModel
        A plant for open-loop telemetry; for closed-loop telemetry the loop that recorded it
        (its controller, one per mode or broadcast, in loop-gain units: an optical gain is
        already in it). The closed loop must be stable in the sampled (discrete-model) loop.
    commands : ndarray or tuple, optional
        Recorded DM commands of a closed-loop record (the layout of ``telemetry``).
    estimator : Estimator
        The PSD estimator (default :data:`DEFAULT_ESTIMATOR`).
    pol_method : {"time", "psd"}
        Pseudo open loop without recorded commands: commands rebuilt from the measurements
        by the loop's controller (time domain, default) or PSD_CL / |H_rej|^2 (floored).
    pair_sum_dtype : numpy dtype
        Precision of a pair's summed PSD (:meth:`Estimator.estimate`).

    Returns
    -------
    OpenLoopSpectrum

    Examples
    --------
    >>> import numpy as np
    >>> y = np.random.default_rng(0).standard_normal((1024, 3))
    >>> s = open_loop_spectrum(y, Plant(0.004, 0.001)).spectrum
    >>> s.method, s.psd.shape[1:]
    ('multitaper', (3,))
    """
    if not isinstance(estimator, Estimator):
        raise ValueError(f"estimator must be an Estimator, got {type(estimator).__name__}")
    if pol_method not in POL_METHODS:
        raise ValueError(f"pol_method must be one of {POL_METHODS}, got {pol_method!r}")
    parts = _parts(telemetry)
    if isinstance(loop, Plant):
        if commands is not None:
            raise ValueError("commands need the loop that recorded them (a LoopModel), not a Plant")
        plant, path = loop, "open-loop"
    elif isinstance(loop, LoopModel):
        loop = loop.with_model("discrete")  # the real, sampled loop
        plant = loop.plant
        check_closed_loop_controller(loop)
        if commands is not None:
            cmd = _parts(commands)
            if len(cmd) != len(parts):
                raise ValueError("commands must be pairs (cos, sin) exactly when the telemetry is")
            parts = tuple(pseudo_open_loop(y, plant, commands=c) for y, c in zip(parts, cmd))
            path = "pseudo-open-loop (time domain, recorded DM commands)"
        elif pol_method == "time":
            parts = tuple(pseudo_open_loop(y, loop) for y in parts)
            path = "pseudo-open-loop (time domain, DM commands rebuilt from the measurements)"
        else:
            path = "pseudo-open-loop (PSD_CL / |H_rej|^2, floored)"
    else:
        raise ValueError(f"loop must be a Plant (open-loop telemetry) or the LoopModel that "
                         f"recorded it, got {type(loop).__name__}")
    series = parts if len(parts) == 2 else parts[0]
    spec = estimator.estimate(series, plant.ts, pair_sum_dtype)
    if path.startswith("pseudo-open-loop (PSD"):
        spec = spec.with_psd(pseudo_open_loop_psd(spec.f, spec.psd, loop))
        series = None
    return OpenLoopSpectrum(spec, series, path, estimator)
