"""Loop transfer functions of a modal focal-plane DM control loop.

One convention everywhere (``../shared/DESIGN.md``, "The loop model"): T = frame period (s),
tau = delay (s) from the end of a WFS integration to the DM update, f in Hz,
z = exp(2 pi i f T), controller C(z) = B(z^-1) / A(z^-1) (any linear controller,
:mod:`fastscc_ctrl.controllers`; integrators g / (1 - l z^-1) have closed forms).

- ``hybrid`` (Gerard et al. 2018 section 3.2.1; Roddier, *Adaptive Optics in Astronomy*,
  ch. 5; Madec 1999): H_OL(f) = C(z) exp(-2 pi i f tau) [(1 - z^-1) / (2 pi i f T)]^2,
  WFS box integration x DM zero-order hold x pure delay x controller.
- ``discrete`` (exact sampled-data model of the frame-averaged measurement): with
  tau = (m + a) T, integer m >= 0 and 0 <= a < 1,
  H_OL(z) = C(z) z^-(1+m) ((1 - a) + a z^-1).

H_rej = 1 / (1 + H_OL), H_n = H_OL / (1 + H_OL), so H_rej + H_n = 1. All three are evaluated
in the form H_rej = A / (A + B P) (A, B: the controller's denominator and numerator at
z^-1), which stays finite at a pole of the controller such as the integrator's at f = 0.
"""

from dataclasses import dataclass, field

import numpy as np

from .controllers import Integrator, LinearController, _IntegratorBase, controller_from_dict

__all__ = [
    "LoopModel",
    "MODELS",
    "MAX_DELAY_FRAMES",
    "plant_hybrid",
    "plant_discrete",
    "split_delay",
    "loop_terms",
    "controller_terms",
]

MODELS = ("hybrid", "discrete")
#: Longest delay accepted, in frames (a loop with more is no fast loop).
MAX_DELAY_FRAMES = 1000


def split_delay(ts, delay):
    """Split tau = (m + a) T into a whole number of frames m and a fraction 0 <= a < 1.

    A ratio within 1e-9 of an integer is taken as that integer, so that tau = 2 T gives
    (2, 0.0) and not (1, 0.9999999999999998).

    Parameters
    ----------
    ts, delay : float
        Frame period T and delay tau (s).

    Returns
    -------
    m : int
        Whole frames of delay, >= 0.
    a : float
        Fraction of a frame, in [0, 1).
    """
    ratio = delay / ts
    m = int(np.floor(ratio + 1e-9))
    a = ratio - m
    return m, (0.0 if abs(a) < 1e-9 else float(a))


def plant_hybrid(f, ts, delay):
    """Everything but the controller in the hybrid model.

    ::

        P(f) = exp(-2 pi i f tau) [(1 - z^-1) / (2 pi i f T)]^2
             = exp(-2 pi i f (tau + T)) sinc^2(f T),

    using (1 - exp(-i w T)) / (i w T) = exp(-i w T / 2) sinc(f T), finite at f = 0.

    Parameters
    ----------
    f : array_like
        Frequencies (Hz).
    ts, delay : float
        Frame period and delay (s).

    Returns
    -------
    ndarray of complex, shape of ``f``

    References
    ----------
    Gerard et al. 2018, section 3.2.1; Madec 1999 (Roddier ed., ch. 6) for the WFS and
    zero-order-hold terms.
    """
    f = np.asarray(f, dtype=float)
    return np.exp(-2j * np.pi * f * (delay + ts)) * np.sinc(f * ts) ** 2


def plant_discrete(f, ts, delay):
    """Everything but the controller in the exact sampled-data model.

    P(z) = z^-(1+m) ((1 - a) + a z^-1) with tau = (m + a) T: a frame measures the average of
    the DM over its integration window, and the DM command computed from frame k is applied
    tau after the end of that frame (DESIGN.md, "The loop model").

    Parameters
    ----------
    f : array_like
        Frequencies (Hz).
    ts, delay : float
        Frame period and delay (s).

    Returns
    -------
    ndarray of complex, shape of ``f``
    """
    f = np.asarray(f, dtype=float)
    m, a = split_delay(ts, delay)
    zinv = np.exp(-2j * np.pi * f * ts)
    return zinv ** (1 + m) * ((1.0 - a) + a * zinv)


