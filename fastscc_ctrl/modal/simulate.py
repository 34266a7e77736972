"""Time-domain simulator of many independent modal control loops at once, any controller.

Sampling (the exact sampled-data loop, :class:`fastscc_ctrl.loop.Plant`): frame k integrates
over [kT, (k+1)T) and measures

    y_k = (1/T) integral_{kT}^{(k+1)T} (phi(t) - dm(t)) dt + n_k,

the controller computes u_k from sum_j a_j u_{k-j} = sum_j b_j y_{k-j} (C(z) = B(z^-1)/A(z^-1),
:mod:`fastscc_ctrl.controllers`; u_k = l u_{k-1} + g y_k for a leaky integrator), and u_k is
applied (zero-order hold) at
(k+1)T + tau. With tau = (m + a) T (:attr:`fastscc_ctrl.loop.Plant.m`, ``.a``) the DM holds
u_{k-2-m} on [kT, kT + aT) and u_{k-1-m} on [kT + aT, (k+1)T), so its frame average is
(1 - a) u_{k-1-m} + a u_{k-2-m}: H_OL(z) = C(z) z^-(1+m) ((1 - a) + a z^-1), the
``discrete`` model of :class:`fastscc_ctrl.loop.LoopModel`. The DM starts flat (u_k = 0 for
k < 0).

Turbulence is piecewise constant on ``n_sub`` sub-samples per frame
(:mod:`fastscc_ctrl.modal.turbulence`); the DM switch time aT may fall inside a sub-sample,
whose two parts are weighted exactly. The per-frame statistics of phi that the outputs need
are its frame mean phibar_k, its within-frame variance V_k and
A'_k = (1/T) integral_{kT}^{kT+aT} (phi - phibar_k) dt, from which the within-frame mean square
of the residual follows exactly (no fine-grid residual is formed):

    <(phi - dm)^2>_k = (phibar_k - dmbar_k)^2 + V_k - 2 (u_old - u_new) A'_k
                       + a (1 - a) (u_new - u_old)^2,

u_old = u_{k-2-m}, u_new = u_{k-1-m} (the mean square is the squared mean plus the
within-frame variance of phi - dm; the DM's within-frame deviation from its mean is
(1 - a)(u_old - u_new) before the switch and -a (u_old - u_new) after it).

Python loops: over frames in the controller recursion (vectorised over all modes), and
over blocks of ``_BLOCK`` modes (each vectorised over its frames and modes) in turbulence
synthesis and output assembly, which keeps temporaries small and reused: on the benchmark
machine a fresh large array costs about 1 ms per MB in page faults, more than the arithmetic.
"""

import os
from dataclasses import dataclass

import numpy as np

from ..controller_file import ControllerFile, read_controller_file
from ..controllers import (FilterController, Integrator, LeakyIntegrator, LinearController,
                           controller_from_dict, difference_recursion, fir_columns)
from ..loop import HasPlant, LoopModel, Plant, as_plant
from .turbulence import TimeSeriesTurbulence

__all__ = ["ModalLoop", "ModalRun", "as_gain_arrays", "as_mode_controller"]


def as_gain_arrays(gains, leaks=None):
    """Per-mode gain and leak arrays from an array, a gain-map-like object or a controller.

    Parameters
    ----------
    gains : float, array_like, object with ``.gains`` (and optional ``.leaks``), or
        :class:`~fastscc_ctrl.controllers.Integrator` / ``LeakyIntegrator``
        Loop gains g >= 0. Arrays and ``.gains`` / ``.leaks`` attributes are flattened in C
        order (a gain map of shape (ny, nx) becomes ny * nx modes).
    leaks : float or array_like, optional
        Leak factors l in (0, 1]; default the object's ``.leaks`` / ``.leak`` if it has one,
        else 1 (pure integrator).

    Returns
    -------
    gains, leaks : ndarray of float, 1-d
        Flattened; ``leaks`` has the size of ``gains`` or 1.
    """
    if isinstance(gains, (Integrator, LeakyIntegrator)):
        g, own_leaks = gains.gain, gains.leak
    elif hasattr(gains, "gains"):
        g, own_leaks = gains.gains, getattr(gains, "leaks", None)
    else:
        g, own_leaks = gains, None
    if leaks is None:
        leaks = 1.0 if own_leaks is None else own_leaks
    g = np.asarray(g, dtype=float).ravel()
    l = np.asarray(leaks, dtype=float).ravel()
    if g.size == 0 or not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError(f"gains must be finite and >= 0, got {gains!r}")
    if l.size == 0 or not np.all(np.isfinite(l)) or np.any(l <= 0) or np.any(l > 1):
        raise ValueError(f"leaks must be in (0, 1], got {leaks!r}")
    if l.size not in (1, g.size) and g.size != 1:
        raise ValueError(f"leaks must have 1 or {g.size} elements (one per mode), got {l.size}")
    return g, l


