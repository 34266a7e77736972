"""Optics of the SCC: pupil, prolate APLC apodizer, focal-plane masks, Lyot stop, detector.

Propagation uses matrix Fourier transforms and the semi-analytic Lyot method
(Soummer et al. 2007, Opt. Express 15, 15935, section 3): with a mask that differs from
unity only inside a small disk, the Lyot field is

    E_L = E_A + B[(T - 1) F E_A],

where F is the MFT from the pupil to the mask's small focal grid, B the MFT back to the
Lyot plane and T the mask's complex transmission. The Lyot plane is evaluated only where
the Lyot stop transmits: the pupil window (D x D) and a small window around the reference
pinhole, and each is propagated to the detector by its own MFT, which is exact because
the Lyot stop blocks everything else.

Coordinates: pupil and Lyot planes in units of D, focal planes in lambda_0/D, arrays
``[..., y, x]``. The reference pinhole sits on +x, the SCC mask tilts the light of the
star onto it (G18 section 2; this paper section 2.1), so the MTF side lobe that carries
I_- is at +pinhole_separation along x.
"""

import numpy as np
from scipy.sparse.linalg import LinearOperator, eigsh

from .._threads import check_threads, parallel_map
from .mft import centred_coordinates, mft_matrix, mft2

__all__ = [
    "circular_aperture",
    "pupil_support",
    "prolate_apodizer",
    "scc_fpm_opd",
    "fpm_transmission",
    "wavelengths",
    "OpticalTrain",
    "MIN_SHARED_MACS",
]

#: Multiply-adds of a frame below which its batch is not shared among threads
#: (:meth:`OpticalTrain.useful_threads`).
MIN_SHARED_MACS = 4_000_000


def circular_aperture(x, y, diameter, center=(0.0, 0.0)):
    """Binary disk evaluated at pixel centres, 1 where ``r <= diameter / 2``.

    Parameters
    ----------
    x, y : ndarray, shape (nx,), (ny,)
        Separable sample coordinates.
    diameter : float
        Disk diameter, same unit as ``x``.
    center : (float, float)
        Disk centre (x, y).

    Returns
    -------
    ndarray, shape (ny, nx)
        Float array of 0 and 1 (the same rule as HCIPy's ``make_circular_aperture``).
    """
    r2 = (x[None, :] - center[0]) ** 2 + (y[:, None] - center[1]) ** 2
    return (r2 <= (diameter / 2) ** 2).astype(float)


def pupil_support(config):
    """Circular pupil of diameter D sampled by ``n_pupil`` pixel centres across D.

    Parameters
    ----------
    config : SCCConfig

    Returns
    -------
    ndarray, shape (n_pupil, n_pupil)
    """
    x = centred_coordinates(config.n_pupil, 1.0 / config.n_pupil)
    return circular_aperture(x, x, 1.0)


def prolate_apodizer(pupil, x, iwa, sampling, tol=1e-12):
    """Prolate eigen-apodizer of an APLC for an opaque mask of radius ``iwa``.

    The apodizer is the eigenfunction of largest eigenvalue Lambda of the operator
    ``P B M F P`` (pupil support P, mask disk M; Soummer 2005, ApJ 618, L161, eq. 2-5;
    Soummer et al. 2007 section 4). The operator is real symmetric (M is centro-symmetric),
    so its top eigenpair is found by Lanczos iteration (``scipy.sparse.linalg.eigsh``).
    With a Lyot stop equal to the pupil, the Lyot field is then ``(1 - Lambda) Phi``: the
    on-axis star is attenuated by ``(1 - Lambda)^2`` in intensity.

    Parameters
    ----------
    pupil : ndarray, shape (n, n)
        Pupil transmission (0 or 1).
    x : ndarray, shape (n,)
        Pupil coordinates (units of D), same along y.
    iwa : float
        Mask radius (lambda/D).
    sampling : int
        Focal-plane samples per lambda/D.
    tol : float
        Relative accuracy of the eigenpair.

    Returns
    -------
    apodizer : ndarray, shape (n, n)
        Transmission, peak 1, zero outside the pupil.
    eigenvalue : float
        Lambda, the fraction of the apodized pupil's energy inside the mask.
    """
    dx = x[1] - x[0]
    n_f = 2 * int(np.ceil(iwa * sampling))
    u = centred_coordinates(n_f, 1 / sampling)
    mask = circular_aperture(u, u, 2 * iwa)
    f = mft_matrix(x, u, dx, -1)
    b = mft_matrix(u, x, 1 / sampling, +1)
    inside = pupil > 0
    n_in = int(inside.sum())

    def apply(v):
        e = np.zeros(pupil.shape)
        e[inside] = v.ravel()
        return mft2(mask * mft2(e, f, f), b, b).real[inside]

    op = LinearOperator((n_in, n_in), matvec=apply, dtype=float)
    vals, vecs = eigsh(op, k=1, which="LA", tol=tol, v0=np.ones(n_in))
    phi = np.zeros(pupil.shape)
    phi[inside] = vecs[:, 0]
    phi /= phi[np.unravel_index(np.argmax(np.abs(phi)), phi.shape)]
    return phi, float(vals[0])


