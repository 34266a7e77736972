"""Modal controllers of the DM loop: any linear filter, with integrators as special cases.

A controller is a discrete transfer function per mode,

    C(z) = B(z^-1) / A(z^-1) = (b_0 + b_1 z^-1 + ... ) / (a_0 + a_1 z^-1 + ...),

acting on the measurements y_k to give the DM commands u_k through the difference equation
sum_j a_j u_{k-j} = sum_j b_j y_{k-j} (Åström & Wittenmark, *Computer-Controlled Systems*,
3rd ed., ch. 2). Coefficients are in ascending powers of z^-1 and carry the mode axes in
front: ``b`` of shape (..., nb) and ``a`` of shape (..., na), broadcast against each other.

The integrator C(z) = g / (1 - z^-1) and the leaky integrator g / (1 - l z^-1) (Gerard et al.
2018, section 3.2.1; Dessenne et al. 1999 for the leak) are such controllers with b = [g] and
a = [1, -l]; they keep closed forms that the loop core uses as fast paths.
"""

from dataclasses import dataclass

import numpy as np

__all__ = [
    "LinearController",
    "FilterController",
    "FilterState",
    "Integrator",
    "LeakyIntegrator",
    "as_controller",
    "controller_from_dict",
    "polyval_zinv",
    "fir_columns",
    "conv_rows",
    "difference_recursion",
]


