"""Batched SCC images over many focal-plane-mask designs and wavelengths (mask studies).

The propagation is the one of :class:`~fastscc_ctrl.scc.optics.OpticalTrain`: the
semi-analytic Lyot method (Soummer et al. 2007, Opt. Express 15, 15935, eq. 9),

    E_L = E_A + B[(T - 1) F E_A],

with the Lyot plane evaluated on the pupil window and on the pinhole window, each
propagated to the detector by its own matrix Fourier transform. A mask study changes only
the mask transmission T, so the mask-plane field ``F E_A`` and the detector field of the
unmasked pupil are computed once per wavelength, and a whole batch of masks then costs one
element-wise product and the Lyot and detector transforms, in stacked matrix products.

Chromatic model (this paper, section 2.1): the mask has a fixed physical size and OPD, so at
wavelength lambda its pattern in lambda/D is ``lambda_0 / lambda`` times its pattern in
lambda_0/D (the IWA and the bump FWHM scale with lambda) and its phase is
``2 pi OPD / lambda``. The detector plane either magnifies with wavelength (pixels of fixed
physical size, as :class:`OpticalTrain`) or, as in the paper's section 2 ("we do not
simulate magnification with wavelength in the detector plane"), keeps the same pixels in
lambda/D at every wavelength (``detector_magnification=False``).
"""

import numpy as np

from .mft import mft_matrix
from .sensing import central_mask, detector_window, mtf, mtf_frequencies, sidelobe_mask

__all__ = ["MaskImager", "band_wavelengths", "fringe_visibilities"]

_PARTS = ("both", "pupil", "pinhole")


def band_wavelengths(centre, bandwidth, n):
    """Wavelengths and weights of one band, the rule of :func:`~fastscc_ctrl.scc.optics.wavelengths`.

    ``n`` bin centres spread evenly over ``[1 - bw/2, 1 + bw/2] centre``, equal weights.

    Parameters
    ----------
    centre : float
        Central wavelength (m), > 0.
    bandwidth : float
        Fractional bandpass Delta lambda / lambda, in [0, 1) (0: ``n`` copies of ``centre``).
    n : int
        Number of wavelengths, >= 1.

    Returns
    -------
    lams, weights : ndarray, shape (n,)
    """
    if not (isinstance(n, (int, np.integer)) and n >= 1):
        raise ValueError(f"n must be an integer >= 1, got {n!r}")
    if not (centre > 0 and 0 <= bandwidth < 1):
        raise ValueError(f"centre must be > 0 (m) and bandwidth in [0, 1), got {centre}, {bandwidth}")
    frac = (np.arange(n) + 0.5) / n - 0.5
    return centre * (1 + bandwidth * frac), np.full(n, 1.0 / n)


def fringe_visibilities(images, optics):
    """Fringe visibility ``sum |MTF| m1 / sum |MTF| m2`` of a stack of images (paper section 2.2).

    The same computation as :func:`~fastscc_ctrl.scc.sensing.fringe_visibility` (the image
    times the detector window, its DFT, the side-lobe mask m1 and the central mask m2),
    vectorised over leading axes.

    Parameters
    ----------
    images : ndarray, shape (..., n_det, n_det)
        SCC images.
    optics : OpticalTrain or MaskImager
        Gives the Lyot-stop geometry, the detector grid and the sampling.

    Returns
    -------
    ndarray, shape (...)
    """
    c = optics.config
    if c.detector_sampling < 4:
        raise ValueError(f"detector_sampling must be >= 4 for SCC sensing, got {c.detector_sampling}")
    f = mtf_frequencies(optics.n_det, c.detector_sampling)
    m1 = sidelobe_mask(f, optics.pinhole_separation, c.lyot_diameter, c.pinhole_diameter)
    m2 = central_mask(f, c.lyot_diameter)
    w = detector_window(optics)
    a = np.abs(mtf(np.asarray(images) * (w[:, None] * w[None, :])))
    return a[..., m1].sum(axis=-1) / a[..., m2].sum(axis=-1)