def as_mode_controller(controller):
    """One controller per mode, flattened in C order, from any accepted description.

    Parameters
    ----------
    controller : LinearController, float, array_like, object with ``.gains``, path or ControllerFile
        A controller of :mod:`fastscc_ctrl.controllers` (its mode axes are flattened),
        integrator gains (an array, or a gain-map-like object with ``.gains`` and optional
        ``.leaks``, see :func:`as_gain_arrays`), or a per-mode controller file (gain map or
        synthesised controllers), by its path (``str`` or ``os.PathLike``) or as
        :func:`~fastscc_ctrl.controller_file.read_controller_file` read it.

    Returns
    -------
    LinearController
        With a 1-d (or scalar) mode shape.
    """
    if isinstance(controller, (str, os.PathLike)):
        controller = read_controller_file(controller)
    if isinstance(controller, ControllerFile):
        controller = controller.controller
    if isinstance(controller, (Integrator, LeakyIntegrator)) or not isinstance(
            controller, LinearController):
        g, l = as_gain_arrays(controller)
        return Integrator(g) if np.all(l == 1.0) else LeakyIntegrator(g, l)
    b, a = controller.coefficients()
    return FilterController(b.reshape(-1, b.shape[-1]), a.reshape(-1, a.shape[-1]))


@dataclass(frozen=True)
class ModalRun(HasPlant):
    """Outputs of :meth:`ModalLoop.simulate`; every array has shape (n_frames, n_modes).

    Arrays derived from generated turbulence (float32 samples) are float32 (commands stay
    float64); with a :class:`TimeSeriesTurbulence` they are float64.

    Parameters
    ----------
    measurements : ndarray
        y_k, what the RTC records: frame-averaged residual plus noise in closed loop,
        frame-averaged turbulence plus noise in open loop.
    commands : ndarray or None
        u_k, the DM command computed from frame k (applied tau after the frame's end). In open
        loop, the would-be commands of the controller fed with the open-loop measurements (not
        applied); None in open loop without gains.
    residual : ndarray
        Frame average of phi - dm (what the WFS sees, without noise).
    residual_ms : ndarray
        Within-frame mean square of phi - dm (what a science exposure integrates).
    turbulence : ndarray
        Frame average of phi.
    plant : Plant
        Frame period and delay of the loop.
    n_sub : int
        Fine samples per frame.
    open_loop : bool
        Whether the DM stayed flat.
    """

    measurements: np.ndarray
    commands: object
    residual: np.ndarray
    residual_ms: np.ndarray
    turbulence: np.ndarray
    plant: Plant
    n_sub: int
    open_loop: bool

    @property
    def noise(self):
        """n_k, the measurement noise: measurements minus the noiseless frame average.

        Computed on access (not stored, to save memory): equal to the drawn noise to
        rounding (1e-16 relative to the measurement).
        """
        return self.measurements - (self.turbulence if self.open_loop else self.residual)


# Modes per block of turbulence synthesis and output assembly: a block's spectrum and samples
# (a few MB) stay in cache and their memory is reused, where whole-array synthesis of 10^3
# modes x 10^4 frames spent most of its time faulting in fresh pages (benchmarks/bench_modal.py).
_BLOCK = 32