def _as_param(value, name):
    arr = np.asarray(value, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return float(arr) if arr.ndim == 0 else arr


def _check_gain(gain):
    gain = _as_param(gain, "gain")
    if np.any(np.asarray(gain) < 0):
        raise ValueError(f"gain must be >= 0, got {np.min(gain)}")
    return gain


def _check_leak(leak):
    leak = _as_param(leak, "leak")
    arr = np.asarray(leak)
    if np.any(arr <= 0) or np.any(arr > 1):
        raise ValueError(f"leak must be in (0, 1], got {arr.min() if arr.size else leak}")
    return leak


def polyval_zinv(coeffs, zinv):
    """sum_k c_k zinv^k by Horner's rule, with the coefficients' leading axes in front.

    Parameters
    ----------
    coeffs : ndarray (..., K)
        Coefficients in ascending powers of z^-1.
    zinv : ndarray
        Points z^-1; broadcast against ``coeffs[..., 0]`` after it gets ``zinv.ndim``
        trailing unit axes.

    Returns
    -------
    ndarray of complex, shape ``coeffs.shape[:-1] + zinv.shape`` (broadcast)
    """
    c = np.moveaxis(np.asarray(coeffs), -1, 0)
    c = c.reshape(c.shape + (1,) * np.ndim(zinv))
    out = c[-1] * np.ones(np.shape(zinv), dtype=complex)
    for k in range(c.shape[0] - 2, -1, -1):
        out = out * zinv + c[k]
    return out


class LinearController:
    """Interface shared by every controller: C(z) = B(z^-1) / A(z^-1) per mode.

    Subclasses define the properties ``b`` and ``a`` (coefficient arrays, mode axes first).
    """

    def __eq__(self, other):
        """Same class and the same coefficients on every mode (a bool, never an array)."""
        if type(self) is not type(other):
            return NotImplemented
        if self.shape != other.shape or self.order != other.order:
            return False
        return all(np.array_equal(x, y) for x, y in zip(self.coefficients(), other.coefficients()))

    def __hash__(self):
        b, a = self.coefficients()
        return hash((type(self).__name__, b.shape, a.shape, np.ascontiguousarray(b).tobytes(),
                     np.ascontiguousarray(a).tobytes()))

    @property
    def shape(self):
        """Broadcast mode shape of the coefficients (``()`` for one controller)."""
        return np.broadcast_shapes(np.shape(self.b)[:-1], np.shape(self.a)[:-1])

    def integrator_form(self):
        """The same controller as an (leaky) integrator, if its transfer function is one.

        The structure is read from the coefficients, not from the class: every mode's
        C(z) = b_0 / (a_0 + a_1 z^-1) (trailing zero coefficients ignored) with
        l = -a_1 / a_0 in (0, 1] is g / (1 - l z^-1), g = b_0 / a_0 >= 0. The loop core uses
        the integrators' closed forms (margins, maximum stable gain) whenever this holds.

        Returns
        -------
        Integrator or LeakyIntegrator or None
            An ``Integrator`` when every leak is 1, a ``LeakyIntegrator`` otherwise; None
            when some mode is not of that form.
        """
        b, a = self.coefficients()
        nb = max(1, int(np.flatnonzero(np.any(b != 0, axis=tuple(range(b.ndim - 1)))).max(initial=0)) + 1)
        na = int(np.flatnonzero(np.any(a != 0, axis=tuple(range(a.ndim - 1)))).max(initial=0)) + 1
        if nb != 1 or na != 2:
            return None
        gain = b[..., 0] / a[..., 0]
        leak = -a[..., 1] / a[..., 0]
        if np.any(gain < 0) or np.any(leak <= 0) or np.any(leak > 1):
            return None
        gain = float(gain) if gain.ndim == 0 else np.array(gain)
        if np.all(leak == 1.0):
            return Integrator(gain)
        return LeakyIntegrator(gain, float(leak) if leak.ndim == 0 else np.array(leak))

    @property
    def order(self):
        """Number of coefficients (nb, na) of numerator and denominator."""
        return np.shape(self.b)[-1], np.shape(self.a)[-1]

    def coefficients(self):
        """``b`` and ``a`` broadcast to the controller's mode shape.

        Returns
        -------
        b : ndarray (*shape, nb)
        a : ndarray (*shape, na)
        """
        nb, na = self.order
        return (np.broadcast_to(self.b, self.shape + (nb,)),
                np.broadcast_to(self.a, self.shape + (na,)))

    def num_den(self, zinv):
        """B(z^-1) and A(z^-1) at the points ``zinv``.

        Parameters
        ----------
        zinv : array_like of complex
            Points z^-1 (e.g. exp(-2 pi i f T)).

        Returns
        -------
        num, den : ndarray of complex, shape ``self.shape + zinv.shape``
        """
        zinv = np.asarray(zinv, dtype=complex)
        b, a = self.coefficients()
        return polyval_zinv(b, zinv), polyval_zinv(a, zinv)

    def c_of_z(self, z):
        """C(z) = B(z^-1) / A(z^-1), with the controller's shape prepended to ``z``'s.

        Parameters
        ----------
        z : array_like of complex
            Points of the z-plane.

        Returns
        -------
        ndarray of complex, shape ``self.shape + z.shape``
            Infinite at a pole of C on the points given.
        """
        z = np.asarray(z, dtype=complex)
        with np.errstate(divide="ignore", invalid="ignore"):
            num, den = self.num_den(1.0 / z)
            return num / den

    def scaled(self, k):
        """The controller k C(z) (numerator times k).

        Parameters
        ----------
        k : float or array_like
            Scale factor(s) >= 0, broadcast against the controller's shape.

        Returns
        -------
        FilterController
        """
        k = np.asarray(_as_param(k, "k"))
        if np.any(k < 0):
            raise ValueError(f"k must be >= 0, got {k.min()}")
        b, a = self.coefficients()
        return FilterController(k[..., None] * b, a)

    def as_filter(self):
        """The same controller as a :class:`FilterController`.

        Returns
        -------
        FilterController
        """
        b, a = self.coefficients()
        return FilterController(b, a)

    def is_zero(self):
        """Where the numerator vanishes (no feedback: the open loop).

        Returns
        -------
        ndarray of bool, shape ``self.shape``
        """
        b, _ = self.coefficients()
        return ~np.any(b != 0, axis=-1)

    def to_control(self, ts):
        """The controller as a python-control discrete transfer function.

        C(z) = B(z^-1)/A(z^-1) times z^(n-1)/z^(n-1), n = max(nb, na): numerator and
        denominator in descending powers of z are b and a zero-padded to length n.

        Parameters
        ----------
        ts : float
            Sampling period (s), the transfer function's ``dt``.

        Returns
        -------
        control.TransferFunction
        """
        import control

        if self.shape != ():
            raise ValueError("to_control needs one controller (shape ()); index it first")
        b, a = (np.asarray(v, dtype=float) for v in self.coefficients())
        n = max(b.size, a.size)
        num = np.r_[b, np.zeros(n - b.size)]
        den = np.r_[a, np.zeros(n - a.size)]
        return control.TransferFunction(np.trim_zeros(num, "f") if np.any(num) else [0.0],
                                        den, dt=ts)

    def filter(self, y):
        """Commands u = C(q^-1) y of a record, from zero initial state.

        Solves sum_j a_j u_{k-j} = sum_j b_j y_{k-j} along axis 0, vectorised over modes:
        one ``scipy.signal.lfilter`` call for a shared controller, else a recursion over
        frames on all modes at once.

        Parameters
        ----------
        y : ndarray (n_frames, *shape)
            Measurements; the mode axes broadcast against the controller's shape.

        Returns
        -------
        ndarray (n_frames, *mode_shape) of float
        """
        y = np.asarray(y, dtype=float)
        b, a = self.coefficients()
        if b.ndim == 1:
            import scipy.signal

            return scipy.signal.lfilter(b, a, y, axis=0)
        mode_shape = np.broadcast_shapes(y.shape[1:], self.shape)
        y = np.broadcast_to(y, y.shape[:1] + mode_shape)
        b = np.broadcast_to(b, mode_shape + b.shape[-1:]).reshape(-1, b.shape[-1])
        a = np.broadcast_to(a, mode_shape + a.shape[-1:]).reshape(-1, a.shape[-1])
        flat = y.reshape(y.shape[0], -1)
        a0 = a[:, 0]
        pad = a.shape[1] - 1
        taps = {j: -a[:, j] / a0 for j in range(1, a.shape[1])}
        u = difference_recursion(fir_columns(b / a0[:, None], flat), 1.0, taps, pad)
        return u[pad:].reshape(y.shape)

    def make_state(self):
        """A per-frame filter for a real-time loop (:class:`FilterState`), zero history.

        Returns
        -------
        FilterState
        """
        b, a = self.coefficients()
        return FilterState(b, a)


def conv_rows(x, y):
    """Row-wise polynomial products: each mode's coefficients times its (or one shared) other.

    Parameters
    ----------
    x : ndarray (M, p)
        One polynomial per row (ascending powers).
    y : ndarray (M, q) or (q,)
        One per row, or one for every row.

    Returns
    -------
    ndarray (M, p + q - 1)

    Examples
    --------
    >>> conv_rows(np.array([[1.0, 1.0]]), np.array([1.0, -1.0])).tolist()
    [[1.0, 0.0, -1.0]]
    """
    y = np.broadcast_to(y, (x.shape[0], np.shape(y)[-1]))
    out = np.zeros((x.shape[0], x.shape[1] + y.shape[1] - 1))
    for j in range(y.shape[1]):  # a loop over coefficients, vectorised over modes
        out[:, j:j + x.shape[1]] += x * y[:, j:j + 1]
    return out


def fir_columns(coeffs, x):
    """v_k = sum_j coeffs[:, j] x_{k-j} for every column (mode) of x, from zero history.

    Parameters
    ----------
    coeffs : ndarray (n_modes, J)
        FIR coefficients of each column.
    x : ndarray (n_frames, n_modes)

    Returns
    -------
    ndarray (n_frames, n_modes) of float
    """
    v = np.zeros(x.shape)
    for j in range(coeffs.shape[1]):  # whole records at once, one shift per tap
        v[j:] += coeffs[:, j] * x[:x.shape[0] - j]
    return v


def difference_recursion(v, g, taps, pad):
    """u_k = g v_k + sum_j taps[j] u_{k-j}, vectorised over the columns (modes).

    The recursive part of a difference equation (Åström & Wittenmark, ch. 2); a Python loop
    over frames only, every mode at once.

    Parameters
    ----------
    v : ndarray (n_frames, n_modes)
        Input of each mode.
    g : float or ndarray (n_modes,)
        Input scale.
    taps : dict of int -> ndarray (n_modes,)
        Coefficient of u_{k-j} for each delay j >= 1, at most ``pad``.
    pad : int
        Zero history rows in front of the output (the state before the record).

    Returns
    -------
    ndarray (pad + n_frames, n_modes)
        u with u[pad + k] = u_k and zeros before.
    """
    n_frames, n_modes = v.shape
    u = np.empty((pad + n_frames, n_modes))
    u[:pad] = 0.0
    np.multiply(v, g, out=u[pad:])
    tmp = np.empty(n_modes)
    items = [(j, np.ascontiguousarray(c)) for j, c in taps.items() if np.any(c != 0)]
    for k in range(pad, pad + n_frames):
        row = u[k]
        for j, c in items:
            np.multiply(c, u[k - j], out=tmp)
            row += tmp
    return u


class FilterState:
    """Per-frame controller state for a real-time loop, every mode at once.

    Holds the last nb - 1 measurements and na - 1 commands of each mode; :meth:`step` takes
    one frame's measurements and returns its commands (Åström & Wittenmark, ch. 2, the
    difference equation of C(z)).

    Parameters
    ----------
    b, a : ndarray (*shape, nb), (*shape, na)
        Coefficients, broadcast to the same mode shape.
    """

    def __init__(self, b, a):
        self._b = np.asarray(b, dtype=float)
        self._a = np.asarray(a, dtype=float)
        shape = self._b.shape[:-1]
        self._y = np.zeros(shape + (self._b.shape[-1],))
        self._u = np.zeros(shape + (self._a.shape[-1] - 1,))

    def reset(self):
        """Zero the history (a flat DM, no past measurements)."""
        self._y[...] = 0.0
        self._u[...] = 0.0

    def coefficients(self):
        """The coefficients in use.

        Returns
        -------
        b, a : ndarray
            Copies, (*shape, nb) and (*shape, na).
        """
        return self._b.copy(), self._a.copy()

    def retune(self, b, a):
        """Switch to new coefficients mid-run, keeping the measured and commanded history.

        The next :meth:`step` applies the new difference equation to the actual past
        measurements and commands, so the DM is not reset and the command is continuous
        across the switch (the way an RTC loads new gains between frames). For an integrator
        (b = [g], a = [1, -1]) this is u_k = u_{k-1} + g' y_k from the next frame on.

        Parameters
        ----------
        b, a : array_like
            New coefficients with this state's mode shape and the same numbers of
            coefficients (nb, na) as the current ones.

        Raises
        ------
        ValueError
            If the shapes differ or a[..., 0] is zero.
        """
        b, a = np.asarray(b, dtype=float), np.asarray(a, dtype=float)
        if b.shape != self._b.shape or a.shape != self._a.shape:
            raise ValueError(f"b and a must have the shapes {self._b.shape} and {self._a.shape} of "
                             f"the running filter, got {b.shape} and {a.shape}")
        if np.any(a[..., 0] == 0) or not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
            raise ValueError("a[..., 0] must be non-zero and every coefficient finite")
        self._b, self._a = b.copy(), a.copy()

    def step(self, y):
        """Commands u_k from this frame's measurements y_k.

        Parameters
        ----------
        y : ndarray, the controller's mode shape
            Measurements of frame k.

        Returns
        -------
        ndarray, the mode shape
            u_k = (sum_j b_j y_{k-j} - sum_{j>=1} a_j u_{k-j}) / a_0.
        """
        self._y = np.roll(self._y, 1, axis=-1)
        self._y[..., 0] = y
        u = (np.sum(self._b * self._y, axis=-1)
             - np.sum(self._a[..., 1:] * self._u, axis=-1)) / self._a[..., 0]
        if self._u.shape[-1]:
            self._u = np.roll(self._u, 1, axis=-1)
            self._u[..., 0] = u
        return u


@dataclass(frozen=True, eq=False)
class FilterController(LinearController):
    """Any linear controller C(z) = B(z^-1) / A(z^-1), one per mode.

    Parameters
    ----------
    b : array_like (..., nb)
        Numerator coefficients in ascending powers of z^-1, mode axes first; finite.
    a : array_like (..., na)
        Denominator coefficients, a[..., 0] != 0; finite. Its mode axes broadcast
        against ``b``'s.

    References
    ----------
    Åström & Wittenmark, *Computer-Controlled Systems*, 3rd ed., ch. 2 (difference equations
    and pulse-transfer functions).

    Examples
    --------
    >>> c = FilterController([0.5], [1.0, -1.0])  # the integrator with g = 0.5
    >>> complex(c.c_of_z(-1.0))
    (0.25+0j)
    """

    b: np.ndarray
    a: np.ndarray

    def __post_init__(self):
        for name in ("b", "a"):
            arr = np.asarray(getattr(self, name), dtype=float)
            if arr.ndim == 0 or arr.shape[-1] == 0:
                raise ValueError(f"{name} must have at least one coefficient (last axis), "
                                 f"got shape {arr.shape}")
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name} must be finite")
            object.__setattr__(self, name, arr)
        if np.any(self.a[..., 0] == 0):
            raise ValueError("a[..., 0] must be non-zero (a causal controller)")
        try:
            np.broadcast_shapes(self.b.shape[:-1], self.a.shape[:-1])
        except ValueError:
            raise ValueError(f"b and a mode shapes must broadcast, got {self.b.shape[:-1]} "
                             f"and {self.a.shape[:-1]}") from None

    def __getitem__(self, index):
        """The controllers of a subset of modes (numpy indexing on the mode axes)."""
        b, a = self.coefficients()
        return FilterController(b[index], a[index])

    @classmethod
    def from_control(cls, tf):
        """The controller of a python-control discrete SISO transfer function.

        N(z)/D(z) with deg N = q <= deg D = p equals B(z^-1)/A(z^-1) with
        a = D's coefficients and b = N's, preceded by p - q zeros.

        Parameters
        ----------
        tf : control.TransferFunction
            Discrete (``dt`` not 0 or None), SISO and proper.

        Returns
        -------
        FilterController
        """
        if not tf.isdtime(strict=True):
            raise ValueError("tf must be a discrete-time transfer function (dt > 0)")
        if tf.ninputs != 1 or tf.noutputs != 1:
            raise ValueError(f"tf must be SISO, got {tf.noutputs}x{tf.ninputs}")
        num = np.trim_zeros(np.atleast_1d(np.asarray(tf.num[0][0], float)), "f")
        den = np.trim_zeros(np.atleast_1d(np.asarray(tf.den[0][0], float)), "f")
        num = num if num.size else np.zeros(1)
        if num.size > den.size:
            raise ValueError("tf must be proper (numerator degree <= denominator degree): "
                             "a controller cannot use future measurements")
        b = np.r_[np.zeros(den.size - num.size), num]
        # trailing zero coefficients are no terms at all: drop them (keep one)
        return cls(b[:max(1, np.flatnonzero(b).max(initial=0) + 1)],
                   den[:np.flatnonzero(den).max() + 1])

    def to_dict(self):
        """Parameters as a plain dict (arrays as lists).

        Returns
        -------
        dict
        """
        return {"type": "FilterController", "b": self.b.tolist(), "a": self.a.tolist()}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        FilterController
        """
        return cls(d["b"], d["a"])


class _IntegratorBase(LinearController):
    """Shared behaviour of the C(z) = g / (1 - l z^-1) controllers (closed forms)."""

    def integrator_form(self):
        """This controller itself (it is an integrator).

        Returns
        -------
        Integrator or LeakyIntegrator
        """
        return self

    @property
    def shape(self):
        """Broadcast shape of gain and leak (``()`` for scalars)."""
        return np.broadcast_shapes(np.shape(self.gain), np.shape(self.leak))

    @property
    def b(self):
        """Numerator coefficients [g], shape (..., 1)."""
        return np.asarray(self.gain, dtype=float)[..., None]

    @property
    def a(self):
        """Denominator coefficients [1, -l], shape (..., 2)."""
        leak = np.asarray(self.leak, dtype=float)
        return np.stack([np.ones_like(leak), -leak], axis=-1)

    def c_of_z(self, z):
        """C(z) = g / (1 - l z^-1), with the controller's shape prepended to ``z``'s.

        Parameters
        ----------
        z : array_like of complex
            Points of the z-plane.

        Returns
        -------
        ndarray of complex, shape ``self.shape + z.shape``
        """
        z = np.asarray(z, dtype=complex)
        g, l = self.params_for(z.ndim)
        with np.errstate(divide="ignore", invalid="ignore"):
            return g / (1.0 - l / z)

    def params_for(self, ndim):
        """Gain and leak broadcast to ``self.shape`` plus ``ndim`` trailing unit axes.

        Parameters
        ----------
        ndim : int
            Number of trailing axes (those of the frequencies).

        Returns
        -------
        gain, leak : ndarray
        """
        shape = self.shape + (1,) * ndim
        g = np.broadcast_to(self.gain, self.shape).reshape(shape)
        l = np.broadcast_to(self.leak, self.shape).reshape(shape)
        return g, l

    def filter(self, y):
        """Commands u_k = l u_{k-1} + g y_k of a record, from zero initial state.

        One ``scipy.signal.lfilter`` call per distinct leak, on all its modes at once.

        Parameters
        ----------
        y : ndarray (n_frames, *shape)

        Returns
        -------
        ndarray of float, like ``y`` broadcast to the controller's mode shape
        """
        import scipy.signal

        y = np.asarray(y, dtype=float)
        mode_shape = np.broadcast_shapes(y.shape[1:], self.shape)
        y = np.broadcast_to(y, y.shape[:1] + mode_shape)
        gain = np.broadcast_to(self.gain, mode_shape)
        leak = np.broadcast_to(self.leak, mode_shape)
        u = np.empty(y.shape)
        for lv in np.unique(leak):
            sel = leak == lv
            u[:, sel] = gain[sel] * scipy.signal.lfilter([1.0], [1.0, -lv], y[:, sel], axis=0)
        return u

    def to_dict(self):
        """Parameters as a plain dict (arrays as lists).

        Returns
        -------
        dict
        """
        return {
            "type": type(self).__name__,
            "gain": np.asarray(self.gain).tolist(),
            "leak": np.asarray(self.leak).tolist(),
        }


@dataclass(frozen=True, eq=False)
class Integrator(_IntegratorBase):
    """Pure integrator C(z) = g / (1 - z^-1).

    Parameters
    ----------
    gain : float or array_like
        Loop gain g >= 0 (one per mode or candidate if an array).

    References
    ----------
    Gerard et al. 2018, section 3.2.1; Roddier (ed.), *Adaptive Optics in Astronomy*, ch. 5.
    """

    gain: float

    def __post_init__(self):
        object.__setattr__(self, "gain", _check_gain(self.gain))

    @property
    def leak(self):
        """Leak factor: 1 for the pure integrator."""
        return 1.0

    def with_gain(self, gain):
        """A copy with another gain.

        Parameters
        ----------
        gain : float or array_like

        Returns
        -------
        Integrator
        """
        return Integrator(gain)

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        Integrator
        """
        return cls(d["gain"])


