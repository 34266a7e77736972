"""Aberrations: power-law random screens and a frozen-flow atmospheric residual.

A power-law screen has a power spectral density PSD(k) ~ k^-p (k = spatial frequency),
made by filtering white complex Gaussian noise in the Fourier domain (e.g. Lane, Glindemann
& Dainty 1992, Waves Random Media 2, 209, section 2; Poyneer et al. 2002 for the
FFT method), then scaled to a given rms over the pupil after removing the piston there.
G18 (section 3) and this paper (section 3.1) use 25 nm rms, p = 1.5 static phase,
1 % rms, p = 2 amplitude, and 100 nm rms, p = 2 residual AO atmosphere.
"""

import numpy as np
import scipy.fft

__all__ = ["power_law_screen", "static_aberrations", "wind_vector", "FrozenFlowScreen", "projection_variance",
           "modal_variance"]


def _power_law_spectrum(n, exponent, rng):
    """Fourier coefficients of an n x n periodic screen with PSD ~ k^-exponent (k=0 removed)."""
    k = np.fft.fftfreq(n)
    k2 = k[None, :] ** 2 + k[:, None] ** 2
    k2[0, 0] = np.inf
    amp = k2 ** (-exponent / 4)
    noise = rng.standard_normal((n, n)) + 1j * rng.standard_normal((n, n))
    return amp * noise


def _scale_to_rms(screen, mask, rms):
    """Remove the mean over ``mask`` and scale to ``rms`` over it (all-zero stays zero)."""
    sel = mask > 0
    screen = screen - screen[sel].mean()
    std = np.sqrt(np.mean(screen[sel] ** 2))
    return screen * (rms / std) if std > 0 else screen


def power_law_screen(n, exponent, rms, rng, mask=None):
    """Random n x n screen with PSD ~ k^-exponent and a given rms over ``mask``.

    Parameters
    ----------
    n : int
        Pixels per side (the screen is periodic over n pixels).
    exponent : float
        PSD exponent p >= 0 (0 = white).
    rms : float
        Root-mean-square over ``mask`` after piston removal (any unit: m OPD, amplitude).
    rng : numpy.random.Generator
        Random source.
    mask : ndarray, shape (n, n), optional
        Support over which piston and rms are computed (default: everything).

    Returns
    -------
    ndarray, shape (n, n), float
    """
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator")
    screen = np.fft.ifft2(_power_law_spectrum(n, exponent, rng)).real
    return _scale_to_rms(screen, np.ones((n, n)) if mask is None else mask, rms)


def static_aberrations(config, pupil, rng):
    """The static phase (OPD) and amplitude screens of G18 and this paper's section 3.1.

    Parameters
    ----------
    config : SCCConfig
        ``static_phase_rms``/``_exponent`` and ``static_amplitude_rms``/``_exponent``.
    pupil : ndarray, shape (n_pupil, n_pupil)
        Pupil support for the rms.
    rng : numpy.random.Generator

    Returns
    -------
    opd : ndarray
        Static OPD (m), ``static_phase_rms`` over the pupil.
    amplitude : ndarray
        ``1 + a`` with ``a`` of ``static_amplitude_rms`` over the pupil.
    """
    n = pupil.shape[0]
    opd = power_law_screen(n, config.static_phase_exponent, config.static_phase_rms, rng, pupil)
    amp = power_law_screen(n, config.static_amplitude_exponent, config.static_amplitude_rms, rng, pupil)
    return opd, 1.0 + amp


def wind_vector(speed, direction_deg):
    """Wind vector (m/s), (v_x, v_y), of a speed and a direction (degrees counter-clockwise from +x).

    cos(pi/2) is 6e-17, not 0: components below 1e-12 of the speed are snapped to 0, so a wind
    along an axis is exactly along it (the frozen screen then computes the time-independent
    half of its 2-D inverse FFT once).

    Parameters
    ----------
    speed : float
        m/s, >= 0.
    direction_deg : float
        Degrees.

    Returns
    -------
    ndarray, shape (2,)
    """
    theta = np.deg2rad(direction_deg)
    v = speed * np.array([np.cos(theta), np.sin(theta)])
    v[np.abs(v) < 1e-12 * max(speed, 1e-300)] = 0.0
    return v