def scc_fpm_opd(u, v, config, surface_error=None, separation=None):
    """Optical path difference of the SCC focal-plane mask inside its IWA (metres).

    Inside ``r <= fpm_iwa`` (G18 section 2; this paper section 2.1 and figure 2a):

    * a tilt ``-lambda_0 * pinhole_separation * u`` (u in lambda_0/D) that sends the
      star's light to the Lyot-stop pinhole at ``+pinhole_separation`` D; a tilt in OPD
      deflects all wavelengths by the same angle, so the pinhole stays lit across a band;
    * a Gaussian bump ``bump_amplitude * exp(-4 ln 2 r^2 / bump_fwhm^2)``;
    * an extra piston ``fpm_piston`` and an optional surface-error map (section 2.2).

    Outside the IWA the mask is clear (OPD 0).

    Parameters
    ----------
    u, v : ndarray, shape (n,), (m,)
        Focal-plane coordinates (lambda_0/D) along x and y.
    config : SCCConfig
        Mask parameters.
    surface_error : ndarray, shape (m, n), optional
        Extra OPD (m) on the mask, e.g. from :func:`~fastscc_ctrl.scc.aberrations.power_law_screen`.
    separation : float, optional
        Pinhole offset (D) the tilt aims at; default ``config.pinhole_separation``
        (:class:`OpticalTrain` passes the offset realised on the pixel lattice).

    Returns
    -------
    ndarray, shape (m, n)
    """
    r2 = u[None, :] ** 2 + v[:, None] ** 2
    inside = r2 <= config.fpm_iwa**2
    sep = config.pinhole_separation if separation is None else separation
    opd = -config.wavelength * sep * u[None, :] + config.bump_amplitude * np.exp(
        -4 * np.log(2) * r2 / config.bump_fwhm**2
    )
    opd = opd + config.fpm_piston
    if surface_error is not None:
        opd = opd + surface_error
    return np.where(inside, opd, 0.0)


def fpm_transmission(config, u, v, wavelength, surface_error=None, separation=None):
    """Complex transmission of the focal-plane mask at ``wavelength``.

    The mask has a fixed physical size and OPD, so at wavelength lambda its phase is
    ``2 pi OPD / lambda`` and, in lambda/D units, its pattern shrinks by lambda_0/lambda
    (this paper section 2.1). ``u, v`` are physical positions in lambda_0/D, so only the
    phase needs scaling here.

    Parameters
    ----------
    config : SCCConfig
        ``fpm`` selects ``"scc"`` (phase only inside the IWA) or ``"opaque"`` (zero inside).
    u, v : ndarray
        Focal-plane coordinates (lambda_0/D).
    wavelength : float
        Wavelength (m).
    surface_error : ndarray, optional
        SCC mask surface error (m OPD); not used by the opaque mask.
    separation : float, optional
        Pinhole offset (D) of the tilt, as in :func:`scc_fpm_opd`.

    Returns
    -------
    ndarray, complex, shape (len(v), len(u))
    """
    inside = circular_aperture(u, v, 2 * config.fpm_iwa).astype(bool)
    if config.fpm == "opaque":
        return np.where(inside, 0.0, 1.0).astype(complex)
    opd = scc_fpm_opd(u, v, config, surface_error, separation)
    return np.where(inside, np.exp(2j * np.pi * opd / wavelength), 1.0)