def _frame_stats(x, n_frames, n_sub, a):
    """phibar, V and A' (module docstring) of fine samples x, shape (n_frames * n_sub, M).

    phibar and A' are weighted sums over a frame's sub-samples (one matrix product, in the
    samples' precision); the mean square is accumulated in float64 (squares of float32 are
    exact there). For float32 samples V = <x^2> - phibar^2 then carries an absolute rounding
    error of about 1e-7 times the mode's variance, far below any statistical error.
    A' is None for a = 0.
    """
    x = x.reshape(n_frames, n_sub, -1)
    weights = np.full((2, n_sub), 1.0 / n_sub)
    if a > 0:
        # aT = (q + r) dt: q whole sub-samples, then the fraction r of sub-sample q.
        q = int(np.floor(a * n_sub + 1e-9))
        part = np.zeros(n_sub)
        part[:q] = 1.0
        part[q] = a * n_sub - q
        weights[1] = (part - a) / n_sub
    lin = np.matmul(weights[: 1 + (a > 0)].astype(x.dtype), x)
    phibar = lin[:, 0].astype(np.float64)
    var_within = np.einsum("fsm,fsm->fm", x, x, dtype=np.float64)
    var_within /= n_sub
    var_within -= np.square(phibar)
    return phibar, var_within, (lin[:, 1].astype(np.float64) if a > 0 else None)


def _inputs(turbulence, sigma, n_frames, ts, n_sub, n_modes, a, rng):
    """Frame statistics and measurements of all modes, drawn in blocks of ``_BLOCK`` modes.

    Returns ``(phibar, var_within, a_dev, measured)``, each (n_frames, n_modes), float32 for
    generated turbulence and float64 for a user series:
    phibar, V and A' (module docstring; A' None for a = 0), and phibar + n with the noise n
    drawn as float32 normals (2^-24 relative rounding) scaled by sigma.
    """
    # generated turbulence is float32 (module docstring): store its frame statistics so too,
    # which halves the memory the outputs fault in; a user series keeps float64 throughout
    dtype = np.float64 if isinstance(turbulence, TimeSeriesTurbulence) else np.float32
    phibar = np.empty((n_frames, n_modes), dtype)
    var_within = np.empty((n_frames, n_modes), dtype)
    a_dev = np.empty((n_frames, n_modes), dtype) if a > 0 else None
    measured = np.empty((n_frames, n_modes), dtype)
    sigma = np.broadcast_to(sigma, (n_modes,))
    for start in range(0, n_modes, _BLOCK):
        cols = slice(start, min(start + _BLOCK, n_modes))
        width = cols.stop - cols.start
        fine = turbulence.subset(cols).sample(n_frames, ts, n_sub, width, rng)
        stats = _frame_stats(fine, n_frames, n_sub, a)
        phibar[:, cols], var_within[:, cols] = stats[0], stats[1]
        if a > 0:
            a_dev[:, cols] = stats[2]
        if np.any(sigma[cols] > 0):
            noise = rng.standard_normal((n_frames, width), dtype=np.float32) * sigma[cols]
            np.add(noise, stats[0], out=measured[:, cols])
        else:
            measured[:, cols] = stats[0]
    return phibar, var_within, a_dev, measured


def _closed_loop_outputs(u, phibar, var_within, a_dev, measured, a):
    """Residual, within-frame mean square and measurements from the commands, in place.

    Per block of ``_BLOCK`` modes (small temporaries): with u_new = u_{k-1-m} = u[k + 1] and
    u_old = u_{k-2-m} = u[k], residual = phibar - u_new + a (u_new - u_old); ``var_within``
    becomes the mean square (module docstring); ``measured`` (phibar + n) becomes
    residual + n. ``a_dev`` is overwritten by the residual, which is returned.
    """
    n_frames, n_modes = phibar.shape
    residual = a_dev if a_dev is not None else np.empty_like(phibar)
    for start in range(0, n_modes, _BLOCK):
        cols = slice(start, min(start + _BLOCK, n_modes))
        u_new, pb = u[1:n_frames + 1, cols], phibar[:, cols]
        res = pb - u_new
        if a > 0:
            step = u_new - u[:n_frames, cols]
            ms_dm = step * (2.0 * a_dev[:, cols] + a * (1.0 - a) * step)
            var_within[:, cols] += ms_dm
            res += a * step
        var_within[:, cols] += res * res
        measured[:, cols] += res - pb
        residual[:, cols] = res
    return residual