def _sandwich(a, x, b):
    """``a @ x[i] @ b.T`` for a stack ``x`` (k, p, q), as two large matrix products.

    Stacked ``matmul`` calls one small product per slice, which a threaded BLAS runs
    poorly; here the slices are laid side by side so each side is one product.
    Returns a (transposed) view of shape (k, a.shape[0], b.shape[0]).
    """
    k, p, q = x.shape
    t = (x.reshape(k * p, q) @ b.T).reshape(k, p, b.shape[0])  # x_i b^T
    u = np.ascontiguousarray(t.transpose(0, 2, 1)).reshape(-1, p) @ a.T  # (a x_i b^T)^T, stacked
    return u.reshape(k, b.shape[0], a.shape[0]).transpose(0, 2, 1)


class MaskImager:
    """Detector images of one optical train for a batch of SCC mask OPD maps.

    Parameters
    ----------
    optics : OpticalTrain
        Geometry: pupil, apodizer, Lyot stop, pinhole, mask grid ``fpm_u`` and detector grid.
        (Its own wavelengths and mask are not used.)
    lams : array_like, shape (n_lam,)
        Wavelengths (m) at which monochromatic fields are computed; bands are weighted
        sums over them (see :meth:`images`).
    pupil_opd : ndarray, shape (n_pupil, n_pupil), optional
        Pupil OPD (m), e.g. static aberrations.
    pupil_amplitude : ndarray, shape (n_pupil, n_pupil), optional
        Pupil amplitude (1 = none).
    detector_magnification : bool
        True: detector pixels of fixed physical size (the image magnifies as lambda, as
        :class:`OpticalTrain`); False: the same pixels in lambda/D at every wavelength
        (the paper's section 2).
    dtype : numpy complex dtype
        ``complex64`` (fast) or ``complex128``.
    chunk : int
        Masks propagated together (bounds the memory: ~chunk x n_det^2 x 16 bytes).

    Attributes
    ----------
    config, x, fpm_u, u_det, pinhole_separation, n_det
        From ``optics``.
    lams : ndarray
        The wavelengths.
    inside : ndarray of bool, shape (n_f, n_f)
        Mask pixels inside the IWA (physical radius ``fpm_iwa`` lambda_0/D).
    """

    def __init__(self, optics, lams, pupil_opd=None, pupil_amplitude=None, detector_magnification=False,
                 dtype=np.complex64, chunk=16):
        if not (isinstance(chunk, (int, np.integer)) and chunk >= 1):
            raise ValueError(f"chunk must be an integer >= 1, got {chunk!r}")
        self.optics = optics
        self.config = c = optics.config
        self.x = optics.x
        self.fpm_u = optics.fpm_u
        self.u_det = optics.u_det
        self.pinhole_separation = optics.pinhole_separation
        self.detector_magnification = bool(detector_magnification)
        self.dtype = np.dtype(dtype)
        self.chunk = int(chunk)
        self.lams = np.atleast_1d(np.asarray(lams, dtype=float))
        if self.lams.ndim != 1 or np.any(self.lams <= 0):
            raise ValueError("lams must be a 1-D array of wavelengths > 0 (m)")
        u = self.fpm_u
        self.inside = u[None, :] ** 2 + u[:, None] ** 2 <= c.fpm_iwa**2
        dx = self.x[1] - self.x[0]
        q = c.fpm_sampling
        s_det = c.detector_sampling
        flux = optics.pupil.sum() * dx**2
        a = optics.apodizer if pupil_amplitude is None else optics.apodizer * pupil_amplitude
        self._stop = optics.lyot_stop.astype(np.finfo(self.dtype).dtype)
        self._pinhole = optics.pinhole.astype(self._stop.dtype)
        self._mats = []
        for lam in self.lams:
            s = c.wavelength / lam  # lambda_0 / lambda: physical lambda_0/D -> lambda/D
            uk = s * u
            s_d = s if self.detector_magnification else 1.0
            ud = s_d * self.u_det
            # Energy per pixel of side (s_d / s_det) lambda/D (Parseval), as OpticalTrain.
            w_det = dx * np.sqrt(s_d / s_det) / flux**0.25
            mk = lambda xin, uout, w, sign: mft_matrix(xin, uout, w, sign, self.dtype)  # noqa: E731
            e = a if pupil_opd is None else a * np.exp(2j * np.pi * np.asarray(pupil_opd) / lam)
            e = e.astype(self.dtype)
            f = mk(self.x, uk, dx, -1)
            d = mk(self.x, ud, w_det, -1)
            self._mats.append({
                "k": 2 * np.pi / lam,
                "a": f @ e @ f.T,  # mask-plane field F E_A
                "b": mk(uk, self.x, s / q, +1),
                "b_ph_y": mk(uk, optics.y_pinhole, s / q, +1),
                "b_ph_x": mk(uk, optics.x_pinhole, s / q, +1),
                "d": d,
                "d_ph_y": mk(optics.y_pinhole, ud, w_det, -1),
                "d_ph_x": mk(optics.x_pinhole, ud, w_det, -1),
                "e_stop": e * self._stop,
                "det0": d @ (e * self._stop) @ d.T,  # unmasked pupil on the detector
                "det0_t": np.ascontiguousarray((d @ (e * self._stop) @ d.T).T),
                "det_ref": d @ (optics.apodizer * self._stop).astype(self.dtype) @ d.T,  # no aberrations
            })

    @property
    def n_det(self):
        """Detector pixels per side."""
        return self.u_det.size

    @property
    def n_lam(self):
        """Number of wavelengths."""
        return self.lams.size

    def mask_plane_field(self, k):
        """Field of the star on the mask grid at wavelength index ``k``: ``F E_A``.

        Parameters
        ----------
        k : int
            Index into :attr:`lams`.

        Returns
        -------
        ndarray, complex, shape (n_f, n_f)
            On :attr:`fpm_u` (physical, lambda_0/D), i.e. at ``(lambda_0 / lambda) fpm_u``
            in lambda/D; in units where the entrance pupil's field is 1.
        """
        return self._mats[k]["a"].copy()

    def _opd_maps(self, opd):
        opd = np.asarray(opd, dtype=float)
        n_f = self.fpm_u.size
        if opd.shape[-2:] != (n_f, n_f):
            raise ValueError(f"mask OPD maps must have shape (..., {n_f}, {n_f}) on fpm_u, got {opd.shape}")
        return np.where(self.inside, opd, 0.0)

    def _fields(self, opd, k):
        """Pupil-window and pinhole detector fields at wavelength index ``k`` (batch, n_det, n_det)."""
        m = self._mats[k]
        phase = m["k"] * opd
        g = (np.cos(phase) - 1 + 1j * np.sin(phase)).astype(self.dtype)  # T - 1
        g *= m["a"]
        lyot = _sandwich(m["b"], g, m["b"])
        lyot *= self._stop
        det_s = _sandwich(m["d"], lyot, m["d"])
        det_s_t = det_s.transpose(0, 2, 1)  # the contiguous array behind the view
        det_s_t += m["det0_t"]
        ph = _sandwich(m["b_ph_y"], g, m["b_ph_x"])
        ph *= self._pinhole
        det_r = _sandwich(m["d_ph_y"], ph, m["d_ph_x"])
        return det_s, det_r, lyot, ph

    def _intensities_t(self, block, w, part):
        """Band intensities of a block of masks, transposed (..., x, y) and C-contiguous."""
        img_t = np.zeros((block.shape[0], w.shape[0], self.n_det, self.n_det))
        for k in range(self.n_lam):
            det_s, det_r, _, _ = self._fields(block, k)
            # _sandwich returns transposed views of contiguous arrays: work on those.
            e_t = {"both": det_s + det_r, "pupil": det_s, "pinhole": det_r}[part].transpose(0, 2, 1)
            inten = e_t.real**2
            inten += e_t.imag**2
            for b in np.flatnonzero(w[:, k]):
                img_t[:, b] += w[b, k] * inten
        return img_t

    def images(self, opd, weights=None, part="both"):
        """Band images for each mask: ``sum_k weights[b, k] |E_det(mask, lambda_k)|^2``.

        Parameters
        ----------
        opd : ndarray, shape (n_mask, n_f, n_f)
            Mask OPD maps (m) on :attr:`fpm_u` (lambda_0/D, physical); only the values inside
            the IWA are used, the mask is clear outside, e.g. from
            :func:`~fastscc_ctrl.scc.optics.scc_fpm_opd`.
        weights : ndarray, shape (n_band, n_lam), optional
            Weights of the wavelengths in each band (default: one band, equal weights).
        part : {"both", "pupil", "pinhole"}
            The full SCC image, or the light of the Lyot pupil alone or of the pinhole alone.

        Returns
        -------
        ndarray, float64, shape (n_mask, n_band, n_det, n_det)
            Fraction of the entrance-pupil flux per pixel.
        """
        return self._reduce(opd, weights, part, None)

    def visibilities(self, opd, weights=None):
        """Fringe visibility of each mask in each band (:func:`fringe_visibilities` of :meth:`images`).

        Parameters
        ----------
        opd : ndarray, shape (n_mask, n_f, n_f)
            Mask OPD maps (m), as in :meth:`images`.
        weights : ndarray, shape (n_band, n_lam), optional
            Band weights, as in :meth:`images`.

        Returns
        -------
        ndarray, shape (n_mask, n_band)
        """
        return self._reduce(opd, weights, "both", lambda im: fringe_visibilities(im, self))

    def lyot_energies(self, opd, weights=None):
        """Band-weighted energy through the pinhole and through the Lyot pupil (Parseval).

        Parameters
        ----------
        opd : ndarray, shape (n_mask, n_f, n_f)
            Mask OPD maps (m).
        weights : ndarray, shape (n_band, n_lam), optional
            Band weights.

        Returns
        -------
        pinhole, pupil : ndarray, shape (n_mask, n_band)
            Fractions of the entrance-pupil flux (as :meth:`OpticalTrain.lyot_intensities`).
        """
        opd, w = self._prepare(opd, weights)
        n_in = self.optics.pupil.sum()  # |E|^2 dx^2 / (entrance flux = n_in dx^2)
        ph_e = np.zeros((opd.shape[0], w.shape[0]))
        pu_e = np.zeros_like(ph_e)
        for k in range(self.n_lam):
            _, _, lyot, ph = self._fields(opd, k)
            lyot += self._mats[k]["e_stop"]
            ph_e += np.outer(np.sum(np.abs(ph) ** 2, axis=(-2, -1)) / n_in, w[:, k])
            pu_e += np.outer(np.sum(np.abs(lyot) ** 2, axis=(-2, -1)) / n_in, w[:, k])
        return ph_e, pu_e

    def reference_psf(self, weights=None):
        """Band images of the off-axis (unocculted) PSF: apodizer and Lyot stop, no aberrations, no mask.

        Parameters
        ----------
        weights : ndarray, shape (n_band, n_lam), optional
            Band weights, as in :meth:`images`.

        Returns
        -------
        ndarray, shape (n_band, n_det, n_det)
            Its peak normalises contrast (G18 section 4), as :meth:`OpticalTrain.reference_psf`.
        """
        _, w = self._prepare(np.zeros((self.fpm_u.size,) * 2), weights)
        psf = np.stack([np.abs(m["det_ref"]) ** 2 for m in self._mats]).astype(float)
        return np.tensordot(w, psf, axes=(1, 0))

    def _prepare(self, opd, weights):
        opd = self._opd_maps(opd)
        if opd.ndim == 2:
            opd = opd[None]
        if weights is None:
            weights = np.full((1, self.n_lam), 1.0 / self.n_lam)
        weights = np.atleast_2d(np.asarray(weights, dtype=float))
        if weights.shape[-1] != self.n_lam:
            raise ValueError(f"weights must have shape (n_band, {self.n_lam}), got {weights.shape}")
        return opd, weights

    def _reduce(self, opd, weights, part, reduce):
        if part not in _PARTS:
            raise ValueError(f"part must be one of {_PARTS}, got {part!r}")
        opd, w = self._prepare(opd, weights)
        out = []
        for i0 in range(0, opd.shape[0], self.chunk):
            img = self._intensities_t(opd[i0:i0 + self.chunk], w, part).transpose(0, 1, 3, 2)
            out.append(np.ascontiguousarray(img) if reduce is None else reduce(img))
        return np.concatenate(out, axis=0)