class FrozenFlowScreen:
    """Residual AO phase screen translated by frozen flow, with exact sub-pixel shifts.

    The screen is periodic over ``n_screen`` pixels; the pupil sees the window
    ``s(x - v t)`` (the screen moves along +v). Shifting by the Fourier shift theorem multiplies each spatial
    frequency k by ``exp(-2 pi i k . v t)``, so every Fourier mode of the pupil
    oscillates at its frozen-flow temporal frequency ``f = k . v`` (Taylor hypothesis;
    Poyneer, van Dam & Véran 2009, JOSA A 26, 833, section 2) with no interpolation error.
    The screen repeats after ``n_screen * pixel / |v|`` seconds (see ``wrap_time``).

    Parameters
    ----------
    config : SCCConfig
        ``atmosphere_rms``, ``atmosphere_exponent``, ``wind_speed``,
        ``wind_direction_deg``, ``diameter`` and ``n_pupil``.
    rng : numpy.random.Generator
        Random source.
    screen_size : int
        Size of the periodic screen in pupil diameters, in [2, 64]. Default 4.
    dtype : numpy float dtype
        Precision of :meth:`opd` on the wind-along-an-axis path: ``float64`` (default) or
        ``float32`` (single-precision FFTs, ~1e-7 relative rounding, twice as fast).

    Attributes
    ----------
    concurrent_opd : bool
        True: :meth:`opd` changes nothing, so several threads may call it at once (the
        closed-loop engine then computes a frame's screens on its threads).

    Notes
    -----
    With the wind along x or y, half of the 2-D inverse FFT is the same at every time and
    is computed once: one call then costs ``n_pupil`` 1-D FFTs of ``n_screen`` points.
    """

    concurrent_opd = True

    def __init__(self, config, rng, screen_size=4, dtype=np.float64):
        if not isinstance(screen_size, int) or not 2 <= screen_size <= 64:
            raise ValueError(f"screen_size must be an integer in [2, 64], got {screen_size!r}")
        if not isinstance(rng, np.random.Generator):
            raise ValueError("rng must be a numpy.random.Generator")
        self.dtype = np.dtype(dtype)
        if self.dtype not in (np.float32, np.float64):
            raise ValueError(f"dtype must be float32 or float64, got {self.dtype}")
        self._cdtype = np.result_type(self.dtype, np.complex64)
        n = config.n_pupil
        self.n_pupil = n
        self.n_screen = screen_size * n
        self.pixel = config.diameter / n
        self.velocity = wind_vector(config.wind_speed, config.wind_direction_deg)
        spec = _power_law_spectrum(self.n_screen, config.atmosphere_exponent, rng)
        # Scale so that the rms over the pupil window at t = 0 equals atmosphere_rms.
        x = (np.arange(n) - (n - 1) / 2) / n
        self._pupil = ((x[None, :] ** 2 + x[:, None] ** 2) <= 0.25).astype(float)
        self._spec = spec
        self._k = np.fft.fftfreq(self.n_screen)  # cycles per pixel
        self._across = self._across_transform()
        first = self._window(0.0)
        sel = self._pupil > 0
        first = first - first[sel].mean()
        std = np.sqrt(np.mean(first[sel] ** 2))
        self._spec = spec * (config.atmosphere_rms / std if std > 0 else 0.0)
        self._across = self._across_transform()  # of the scaled screen: opd only reads (concurrent_opd)

    @property
    def wrap_time(self):
        """Seconds until the screen repeats (infinite without wind)."""
        speed = float(np.hypot(*self.velocity))
        return np.inf if speed == 0 else self.n_screen * self.pixel / speed

    @staticmethod
    def _hermitian_half(full, axis):
        """The half spectrum whose real inverse FFT is ``Re(ifft(full))`` along ``axis``:
        ``(X(k) + conj X(-k)) / 2`` for 0 <= k < N/2 (the real part of a series' DFT is the
        series' Hermitian part's), and the Nyquist bin X(N/2) as it is (N even): it is its own
        pair, and a real inverse transform keeps its real part after the shift's ramp."""
        x = np.moveaxis(full, axis, -1)
        n = x.shape[-1]
        k = np.arange(n // 2 + 1)
        half = 0.5 * (x[..., k] + np.conj(x[..., (n - k) % n]))
        if n % 2 == 0:
            half[..., -1] = x[..., n // 2]
        return np.moveaxis(half, -1, axis)

    def _across_transform(self):
        """With the wind along x (or y), the inverse FFT of the spectrum across the wind, pupil
        rows (or columns) kept, as the Hermitian half along the wind (:meth:`_window`); it does
        not depend on t. None for any other wind direction."""
        if self.velocity[1] != 0 and self.velocity[0] != 0:
            return None
        along = 1 if self.velocity[1] == 0 else 0
        n = self.n_pupil
        across = np.fft.ifft(self._spec, axis=1 - along)
        across = across[:n] if along == 1 else across[:, :n]
        return self._hermitian_half(across, along).astype(self._cdtype)

    def _window(self, t):
        shift = -self.velocity * t / self.pixel  # s(x - v t): shift in pixels, (x, y)
        n = self.n_pupil
        cdt = self._cdtype
        half = self.n_screen // 2 + 1
        if self._across is not None:
            # Wind along x (or y): the inverse FFT across the wind (pupil rows kept) does not
            # depend on t (:meth:`_across_transform`); along the wind the screen is real, so only
            # the Hermitian half of its spectrum is shifted (the ramp e^{2 pi i k s} of k and -k
            # are conjugates; the Nyquist bin's real part is what a real transform keeps) and
            # transformed back by one real inverse FFT of n_screen points per pupil row.
            along = 1 if self.velocity[1] == 0 else 0
            ramp = np.exp(2j * np.pi * self._k[:half] * shift[1 - along]).astype(cdt)
            if self.n_screen % 2 == 0:
                ramp[-1] = np.exp(-1j * np.pi * shift[1 - along])  # fftfreq's Nyquist is -1/2
            x = self._across * (ramp[None, :] if along == 1 else ramp[:, None])
            out = scipy.fft.irfft(x, n=self.n_screen, axis=along, overwrite_x=True, workers=1)
            return (out[:, :n] if along == 1 else out[:n]).astype(float)
        # Inverse FFT along y, keep the pupil rows, then along x for those rows only.
        ramp_y = np.exp(2j * np.pi * self._k * shift[1])
        ramp_x = np.exp(2j * np.pi * self._k * shift[0])
        rows = np.fft.ifft(self._spec * ramp_y[:, None], axis=0)[:n]
        return np.fft.ifft(rows * ramp_x[None, :], axis=1)[:, :n].real

    def opd(self, t):
        """OPD (m) over the pupil at time ``t`` (s), piston over the pupil removed.

        Parameters
        ----------
        t : float
            Time (s).

        Returns
        -------
        ndarray, shape (n_pupil, n_pupil)
        """
        w = self._window(float(t))
        return w - w[self._pupil > 0].mean()


def projection_variance(n, exponent, rms, pupil, patterns):
    """Expected square of a power-law screen's projections, exactly from its spectrum.

    The screen of :func:`power_law_screen` (``mask = pupil``) is ``Re(ifft2(a xi))`` with
    ``a_f = |f|^(-exponent/2)`` and complex white ``xi`` (E|xi_f|^2 = 2), so for a pattern Q,
    ``E[<s, Q>^2] = sum_f a_f^2 |ifft2(Q)_f|^2`` and the pupil's mean square after piston removal
    is ``E[m] = sum_f a_f^2 (1 - |mean_pupil(e^(2 pi i f x))|^2) / n^4`` (Wiener-Khinchin on the
    periodic grid). The rms scaling is taken in expectation, ``rms^2 / E[m]`` (exact in the
    limit of many modes; it is the one approximation).

    Parameters
    ----------
    n : int
        Screen pixels per side (the screen is periodic over n).
    exponent, rms : float
        PSD exponent and rms over the pupil after piston removal.
    pupil : ndarray, shape (n, n)
        Support of the rms and the piston.
    patterns : ndarray, shape (n_patterns, n, n)
        Weights Q of the projections ``<s, Q> = sum_x s(x) Q(x)``; each pattern should have
        zero sum over the pupil (the piston is removed from the screen).

    Returns
    -------
    ndarray, shape (n_patterns,)
    """
    k = np.fft.fftfreq(n)
    k2 = k[None, :] ** 2 + k[:, None] ** 2
    k2[0, 0] = np.inf
    a2 = k2 ** (-exponent / 2)
    sel = pupil > 0
    piston = np.fft.ifft2(sel.astype(float)) * n * n / sel.sum()
    mean_square = float(np.sum(a2 * (1 - np.abs(piston) ** 2))) / n**4
    out = np.empty(len(patterns))
    for lo in range(0, len(patterns), 64):
        q = np.fft.ifft2(patterns[lo:lo + 64])
        out[lo:lo + 64] = np.einsum("kij,ij->k", np.abs(q) ** 2, a2)
    return out * (rms**2 / mean_square if mean_square > 0 else 0.0)


def modal_variance(config, probe_opd, pupil, atmosphere=None):
    """Expected variance of each mode's coefficient under the static phase and the atmosphere.

    A coefficient is the least-squares projection of the pupil OPD on the mode's pupil OPD P_k
    (the probe, coefficient 1 = one probe amplitude), ``c_k = <phi, P_k> / <P_k, P_k>`` over the
    pupil, with phi the static phase screen plus the residual atmosphere, independent power
    laws (:func:`projection_variance` for each; module docstring for the parameters). Both are
    taken on the pupil's periodic grid: the frozen-flow screen is larger than the pupil, and its
    extra power below 1 cycle/D lowers the variance at the controlled frequencies a little
    (``tests/scc/test_map_reconstructor.py`` measures by how much). The prior of the MAP
    reconstructor (:mod:`fastscc_ctrl.scc.calibration`).

    Parameters
    ----------
    config : SCCConfig
        ``static_phase_rms``/``_exponent``, ``atmosphere_rms``/``_exponent``, ``n_pupil``.
    probe_opd : ndarray, shape (n_modes, n_pupil, n_pupil)
        Pupil OPD (m) of each mode at coefficient 1.
    pupil : ndarray, shape (n_pupil, n_pupil)
        Pupil support (:func:`~fastscc_ctrl.scc.optics.pupil_support`).
    atmosphere : object with ``projection_variance(patterns)``, optional
        The atmosphere of :mod:`fastscc_ctrl.scc.atmosphere`, whose own spectrum replaces the
        configuration's power law (``atmosphere_rms``/``_exponent``).

    Returns
    -------
    ndarray, shape (n_modes,)
        In coefficient units squared (probe amplitudes squared).
    """
    pupil = (np.asarray(pupil) > 0).astype(float)
    q = probe_opd * pupil
    q = q - pupil * (q.sum(axis=(-2, -1)) / pupil.sum())[:, None, None]
    norm = np.einsum("kij,kij->k", q, probe_opd)
    var = np.zeros(len(probe_opd))
    screens = [(config.static_phase_exponent, config.static_phase_rms)]
    if atmosphere is None:
        screens.append((config.atmosphere_exponent, config.atmosphere_rms))
    else:
        var += atmosphere.projection_variance(q)
    for exponent, rms in screens:
        if rms > 0:
            var += projection_variance(config.n_pupil, exponent, rms, pupil, q)
    return var / norm**2
