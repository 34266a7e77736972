"""The loop of a modal focal-plane DM control: the plant and the loop object.

One convention everywhere (:doc:`/architecture`, "The loop model"): T = frame period (s),
tau = delay (s) from the end of a WFS integration to the DM update, f in Hz,
z = exp(2 pi i f T), controller C(z) = B(z^-1) / A(z^-1) (any linear controller,
:mod:`fastscc_ctrl.controllers`; integrators g / (1 - l z^-1) have closed forms).

A :class:`Plant` holds (T, tau, model), validated once, and is the only place where the
plant P(f) (everything but the controller) is written down:

- ``hybrid`` (Gerard et al. 2018 section 3.2.1; Roddier, *Adaptive Optics in Astronomy*,
  ch. 5; Madec 1999): P(f) = exp(-2 pi i f tau) [(1 - z^-1) / (2 pi i f T)]^2,
  WFS box integration x DM zero-order hold x pure delay.
- ``discrete`` (exact sampled-data model of the frame-averaged measurement): with
  tau = (m + a) T, integer m >= 0 and 0 <= a < 1, P(z) = z^-(1+m) ((1 - a) + a z^-1).

A :class:`LoopModel` is a plant and a controller. H_OL = C P, H_rej = 1 / (1 + H_OL),
H_n = H_OL / (1 + H_OL) (so H_rej + H_n = 1) and H_u = C / (1 + C P) (measurement to
command). All are evaluated in the form H_rej = A / (A + B P) (A, B: the controller's
denominator and numerator at z^-1), which stays finite at a pole of the controller such as
the integrator's at f = 0.
"""

from dataclasses import dataclass, field

import numpy as np

from .controllers import Integrator, LinearController, as_controller, controller_from_dict

__all__ = [
    "Plant",
    "LoopModel",
    "MODELS",
    "DEFAULT_MODEL",
    "MAX_DELAY_FRAMES",
    "as_loop",
    "as_plant",
    "HasPlant",
]

MODELS = ("hybrid", "discrete")
#: The model a :class:`Plant` gets when none is named: the exact model of the sampled loop
#: (stability from its poles; paper eq. 2 is the true frame residual in it). Name
#: ``"hybrid"`` to reproduce the paper's margins.
DEFAULT_MODEL = "discrete"
#: Longest delay accepted, in frames (a loop with more is no fast loop).
MAX_DELAY_FRAMES = 1000


def _number(value, name):
    try:
        return float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None