def wavelengths(config):
    """Wavelengths (m) and weights of the polychromatic sum.

    ``n_wavelengths`` bin centres spread evenly over ``[1 - bw/2, 1 + bw/2] lambda_0``,
    equal photon weights summing to 1; a single wavelength lambda_0 when monochromatic.

    Parameters
    ----------
    config : SCCConfig

    Returns
    -------
    lams, weights : ndarray, shape (n_wavelengths,)
    """
    n = config.n_wavelengths
    frac = (np.arange(n) + 0.5) / n - 0.5
    return config.wavelength * (1 + config.bandwidth * frac), np.full(n, 1 / n)


class OpticalTrain:
    """Pupil -> apodizer -> focal-plane mask -> Lyot stop (+ pinhole) -> detector.

    Holds every MFT matrix (per wavelength), so one frame costs a few small matrix
    products.

    Parameters
    ----------
    config : SCCConfig
        Optical parameters.
    apodizer : ndarray, shape (n_pupil, n_pupil), optional
        Apodizer transmission; computed with :func:`prolate_apodizer` when omitted.
    fpm_surface_error : ndarray, optional
        SCC mask surface error (m OPD) on :attr:`fpm_u` x :attr:`fpm_u`.
    dtype : numpy complex dtype
        ``complex64`` (fast) or ``complex128`` (tests against HCIPy).
    threads : int
        Threads that image the frames of a batch (:meth:`image`), >= 1; default 1.

    Attributes
    ----------
    threads : int
        As given; may be set.
    macs_per_frame : int
        Complex multiply-adds of the matrix products of one frame (all wavelengths): what a
        frame costs, for :meth:`useful_threads`.
    x : ndarray
        Pupil coordinates (D); also the Lyot pupil window.
    x_pinhole, y_pinhole : ndarray
        Pinhole window coordinates (D).
    pinhole_separation : float
        Realised pinhole offset (D), on the pupil pixel lattice.
    u_det : ndarray
        Detector pixel centres (lambda_0/D), ``(i - n/2) / sampling``: pixel ``n/2`` is on axis.
    apodizer_eigenvalue : float or None
        Lambda of the prolate apodizer when it was computed here.
    """

    def __init__(self, config, apodizer=None, fpm_surface_error=None, dtype=np.complex64, threads=1):
        self.config = config
        self.dtype = np.dtype(dtype)
        self.threads = check_threads(threads)
        n = config.n_pupil
        dx = 1.0 / n
        self.x = centred_coordinates(n, dx)
        self.pupil = pupil_support(config)
        self.apodizer_eigenvalue = None
        if apodizer is None:
            apodizer, self.apodizer_eigenvalue = prolate_apodizer(
                self.pupil, self.x, config.fpm_iwa, config.fpm_sampling
            )
        self.apodizer = apodizer
        self.lyot_stop = circular_aperture(self.x, self.x, config.lyot_diameter)
        m = int(round(config.pinhole_separation * n))
        self.pinhole_separation = m * dx
        n_ph = 2 * int(np.ceil(config.pinhole_diameter * n / 2 + 1))
        self.x_pinhole = centred_coordinates(n_ph, dx, self.pinhole_separation)
        self.y_pinhole = centred_coordinates(n_ph, dx)
        self.pinhole = circular_aperture(
            self.x_pinhole, self.y_pinhole, config.pinhole_diameter, (self.pinhole_separation, 0.0)
        )
        q = config.fpm_sampling
        self.fpm_u = centred_coordinates(2 * int(np.ceil(config.fpm_iwa * q)), 1 / q)
        s_det = config.detector_sampling
        n_det = 2 * int(round(config.detector_radius * s_det))
        self.u_det = (np.arange(n_det) - n_det // 2) / s_det
        self.lams, self.weights = wavelengths(config)
        # Entrance-pupil energy: images are in units of this flux per detector pixel.
        self._flux = self.pupil.sum() * dx**2
        self._mats = []
        for lam in self.lams:
            s = config.wavelength / lam
            u = s * self.fpm_u
            ud = s * self.u_det
            # |E_det|^2 = |E_hat(s u)|^2 (s du)^2 / flux: energy per pixel (Parseval).
            w_det = dx * np.sqrt(s / s_det) / self._flux**0.25
            mk = lambda xin, uout, w, sign: mft_matrix(xin, uout, w, sign, self.dtype)  # noqa: E731
            t = fpm_transmission(config, self.fpm_u, self.fpm_u, lam, fpm_surface_error, self.pinhole_separation)
            self._mats.append(
                {
                    "f": mk(self.x, u, dx, -1),
                    "b": mk(u, self.x, s / q, +1),
                    "b_ph_x": mk(u, self.x_pinhole, s / q, +1),
                    "b_ph_y": mk(u, self.y_pinhole, s / q, +1),
                    "d": mk(self.x, ud, w_det, -1),
                    "d_ph_x": mk(self.x_pinhole, ud, w_det, -1),
                    "d_ph_y": mk(self.y_pinhole, ud, w_det, -1),
                    "t_minus_1": (t - 1).astype(self.dtype),
                }
            )
        self._prepare_fast_path()
        n_f, n_ph, n_d = self.fpm_u.size, self.x_pinhole.size, n_det
        self.macs_per_frame = self.lams.size * (2 * n_f * n * (n + n_f) + n_ph * n_f * (n_f + n_ph)
                                                + n_d * (n * n + n_ph * n_ph) + n_d * (n + n_ph) * n_d)

    def _prepare_fast_path(self):
        """Constants of :meth:`image`, all in :attr:`dtype` (or its real type).

        Per wavelength: the transposed matrices as C-contiguous arrays (so every product is
        one BLAS call on contiguous operands in the train's own precision) and the phase
        factor 2 pi / lambda; once: the apodizer, the Lyot stop and the pinhole in the real
        type of :attr:`dtype`.
        """
        rdt = np.finfo(self.dtype).dtype
        self._rdtype = rdt
        self._apodizer_r = self.apodizer.astype(rdt)
        self._stop_r = self.lyot_stop.astype(rdt)
        self._pinhole_r = self.pinhole.astype(rdt)
        self._fast = []
        for k, m in enumerate(self._mats):
            self._fast.append(
                {
                    "k": 2 * np.pi / self.lams[k],
                    "f": m["f"],
                    "f_t": np.ascontiguousarray(m["f"].T),
                    "t1": m["t_minus_1"],
                    "b": m["b"],
                    "b_t": np.ascontiguousarray(m["b"].T),
                    "b_ph_y": m["b_ph_y"],
                    "b_ph_x_t": np.ascontiguousarray(m["b_ph_x"].T),
                    "d": m["d"],
                    "d_t": np.ascontiguousarray(m["d"].T),
                    "d_ph_y": m["d_ph_y"],
                    # the pupil's and the pinhole's right-hand MFTs stacked: one product for both
                    "d_cat_t": np.ascontiguousarray(np.concatenate([m["d"].T, m["d_ph_x"].T], axis=0)),
                }
            )

    def useful_threads(self, threads):
        """The threads worth sharing frames among: ``threads``, or 1 for a frame of fewer than
        :data:`MIN_SHARED_MACS` multiply-adds (:attr:`macs_per_frame`).

        Below that the threads' hand-overs and their turns at the interpreter's lock (a small
        frame is many short numpy calls) cost more than the sharing gains: on two cores a frame
        of 0.62 M multiply-adds (the tests' 32-px pupil) took 2x as long on two threads as on
        one, 2.2 M the same time, 6.5 M 1.5x less and the paper's 27 M 1.8x less
        (``OpticalTrain.image`` of 8 frames, BLAS on one thread).

        Parameters
        ----------
        threads : int
            Threads available (>= 1).

        Returns
        -------
        int
        """
        threads = check_threads(threads)
        return threads if self.macs_per_frame >= MIN_SHARED_MACS else 1

    @property
    def n_det(self):
        """Detector pixels per side."""
        return self.u_det.size

    def lyot_fields(self, e_pupil, k=0):
        """Lyot-plane field on the pupil window and on the pinhole window, before the stop.

        Parameters
        ----------
        e_pupil : ndarray, shape (..., n_pupil, n_pupil)
            Field after the apodizer (and aberrations, DM) at wavelength index ``k``.
        k : int
            Index into :attr:`lams`.

        Returns
        -------
        e_lyot, e_pinhole : ndarray
            Fields on the pupil window and on the pinhole window (semi-analytic method,
            Soummer et al. 2007, eq. 9).
        """
        m = self._mats[k]
        g = m["t_minus_1"] * mft2(e_pupil, m["f"], m["f"])
        e_lyot = e_pupil + mft2(g, m["b"], m["b"])
        e_pinhole = mft2(g, m["b_ph_y"], m["b_ph_x"])
        return e_lyot, e_pinhole

    def detector_field(self, e_lyot, e_pinhole, k=0, pinhole=True):
        """Detector field from the Lyot fields (the Lyot stop and pinhole are applied here).

        Parameters
        ----------
        e_lyot, e_pinhole : ndarray
            From :meth:`lyot_fields`.
        k : int
            Wavelength index.
        pinhole : bool
            False blocks the reference pinhole.

        Returns
        -------
        ndarray, shape (..., n_det, n_det)
            Field whose squared modulus is the fraction of the entrance-pupil flux per pixel.
        """
        m = self._mats[k]
        e = mft2(e_lyot * self.lyot_stop, m["d"], m["d"])
        if pinhole:
            e = e + mft2(e_pinhole * self.pinhole, m["d_ph_y"], m["d_ph_x"])
        return e

    def pupil_field(self, opd=None, amplitude=None, k=0):
        """Field after the apodizer: ``P A a exp(2 pi i OPD / lambda)``.

        Parameters
        ----------
        opd : ndarray, shape (..., n_pupil, n_pupil), optional
            Total optical path difference (m).
        amplitude : ndarray, shape (n_pupil, n_pupil), optional
            Amplitude aberration (1 = none).
        k : int
            Wavelength index.

        Returns
        -------
        ndarray, complex
        """
        a = self.apodizer if amplitude is None else self.apodizer * amplitude
        if opd is None:
            return a.astype(self.dtype)
        phase = (2 * np.pi / self.lams[k]) * np.asarray(opd, dtype=float)
        e = np.empty(phase.shape, dtype=self.dtype)
        e.real = np.cos(phase)
        e.imag = np.sin(phase)
        return e * a

    def image(self, opd=None, amplitude=None, pinhole=True, threads=None):
        """Detector intensity (fraction of entrance-pupil flux per pixel), summed over the band.

        The same computation as :meth:`image_reference` (pupil field, semi-analytic Lyot
        planes, Lyot stop and pinhole, detector MFTs), arranged for speed: every array and
        matrix stays in :attr:`dtype` (complex64: single-precision BLAS, float32 cos/sin),
        transposed matrices are stored contiguous, and the products reuse their outputs.
        Agrees with :meth:`image_reference` of a complex128 train to float32 rounding
        (complex64) or to ~1e-13 of the peak (complex128) (``tests/scc/test_fast_image.py``).
        A batch of OPDs is imaged one frame at a time, into the output: one frame's arrays
        stay in the processor's caches, where a batch's of the paper's 352 x 352 detector do
        not, and a frame goes through the same products and element-wise steps as it would
        alone, so its image is the same to the bit. With ``threads`` > 1 the frames are shared
        among that many threads (:func:`fastscc_ctrl._threads.parallel_map`), each frame still
        computed alone: the images do not depend on it (a small frame stays on one thread:
        :meth:`useful_threads`). Each thread's products run on the
        threads BLAS is allowed (limit BLAS to one, e.g. with ``threadpoolctl``, as
        :func:`fastscc_ctrl.studies.closed_loop.simulate` does, or the two kinds of thread
        compete for the cores).

        Parameters
        ----------
        opd : ndarray, shape (..., n_pupil, n_pupil), optional
            Optical path difference (m) in the pupil.
        amplitude : ndarray, shape (n_pupil, n_pupil), optional
            Amplitude aberration, the same for every frame.
        pinhole : bool
            False blocks the reference pinhole.
        threads : int, optional
            Threads for a batch (>= 1); default :attr:`threads`.

        Returns
        -------
        ndarray, float64, shape (..., n_det, n_det)
        """
        threads = self.useful_threads(self.threads if threads is None else threads)
        rdt = self._rdtype
        a = self._apodizer_r if amplitude is None else self._apodizer_r * np.asarray(amplitude, dtype=rdt)
        n = self.n_det
        if opd is None:
            out = np.empty((n, n))
            self._frame(None, a, pinhole, out)
            return out
        opd = np.asarray(opd, dtype=float)
        frames = opd.reshape((-1,) + opd.shape[-2:])
        out = np.empty((frames.shape[0], n, n))
        parallel_map(lambda i: self._frame(frames[i], a, pinhole, out[i]), range(frames.shape[0]), threads)
        return out.reshape(opd.shape[:-2] + (n, n))

    def _frame(self, opd, a, pinhole, out):
        """One frame of :meth:`image` (``opd`` 2-D or None, ``a`` the apodized amplitude in the
        real type), written into ``out`` (float64, n_det x n_det)."""
        rdt = self._rdtype
        for k, w in enumerate(self.weights):
            m = self._fast[k]
            # Pupil field a exp(i phase), written into its real and imaginary parts.
            if opd is None:
                e = a.astype(self.dtype)
            else:
                phase = np.multiply(opd, m["k"], dtype=rdt, casting="same_kind")
                e = np.empty(phase.shape, dtype=self.dtype)
                np.cos(phase, out=e.real)
                np.sin(phase, out=phase)
                e.real *= a
                np.multiply(phase, a, out=e.imag)
            # Mask plane: G = (T - 1) F E F^T.
            g = m["f"] @ e @ m["f_t"]
            g *= m["t1"]
            # Lyot plane on the pupil window, times the stop: (E + B G B^T) L.
            lyot = m["b"] @ g @ m["b_t"]
            lyot += e
            lyot *= self._stop_r
            if pinhole:
                # D L D^T + D_ph P D_ph_x^T = [D L, D_ph P] [D^T; D_ph_x^T]: one product
                ph = m["b_ph_y"] @ g @ m["b_ph_x_t"]
                ph *= self._pinhole_r
                n_l = lyot.shape[-1]
                left = np.empty((m["d"].shape[0], n_l + ph.shape[-1]), dtype=self.dtype)
                np.matmul(m["d"], lyot, out=left[:, :n_l])
                np.matmul(m["d_ph_y"], ph, out=left[:, n_l:])
                det = left @ m["d_cat_t"]
            else:
                det = m["d"] @ lyot @ m["d_t"]
            parts = det.view(rdt)  # real and imaginary parts interleaved along the last axis
            inten = np.square(parts[:, 0::2])
            inten += np.square(parts[:, 1::2])
            if k == 0:
                out[...] = inten
                out *= w
            else:
                out += w * inten

    def image_reference(self, opd=None, amplitude=None, pinhole=True):
        """Detector intensity by the step-by-step route (:meth:`pupil_field`,
        :meth:`lyot_fields`, :meth:`detector_field`): the reference :meth:`image` is tested against.

        Parameters
        ----------
        opd : ndarray, shape (..., n_pupil, n_pupil), optional
            Optical path difference (m) in the pupil.
        amplitude : ndarray, optional
            Amplitude aberration.
        pinhole : bool
            False blocks the reference pinhole.

        Returns
        -------
        ndarray, float, shape (..., n_det, n_det)
        """
        out = 0.0
        for k, w in enumerate(self.weights):
            e_l, e_ph = self.lyot_fields(self.pupil_field(opd, amplitude, k), k)
            e = self.detector_field(e_l, e_ph, k, pinhole)
            out = out + w * (e.real**2 + e.imag**2)
        return out

    def reference_psf(self):
        """Off-axis (unocculted) PSF: apodizer and Lyot stop, no mask, pinhole blocked.

        Returns
        -------
        ndarray, shape (n_det, n_det)
            Its peak normalises contrast (G18 section 4).
        """
        out = 0.0
        for k, w in enumerate(self.weights):
            m = self._mats[k]
            e = mft2(self.pupil_field(None, None, k) * self.lyot_stop, m["d"], m["d"])
            out = out + w * np.abs(e) ** 2
        return out

    def lyot_intensities(self, opd=None, amplitude=None):
        """Integrated intensity through the pinhole and through the Lyot pupil.

        Parameters
        ----------
        opd, amplitude : ndarray, optional
            Pupil aberrations, as in :meth:`image`.

        Returns
        -------
        pinhole, pupil : float
            Band-averaged energy (fraction of the entrance flux) through each opening;
            their ratio is the paper's "about nine" (section 3.1).
        """
        dx2 = (self.x[1] - self.x[0]) ** 2 / self._flux
        ph = pu = 0.0
        for k, w in enumerate(self.weights):
            e_l, e_ph = self.lyot_fields(self.pupil_field(opd, amplitude, k), k)
            ph += w * float(np.sum(np.abs(e_ph * self.pinhole) ** 2)) * dx2
            pu += w * float(np.sum(np.abs(e_l * self.lyot_stop) ** 2)) * dx2
        return ph, pu