_PLANTS = {"hybrid": plant_hybrid, "discrete": plant_discrete}


def loop_terms(f, ts, delay, model, gain, leak):
    """Elementwise (broadcast, not outer) pieces of the loop.

    The integrators' closed form of :func:`controller_terms`.

    Parameters
    ----------
    f : array_like
        Frequencies (Hz).
    ts, delay : float
        Frame period and delay (s).
    model : {"hybrid", "discrete"}
    gain, leak : float or ndarray
        Integrator gain and leak, broadcast elementwise against ``f``.

    Returns
    -------
    d, gp : ndarray of complex
        d = 1 - l z^-1 (the controller's denominator) and g P(f), so that H_OL = gP/d,
        H_rej = d/(d + gP) and H_n = gP/(d + gP).
    """
    f = np.asarray(f, dtype=float)
    d = 1.0 - leak * np.exp(-2j * np.pi * f * ts)
    return d, gain * _PLANTS[model](f, ts, delay)


def controller_terms(controller, f, ts, delay, model):
    """Pieces (A, B P) of the loop of any controller, outer over controller and frequency.

    Parameters
    ----------
    controller : LinearController
    f : ndarray
        Frequencies (Hz).
    ts, delay : float
        Frame period and delay (s).
    model : {"hybrid", "discrete"}

    Returns
    -------
    d, bp : ndarray of complex, shape ``controller.shape + f.shape``
        d = A(z^-1) and bp = B(z^-1) P(f), so that H_OL = bp/d, H_rej = d/(d + bp) and
        H_n = bp/(d + bp).
    """
    f = np.asarray(f, dtype=float)
    if isinstance(controller, _IntegratorBase):
        g, l = controller.params_for(f.ndim)
        return loop_terms(f, ts, delay, model, g, l)
    num, den = controller.num_den(np.exp(-2j * np.pi * f * ts))
    return den, num * _PLANTS[model](f, ts, delay)