@dataclass(frozen=True)
class Plant:
    """Everything in the loop but the controller: frame period, delay and model.

    Parameters
    ----------
    ts : float
        Frame period T (s), in [1e-9, 1e4].
    delay : float
        Delay tau (s) from the end of a frame's integration to the DM update, in
        [0, 1000 ts]. Delays longer than one frame are allowed.
    model : {"discrete", "hybrid"}
        Loop model (module docstring); default :data:`DEFAULT_MODEL` (``"discrete"``).

    Attributes
    ----------
    m : int
        Whole frames of delay, tau = (m + a) T (a ratio within 1e-9 of an integer is that
        integer, so tau = 2 T gives m = 2, a = 0).
    a : float
        Fraction of a frame of delay, in [0, 1).

    Examples
    --------
    >>> p = Plant(0.004, 0.001)
    >>> p.model, p.m, p.a, p.nyquist_hz
    ('discrete', 0, 0.25, 125.0)
    >>> p.coefficients()
    array([0.  , 0.75, 0.25])
    """

    ts: float
    delay: float
    model: str = DEFAULT_MODEL
    m: int = field(init=False, repr=False, compare=False)
    a: float = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        ts, delay = _number(self.ts, "ts"), _number(self.delay, "delay")
        if not np.isfinite(ts) or not 1e-9 <= ts <= 1e4:
            raise ValueError(f"ts must be in [1e-9, 1e4] s, got {ts}")
        if not np.isfinite(delay) or not 0 <= delay <= MAX_DELAY_FRAMES * ts:
            raise ValueError(f"delay must be in [0, {MAX_DELAY_FRAMES} ts] = [0, "
                             f"{MAX_DELAY_FRAMES * ts:g}] s, got {delay}")
        if self.model not in MODELS:
            raise ValueError(f"model must be one of {MODELS}, got {self.model!r}")
        ratio = delay / ts
        m = int(np.floor(ratio + 1e-9))
        a = ratio - m
        for name, value in (("ts", ts), ("delay", delay), ("m", m),
                            ("a", 0.0 if abs(a) < 1e-9 else float(a))):
            object.__setattr__(self, name, value)

    @property
    def nyquist_hz(self):
        """Nyquist frequency f_n = 1 / (2 T) (Hz)."""
        return 0.5 / self.ts

    def with_model(self, model):
        """The same frame period and delay in another model.

        Parameters
        ----------
        model : {"discrete", "hybrid"}

        Returns
        -------
        Plant
        """
        return self if model == self.model else Plant(self.ts, self.delay, model)

    def zinv(self, f):
        """z^-1 = exp(-2 pi i f T) at the frequencies ``f`` (Hz).

        Parameters
        ----------
        f : array_like

        Returns
        -------
        ndarray of complex, shape of ``f``
        """
        return np.exp(-2j * np.pi * np.asarray(f, dtype=float) * self.ts)

    def coefficients(self):
        """The discrete plant P(z) = sum_k p_k z^-k, in ascending powers of z^-1.

        p = (0, ..., 0, 1 - a, a) with 1 + m leading zeros (the trailing ``a`` only when
        a > 0): the DM command computed from frame k is applied tau after that frame, and a
        frame measures the DM averaged over its integration window. Whatever the model, this
        is the sampled loop (closed-loop poles, time-domain recursions, pseudo open loop).

        Returns
        -------
        ndarray (m + 2,) or (m + 3,)
        """
        tail = [1.0 - self.a, self.a] if self.a > 0 else [1.0]
        return np.r_[np.zeros(1 + self.m), tail]

    def response(self, f):
        """P(f) of this plant's model.

        ::

            hybrid:   P(f) = exp(-2 pi i f tau) [(1 - z^-1) / (2 pi i f T)]^2
                           = exp(-2 pi i f (tau + T)) sinc^2(f T)
            discrete: P(f) = z^-(1+m) ((1 - a) + a z^-1),

        using (1 - exp(-i w T)) / (i w T) = exp(-i w T / 2) sinc(f T), finite at f = 0.

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape of ``f``

        References
        ----------
        Gerard et al. 2018, section 3.2.1; Madec 1999 (Roddier ed., ch. 6) for the WFS and
        zero-order-hold terms.
        """
        f = np.asarray(f, dtype=float)
        if self.model == "hybrid":
            return np.exp(-2j * np.pi * f * (self.delay + self.ts)) * np.sinc(f * self.ts) ** 2
        zinv = self.zinv(f)
        return zinv ** (1 + self.m) * ((1.0 - self.a) + self.a * zinv)

    def integrator_terms(self, f, gain, leak=1.0):
        """Elementwise (broadcast, not outer) pieces of an integrator's loop.

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).
        gain, leak : float or ndarray
            Integrator gain and leak, broadcast elementwise against ``f``.

        Returns
        -------
        d, gp : ndarray of complex
            d = 1 - l z^-1 (the controller's denominator) and g P(f), so that H_OL = gP/d,
            H_rej = d/(d + gP) and H_n = gP/(d + gP).
        """
        f = np.asarray(f, dtype=float)
        return 1.0 - leak * self.zinv(f), gain * self.response(f)

    def terms(self, controller, f):
        """Pieces (A, B P) of the loop of any controller, outer over controller and frequency.

        The integrators' closed form is used when the controller's transfer function is one
        (:meth:`~fastscc_ctrl.controllers.LinearController.integrator_form`).

        Parameters
        ----------
        controller : LinearController
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        d, bp : ndarray of complex, shape ``controller.shape + f.shape``
            d = A(z^-1) and bp = B(z^-1) P(f), so that H_OL = bp/d, H_rej = d/(d + bp) and
            H_n = bp/(d + bp).
        """
        f = np.asarray(f, dtype=float)
        integ = controller.integrator_form()
        if integ is not None:
            g, l = integ.params_for(f.ndim)
            return self.integrator_terms(f, g, l)
        num, den = controller.num_den(self.zinv(f))
        return den, num * self.response(f)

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

    def to_control(self):
        """The discrete plant as a python-control transfer function (dt = ts).

        P(z) = ((1 - a) z + a) / z^(m + 2) (or 1 / z^(m + 1) for a = 0), whatever the model:
        the hybrid model has no rational form.

        Returns
        -------
        control.TransferFunction
        """
        import control

        num = [1.0 - self.a, self.a] if self.a > 0 else [1.0]
        return control.TransferFunction(num, np.r_[1.0, np.zeros(self.m + 1 + (self.a > 0))],
                                        dt=self.ts)

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {"ts": self.ts, "delay": self.delay, "model": self.model}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        Plant
        """
        return cls(d["ts"], d["delay"], d.get("model", DEFAULT_MODEL))


class HasPlant:
    """The frame period and delay of an object that holds a :class:`Plant` as ``plant``."""

    @property
    def ts(self):
        """Frame period T (s)."""
        return self.plant.ts

    @property
    def delay(self):
        """Delay tau (s)."""
        return self.plant.delay


@dataclass(frozen=True, init=False, eq=False)
class LoopModel(HasPlant):
    """A modal DM control loop: a plant and a controller.

    ``LoopModel(plant, controller)``, or the shorthand
    ``LoopModel(ts, delay, controller, model=...)`` that builds the :class:`Plant`.

    Parameters
    ----------
    *args
        ``(plant[, controller])`` or ``(ts, delay[, controller[, model]])``, positionally.
    plant : Plant
        Frame period, delay and model (validated there).
    controller : LinearController or float or array_like, optional
        Any controller of :mod:`fastscc_ctrl.controllers` (``FilterController``,
        ``Integrator``, ``LeakyIntegrator``) or integrator gains; it may hold one controller
        per mode, and every transfer function then carries the controller's shape in front
        of the frequency axes. Default ``Integrator(0.5)``.
    ts, delay, model
        Instead of ``plant``: the arguments of :class:`Plant` (also by keyword).

    Examples
    --------
    >>> import numpy as np
    >>> loop = LoopModel(0.004, 0.001, Integrator(np.array([0.2, 1.1])))
    >>> loop.h_rej(np.linspace(1, 125, 5)).shape
    (2, 5)
    >>> loop == LoopModel(Plant(0.004, 0.001), Integrator(np.array([0.2, 1.1])))
    True
    """

    plant: Plant
    controller: LinearController

    def __init__(self, *args, plant=None, controller=None, ts=None, delay=None, model=None):
        if args and isinstance(args[0], Plant):
            if len(args) > 2 or plant is not None or ts is not None or delay is not None:
                raise ValueError("give LoopModel(plant, controller) or "
                                 "LoopModel(ts, delay, controller, model)")
            plant = args[0]
            if len(args) == 2:
                controller = args[1]
        elif plant is not None:
            if args or ts is not None or delay is not None:
                raise ValueError("give either plant or ts and delay, not both")
        else:
            if len(args) > 4:
                raise ValueError(f"LoopModel takes at most 4 positional arguments, got {len(args)}")
            names = ("ts", "delay", "controller", "model")
            given = dict(zip(names, args))
            for name, value in (("ts", ts), ("delay", delay), ("controller", controller),
                                ("model", model)):
                if value is not None:
                    if name in given:
                        raise ValueError(f"{name} given twice")
                    given[name] = value
            if "ts" not in given or "delay" not in given:
                raise ValueError("LoopModel needs a plant, or ts and delay")
            controller = given.get("controller")
            plant = Plant(given["ts"], given["delay"], given.get("model", DEFAULT_MODEL))
            model = None
        if model is not None and model != plant.model:
            raise ValueError(f"model {model!r} disagrees with the plant's {plant.model!r}")
        if not isinstance(plant, Plant):
            raise ValueError(f"plant must be a Plant, got {type(plant).__name__}")
        if controller is None:
            controller = Integrator(0.5)
        elif not isinstance(controller, LinearController):
            try:
                controller = as_controller(controller)
            except (TypeError, ValueError):
                raise ValueError("controller must be a FilterController, Integrator, "
                                 "LeakyIntegrator or integrator gains, got "
                                 f"{type(controller).__name__}") from None
        object.__setattr__(self, "plant", plant)
        object.__setattr__(self, "controller", controller)

    def __eq__(self, other):
        """Same plant and same controller (a bool)."""
        if not isinstance(other, LoopModel):
            return NotImplemented
        return self.plant == other.plant and bool(self.controller == other.controller)

    def __hash__(self):
        return hash((self.plant, self.controller))

    @property
    def model(self):
        """Loop model, ``"hybrid"`` or ``"discrete"``."""
        return self.plant.model

    @property
    def nyquist_hz(self):
        """Nyquist frequency f_n = 1 / (2 T) (Hz)."""
        return self.plant.nyquist_hz

    @property
    def integrator(self):
        """The controller as an (leaky) integrator if its transfer function is one, else None.

        Read from the coefficients (:meth:`~fastscc_ctrl.controllers.LinearController.integrator_form`):
        ``Integrator(1.1)`` and ``Integrator(1.1).as_filter()`` both have one.
        """
        return self.controller.integrator_form()

    @property
    def is_integrator(self):
        """Whether the controller is an (leaky) integrator, with the fast closed forms."""
        return self.integrator is not None

    @property
    def gain(self):
        """The (leaky) integrator's gain (scalar or array)."""
        return self._integrator_param("gain")

    @property
    def leak(self):
        """The (leaky) integrator's leak (1 for an integrator)."""
        return self._integrator_param("leak")

    def _integrator_param(self, name):
        integ = self.integrator
        if integ is None:
            raise AttributeError(f"{name} is defined for integrators only; this loop's "
                                 f"controller is a {type(self.controller).__name__}")
        return getattr(integ, name)

    def with_controller(self, controller):
        """A copy with another controller.

        Parameters
        ----------
        controller : LinearController or float or array_like
            Or integrator gains.

        Returns
        -------
        LoopModel
        """
        return LoopModel(self.plant, controller)

    def with_model(self, model):
        """A copy in another loop model.

        Parameters
        ----------
        model : {"discrete", "hybrid"}

        Returns
        -------
        LoopModel
        """
        return LoopModel(self.plant.with_model(model), self.controller)

    def terms(self, f):
        """Pieces (A, B P) of the loop at ``f`` (:meth:`Plant.terms`).

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        d, bp : ndarray of complex, shape ``controller.shape + f.shape``
        """
        return self.plant.terms(self.controller, f)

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
        d, gp = self.terms(f)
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
        d, gp = self.terms(f)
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
        d, gp = self.terms(f)
        return gp / (d + gp)

    def h_u(self, f):
        """Command transfer function H_u = C / (1 + C P) = B / (A + B P).

        From the measurement's input (turbulence plus noise) to the DM command: u = H_u
        (phi + n) in the discrete model, and H_n = P H_u.

        Parameters
        ----------
        f : array_like
            Frequencies (Hz).

        Returns
        -------
        ndarray of complex, shape ``controller.shape + f.shape``
        """
        f = np.asarray(f, dtype=float)
        num, den = self.controller.num_den(self.plant.zinv(f))
        return num / (den + num * self.plant.response(f))

    def characteristic_polynomial(self):
        """Closed-loop characteristic polynomial of the sampled loop, descending powers of z.

        With x = z^-1, 1 + C P = 0 reads A(x) + B(x) P(x) = 0 with P(x) the discrete plant's
        polynomial (:meth:`Plant.coefficients`); its coefficients c_0..c_N in ascending
        powers of x are those of z^N (...) in descending powers of z, c_0 = a_0 != 0. The
        model is ignored: the sampled loop is the discrete one.

        Returns
        -------
        ndarray (*controller.shape, N + 1)
        """
        bb, aa = self.controller.coefficients()
        p = self.plant.coefficients()
        bp = np.zeros(bb.shape[:-1] + (bb.shape[-1] + p.size - 1,))
        for j in np.flatnonzero(p):
            bp[..., j:j + bb.shape[-1]] += p[j] * bb
        n = max(bp.shape[-1], aa.shape[-1])
        out = np.zeros(np.broadcast_shapes(bp.shape[:-1], aa.shape[:-1]) + (n,))
        out[..., :aa.shape[-1]] += aa
        out[..., :bp.shape[-1]] += bp
        return out

    def margins(self, n_grid=4096):
        """Stability margins of every loop (:func:`fastscc_ctrl.margins.margins`).

        Parameters
        ----------
        n_grid : int
            Bracketing grid size over (0, f_n].

        Returns
        -------
        Margins
        """
        from .margins import margins

        return margins(self, n_grid=n_grid)

    def frequencies(self, n=4096):
        """A grid of frequencies uniform in (0, f_n], ending at Nyquist (:meth:`Plant.frequencies`).

        Parameters
        ----------
        n : int
            Number of frequencies.

        Returns
        -------
        ndarray (n,)
            Frequencies (Hz).
        """
        return self.plant.frequencies(n)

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
            return self.controller.to_control(self.ts) * self.plant.to_control()
        f = self.frequencies(n)
        return control.FrequencyResponseData(self.h_ol(f), 2 * np.pi * f)

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {**self.plant.to_dict(), "controller": self.controller.to_dict()}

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
        return cls(Plant.from_dict(d), controller_from_dict(d["controller"]))


def as_loop(loop, controller=None):
    """A :class:`LoopModel` from a loop, or from a plant and a controller.

    Parameters
    ----------
    loop : LoopModel or Plant
        A loop (returned as it is, or with ``controller`` if given) or a plant.
    controller : LinearController or float or array_like, optional
        The controller (or integrator gains) to put in the loop.

    Returns
    -------
    LoopModel
    """
    if isinstance(loop, LoopModel):
        return loop if controller is None else loop.with_controller(controller)
    if isinstance(loop, Plant):
        return LoopModel(loop, controller)
    raise ValueError(f"loop must be a LoopModel or a Plant, got {type(loop).__name__}")


def as_plant(plant, model=None):
    """The :class:`Plant` of a plant or a loop, in ``model`` if given.

    Parameters
    ----------
    plant : Plant or LoopModel
        A plant, or a loop whose plant is taken (its controller is ignored).
    model : {"discrete", "hybrid"}, optional
        The model to put the plant in (the sampled loop is ``"discrete"``).

    Returns
    -------
    Plant
    """
    if isinstance(plant, LoopModel):
        plant = plant.plant
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a Plant or a LoopModel, got {type(plant).__name__}")
    return plant if model is None else plant.with_model(model)