@dataclass(frozen=True)
class ModalLoop(HasPlant):
    """Many independent modal loops, one linear controller per mode.

    Parameters
    ----------
    plant : Plant or LoopModel
        Frame period T and delay tau (any length); its model is irrelevant, the simulator is
        the exact sampled-data loop. A loop gives its plant and, unless ``controller`` is
        given, its controller.
    controller : LinearController, float, array_like, gain-map-like object or file, optional
        One controller per mode (:func:`as_mode_controller`): any controller of
        :mod:`fastscc_ctrl.controllers`, integrator gains (an array, or an object with
        ``.gains`` and optional ``.leaks``), or a per-mode controller file (its path or
        :class:`~fastscc_ctrl.controller_file.ControllerFile`; ``ModalLoop(file.loop())``
        also takes its plant). None only for open-loop runs without would-be commands.
    n_sub : int
        Fine turbulence samples per frame, >= 1 (default 4). Choose ``n_sub`` so that the
        turbulence hardly changes over T / n_sub; with a * n_sub an integer the DM switch is
        on a sub-sample boundary, otherwise the split sub-sample is weighted exactly.

    Examples
    --------
    >>> import numpy as np
    >>> from fastscc_ctrl.modal import FrozenFlowTurbulence
    >>> from fastscc_ctrl.loop import Plant
    >>> loop = ModalLoop(Plant(0.004, 0.001), np.full(3, 0.5))
    >>> run = loop.simulate(FrozenFlowTurbulence(1.0, 2.0), 0.1, 500, rng=np.random.default_rng(1))
    >>> run.residual.shape
    (500, 3)
    """

    plant: Plant
    controller: object = None
    n_sub: int = 4

    def __post_init__(self):
        if isinstance(self.plant, LoopModel) and self.controller is None:
            object.__setattr__(self, "controller", self.plant.controller)
        object.__setattr__(self, "plant", as_plant(self.plant, "discrete"))
        if int(self.n_sub) != self.n_sub or self.n_sub < 1:
            raise ValueError(f"n_sub must be an integer >= 1, got {self.n_sub!r}")
        object.__setattr__(self, "n_sub", int(self.n_sub))
        if self.controller is not None:
            object.__setattr__(self, "controller", as_mode_controller(self.controller))

    @classmethod
    def from_loop_model(cls, loop, n_sub=4):
        """The simulator of a :class:`~fastscc_ctrl.loop.LoopModel`'s plant and controller.

        Parameters
        ----------
        loop : LoopModel
            Its ``model`` is irrelevant: the simulator is the exact sampled-data loop.
        n_sub : int
            Fine turbulence samples per frame.

        Returns
        -------
        ModalLoop
        """
        return cls(loop.plant, loop.controller, n_sub)

    def to_dict(self):
        """Parameters as a plain dict (arrays as lists).

        Returns
        -------
        dict
        """
        return {"ts": self.ts, "delay": self.delay, "n_sub": self.n_sub,
                "controller": None if self.controller is None else self.controller.to_dict()}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict
            As written by :meth:`to_dict`.

        Returns
        -------
        ModalLoop
        """
        c = d.get("controller")
        return cls(Plant(d["ts"], d["delay"]), None if c is None else controller_from_dict(c),
                   d.get("n_sub", 4))

    def _n_modes(self, turbulence, sigma, n_modes):
        shapes = [turbulence.shape, sigma.shape]
        if n_modes is not None:
            if int(n_modes) != n_modes or n_modes < 1:
                raise ValueError(f"n_modes must be an integer >= 1, got {n_modes!r}")
            shapes.append((int(n_modes),))
        if self.controller is not None:
            shapes.append(self.controller.shape)
        try:
            shape = np.broadcast_shapes(*shapes)
        except ValueError:
            raise ValueError(
                "the controllers, noise_sigma and the turbulence parameters must have one "
                f"element or one per mode; got shapes {shapes}"
            ) from None
        return int(np.prod(shape))

    def simulate(self, turbulence, noise_sigma=0.0, n_frames=None, *, open_loop=False,
                 n_modes=None, rng=None):
        """Run the loops.

        Parameters
        ----------
        turbulence : FrozenFlowTurbulence, AR1Turbulence, AR2Turbulence or TimeSeriesTurbulence
            Per-mode turbulence (:mod:`fastscc_ctrl.modal.turbulence`).
        noise_sigma : float or array_like (n_modes,)
            Rms of the white measurement noise per mode, >= 0 (one-sided PSD 2 sigma^2 T).
        n_frames : int, optional
            Number of frames, >= 1; default the length of a ``TimeSeriesTurbulence``.
            Generated turbulence is periodic with period ``n_frames * ts``.
        open_loop : bool
            If True the DM stays flat; commands are then the would-be commands of the
            controller (None without one).
        n_modes : int, optional
            Number of modes; default the common length of the controllers, noise_sigma and
            the turbulence parameters (1 if all are scalars).
        rng : numpy.random.Generator, optional
            Needed when the turbulence is random or any noise_sigma > 0.

        Returns
        -------
        ModalRun
        """
        sigma = np.asarray(noise_sigma, dtype=float).ravel()
        if sigma.size == 0 or not np.all(np.isfinite(sigma)) or np.any(sigma < 0):
            raise ValueError(f"noise_sigma must be finite and >= 0, got {noise_sigma!r}")
        if self.controller is None and not open_loop:
            raise ValueError("controller must be given for a closed-loop run (open_loop=False)")
        deterministic = isinstance(turbulence, TimeSeriesTurbulence)
        if n_frames is None:
            if not deterministic:
                raise ValueError("n_frames must be given for generated turbulence")
            n_frames = turbulence.n_frames(self.n_sub)
        if int(n_frames) != n_frames or n_frames < 1:
            raise ValueError(f"n_frames must be an integer >= 1, got {n_frames!r}")
        n_frames = int(n_frames)
        if (not deterministic or np.any(sigma > 0)) and not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator (random turbulence or noise)")
        n_modes = self._n_modes(turbulence, sigma, n_modes)
        m, a = self.plant.m, self.plant.a

        phibar, residual_ms, a_dev, measured = _inputs(turbulence, sigma, n_frames, self.ts,
                                                       self.n_sub, n_modes, a, rng)
        commands = None
        if self.controller is not None:
            u = _commands(self.controller, measured, n_modes, self.plant, open_loop)
            commands = u[m + 2:]
        if open_loop:
            residual_ms += np.square(phibar)
            return ModalRun(measured, commands, phibar.copy(), residual_ms, phibar,
                            self.plant, self.n_sub, True)
        residual = _closed_loop_outputs(u, phibar, residual_ms, a_dev, measured, a)
        return ModalRun(measured, commands, residual, residual_ms, phibar,
                        self.plant, self.n_sub, False)


def _commands(controller, measured, n_modes, plant, open_loop):
    """Commands of every mode, u[m + 2 + k] = u_k and zeros before (the DM starts flat).

    With the frame-averaged DM D(q^-1) u, D = q^-(1+m) ((1 - a) + a q^-1) (the discrete
    plant, :meth:`~fastscc_ctrl.loop.Plant.coefficients`), the closed loop
    A u = B (measured - D u) is (A + B D) u = B measured (measured = phibar + n); open loop
    A u = B measured. Solved as u_k = v_k + sum_j taps_j u_{k-j}, v = B measured / a_0.
    """
    b, a_coef = controller.coefficients()
    b = np.broadcast_to(b, (n_modes, b.shape[-1]))
    a_coef = np.broadcast_to(a_coef, (n_modes, a_coef.shape[-1]))
    m, dm = plant.m, plant.coefficients()
    poly = np.zeros((n_modes, max(a_coef.shape[1], b.shape[1] + m + 2)))
    poly[:, :a_coef.shape[1]] = a_coef
    if not open_loop:
        for j in np.flatnonzero(dm):
            poly[:, j:j + b.shape[1]] += dm[j] * b
    a0 = poly[:, 0]
    taps = {j: -poly[:, j] / a0 for j in range(1, poly.shape[1])}
    pad = max(m + 2, poly.shape[1] - 1)  # zero history for the longest tap
    if b.shape[1] == 1:  # integrators: B measured is a scaling, done inside the recursion
        u = difference_recursion(measured, b[:, 0] / a0, taps, pad)
    else:
        u = difference_recursion(fir_columns(b / a0[:, None], measured), 1.0, taps, pad)
    return u[pad - (m + 2):]