@dataclass(frozen=True)
class LoopModel:
    """A modal DM control loop: frame period, delay, controller and model.

    Parameters
    ----------
    ts : float
        Frame period T (s), in [1e-9, 1e4].
    delay : float
        Delay tau (s) from the end of a frame's integration to the DM update, in
        [0, 1000 ts]. Delays longer than one frame are allowed.
    controller : LinearController
        Any controller of :mod:`fastscc_ctrl.controllers` (``FilterController``,
        ``Integrator``, ``LeakyIntegrator``); it may hold one controller per mode, and every
        transfer function then carries the controller's shape in front of the frequency axes.
    model : {"hybrid", "discrete"}
        Loop model (module docstring). Default ``"hybrid"``, the paper's.

    Examples
    --------
    >>> import numpy as np
    >>> loop = LoopModel(0.004, 0.001, Integrator(np.array([0.2, 1.1])))
    >>> loop.h_rej(np.linspace(1, 125, 5)).shape
    (2, 5)
    """

    ts: float
    delay: float
    controller: object = field(default_factory=lambda: Integrator(0.5))
    model: str = "hybrid"

    def __post_init__(self):
        for name in ("ts", "delay"):
            try:
                value = float(getattr(self, name))
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a number, got {getattr(self, name)!r}") from None
            object.__setattr__(self, name, value)
        if not np.isfinite(self.ts) or not 1e-9 <= self.ts <= 1e4:
            raise ValueError(f"ts must be in [1e-9, 1e4] s, got {self.ts}")
        if not np.isfinite(self.delay) or not 0 <= self.delay <= MAX_DELAY_FRAMES * self.ts:
            raise ValueError(f"delay must be in [0, {MAX_DELAY_FRAMES} ts] = [0, "
                             f"{MAX_DELAY_FRAMES * self.ts:g}] s, got {self.delay}")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        if not isinstance(self.controller, LinearController):
            raise ValueError("controller must be a FilterController, Integrator or "
                             f"LeakyIntegrator, got {type(self.controller).__name__}")

    @property
    def nyquist_hz(self):
        """Nyquist frequency f_n = 1 / (2 T) (Hz)."""
        return 0.5 / self.ts

    @property
    def is_integrator(self):
        """Whether the controller is an (leaky) integrator, with the fast closed forms."""
        return isinstance(self.controller, _IntegratorBase)

    @property
    def gain(self):
        """The (leaky) integrator's gain (scalar or array)."""
        return self._integrator_param("gain")

    @property
    def leak(self):
        """The (leaky) integrator's leak (1 for an integrator)."""
        return self._integrator_param("leak")

    def _integrator_param(self, name):
        if not self.is_integrator:
            raise AttributeError(f"{name} is defined for integrators only; this loop's "
                                 f"controller is a {type(self.controller).__name__}")
        return getattr(self.controller, name)

    def with_controller(self, controller):
        """A copy with another controller.

        Parameters
        ----------
        controller : LinearController

        Returns
        -------
        LoopModel
        """
        return LoopModel(self.ts, self.delay, controller, self.model)

    def plant(self, f):
        """Everything but the controller, P(f).

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape of ``f``
        """
        return _PLANTS[self.model](f, self.ts, self.delay)

    def _terms(self, f):
        return controller_terms(self.controller, f, self.ts, self.delay, self.model)

    def h_ol(self, f):
        """Open-loop transfer function H_OL(f) = C(z) P(f).

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape ``controller.shape + f.shape``
            Infinite at a pole of the controller (f = 0 for the integrator).
        """
        d, gp = self._terms(f)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(d == 0, np.inf + 0j, gp / np.where(d == 0, 1, d))

    def h_rej(self, f):
        """Rejection transfer function H_rej = 1 / (1 + H_OL).

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape ``controller.shape + f.shape``
        """
        d, gp = self._terms(f)
        return d / (d + gp)

    def h_n(self, f):
        """Noise transfer function H_n = H_OL / (1 + H_OL) = 1 - H_rej.

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape ``controller.shape + f.shape``
        """
        d, gp = self._terms(f)
        return gp / (d + gp)

    def frequencies(self, n=4096):
        """A grid of frequencies uniform in (0, f_n], ending at Nyquist.

        Parameters
        ----------
        n : int
            Number of frequencies.

        Returns
        -------
        ndarray (n,)
            Frequencies (Hz).
        """
        return self.nyquist_hz * np.arange(1, n + 1) / n

    def to_control(self, n=20000):
        """The loop as a python-control object.

        Parameters
        ----------
        n : int
            Number of frequencies of the hybrid model's frequency response (uniform in
            (0, f_n], ending at Nyquist). Ignored for the discrete model.

        Returns
        -------
        control.TransferFunction or control.FrequencyResponseData
            Discrete model: H_OL(z) = C(z) ((1-a) z + a) / z^(m+2) with dt = ts (the product
            of the controller's and the plant's transfer functions).
            Hybrid model: its frequency response on ``n`` points, omega in rad/s.
        """
        import control

        if self.controller.shape != ():
            raise ValueError("to_control needs one controller (shape ()); use with_controller")
        if self.model == "discrete":
            m, a = split_delay(self.ts, self.delay)
            num = [1.0 - a, a] if a > 0 else [1.0]
            plant = control.TransferFunction(num, np.r_[1.0, np.zeros(m + 1 + (a > 0))],
                                             dt=self.ts)
            return self.controller.to_control(self.ts) * plant
        f = self.frequencies(n)
        return control.FrequencyResponseData(self.h_ol(f), 2 * np.pi * f)

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {
            "ts": self.ts,
            "delay": self.delay,
            "model": self.model,
            "controller": self.controller.to_dict(),
        }

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        LoopModel
        """
        return cls(d["ts"], d["delay"], controller_from_dict(d["controller"]), d["model"])