@dataclass(frozen=True, eq=False)
class LeakyIntegrator(_IntegratorBase):
    """Leaky integrator C(z) = g / (1 - l z^-1).

    Parameters
    ----------
    gain : float or array_like
        Loop gain g >= 0.
    leak : float or array_like
        Leak factor l in (0, 1]; l = 1 is the pure integrator.

    References
    ----------
    Dessenne, Madec & Rousset 1999; Gerard et al. 2018, section 3.2.1.
    """

    gain: float
    leak: float = 0.99

    def __post_init__(self):
        object.__setattr__(self, "gain", _check_gain(self.gain))
        object.__setattr__(self, "leak", _check_leak(self.leak))
        np.broadcast_shapes(np.shape(self.gain), np.shape(self.leak))

    def with_gain(self, gain):
        """A copy with another gain and the same leak.

        Parameters
        ----------
        gain : float or array_like

        Returns
        -------
        LeakyIntegrator
        """
        return LeakyIntegrator(gain, self.leak)

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        LeakyIntegrator
        """
        return cls(d["gain"], d["leak"])


def as_controller(value, leak=None):
    """The one converter to a controller: a controller, gains, coefficients or a dict.

    Parameters
    ----------
    value : LinearController or float or array_like or tuple or dict
        A controller (returned as it is), integrator gains g >= 0 (one per mode if an
        array), a tuple (b, a) of the coefficients of C(z) = B(z^-1) / A(z^-1) (ascending
        powers of z^-1, mode axes first), or a dict written by a controller's ``to_dict``.
    leak : float or array_like, optional
        With gains: the leak l in (0, 1] of a ``LeakyIntegrator``; without, an ``Integrator``.

    Returns
    -------
    LinearController

    Examples
    --------
    >>> as_controller(0.5)
    Integrator(gain=0.5)
    >>> as_controller(0.5, 0.99)
    LeakyIntegrator(gain=0.5, leak=0.99)
    """
    if isinstance(value, LinearController):
        if leak is not None:
            raise ValueError("leak applies to integrator gains, not to a controller")
        return value
    if isinstance(value, dict):
        return controller_from_dict(value)
    if isinstance(value, tuple) and len(value) == 2:
        return FilterController(*value)
    if value is None:
        raise ValueError("controller must be given (a controller, integrator gains or a dict)")
    return Integrator(value) if leak is None else LeakyIntegrator(value, leak)


def controller_from_dict(d):
    """The controller written by a controller's ``to_dict``.

    Parameters
    ----------
    d : dict
        With ``"type"`` one of Integrator, LeakyIntegrator, FilterController.

    Returns
    -------
    LinearController
    """
    types = {c.__name__: c for c in (Integrator, LeakyIntegrator, FilterController)}
    if d.get("type") not in types:
        raise ValueError(f"controller type must be one of {sorted(types)}, got {d.get('type')!r}")
    return types[d["type"]].from_dict(d)
