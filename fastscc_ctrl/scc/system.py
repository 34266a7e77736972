"""The end-to-end SCC system: static aberrations + DM + optics + detector (+ photon noise).

This is the object a closed-loop study drives: ``image(dm_command, phase_screen, rng,
photon_noise)`` returns one frame.
"""

import dataclasses

import numpy as np

from .aberrations import static_aberrations
from .contrast import contrast_5sigma, dark_hole_mask
from .dm import DeformableMirror, fourier_modes
from .optics import OpticalTrain, pupil_support
from .photometry import add_photon_noise, photons_per_frame

__all__ = ["SCCSystem"]


class SCCSystem:
    """An SCC instrument with fixed static aberrations.

    Parameters
    ----------
    config : SCCConfig
        Parameters.
    static_opd : ndarray, shape (n_pupil, n_pupil), optional
        Static OPD (m); none when omitted.
    static_amplitude : ndarray, shape (n_pupil, n_pupil), optional
        Static amplitude (1 = none).
    apodizer : ndarray, optional
        Reuse an apodizer (else the prolate eigen-apodizer is computed).
    fpm_surface_error : ndarray, optional
        SCC mask surface error (m OPD) on ``optics.fpm_u``.
    dtype : numpy complex dtype
        ``complex64`` (default, fast) or ``complex128``.
    threads : int
        Threads that image a batch of frames (:attr:`OpticalTrain.threads`), >= 1; default 1.

    Attributes
    ----------
    optics : OpticalTrain
    dm : DeformableMirror
    modes : FourierModes
        The control modes and their (kx, ky) layout.
    psf_peak : float
        Peak of the unocculted PSF (contrast normalisation).
    n_photons : float
        Photo-electrons per frame entering the optics.
    """

    def __init__(
        self, config, static_opd=None, static_amplitude=None, apodizer=None, fpm_surface_error=None, dtype=np.complex64,
        threads=1,
    ):
        self.config = config
        self.optics = OpticalTrain(config, apodizer, fpm_surface_error, dtype, threads)
        self.dm = DeformableMirror(config, self.optics.x)
        transfer = self.dm.transfer if config.probe_normalisation == "pupil" else None
        self.modes = fourier_modes(config, self.dm.x_act, transfer)
        self.static_opd = static_opd
        self.static_amplitude = static_amplitude
        self._fpm_surface_error = fpm_surface_error
        self.psf_peak = float(self.optics.reference_psf().max())
        self.n_photons = photons_per_frame(config)
        self._dark_holes = {}  # inner radius -> mask (dark_hole)

    @classmethod
    def with_static_aberrations(cls, config, rng, **kwargs):
        """Build a system with the static phase and amplitude screens of ``config``.

        Parameters
        ----------
        config : SCCConfig
        rng : numpy.random.Generator
            Draws the two screens.
        **kwargs
            Passed to :class:`SCCSystem`.

        Returns
        -------
        SCCSystem
        """
        opd, amp = static_aberrations(config, pupil_support(config), rng)
        return cls(config, opd, amp, **kwargs)

    def variant(self, **changes):
        """Same static aberrations and apodizer with some parameters changed.

        Parameters
        ----------
        **changes
            :class:`SCCConfig` fields, e.g. ``fpm="opaque"``.

        Returns
        -------
        SCCSystem
        """
        config = dataclasses.replace(self.config, **changes)
        return SCCSystem(
            config,
            self.static_opd,
            self.static_amplitude,
            apodizer=self.optics.apodizer,
            fpm_surface_error=self._fpm_surface_error,
            dtype=self.optics.dtype,
            threads=self.optics.threads,
        )

    def pupil_opd(self, dm_command=None, phase_screen=None):
        """Total pupil OPD (m): static + DM + extra screen (None when all are absent).

        Parameters
        ----------
        dm_command : ndarray, shape (..., n_act, n_act), optional
            Actuator commands (m OPD).
        phase_screen : ndarray, shape (n_pupil, n_pupil), optional
            Extra OPD (m), e.g. :meth:`FrozenFlowScreen.opd`.

        Returns
        -------
        ndarray or None
        """
        opd = None
        for term in (
            self.static_opd,
            None if dm_command is None else self.dm.opd(dm_command),
            phase_screen,
        ):
            if term is not None:
                opd = term if opd is None else opd + term
        return opd

    def image(self, dm_command=None, phase_screen=None, rng=None, photon_noise=False, pinhole=True):
        """One detector frame.

        Parameters
        ----------
        dm_command : ndarray, shape (..., n_act, n_act), optional
            Actuator commands (m OPD); leading axes give a batch of frames.
        phase_screen : ndarray, shape (n_pupil, n_pupil), optional
            Extra OPD (m), e.g. the atmospheric residual.
        rng : numpy.random.Generator, optional
            Needed with ``photon_noise``.
        photon_noise : bool
            Draw Poisson noise for :attr:`n_photons` photo-electrons per frame.
        pinhole : bool
            False blocks the reference pinhole.

        Returns
        -------
        ndarray, shape (..., n_det, n_det)
            Fraction of the entrance-pupil flux per pixel (multiply by :attr:`n_photons`
            for photo-electrons).
        """
        img = self.optics.image(self.pupil_opd(dm_command, phase_screen), self.static_amplitude, pinhole)
        if photon_noise:
            img = add_photon_noise(img, self.n_photons, rng)
        return img

    def lyot_intensities(self, dm_command=None):
        """Integrated intensity through the pinhole and through the Lyot pupil.

        Parameters
        ----------
        dm_command : ndarray, optional

        Returns
        -------
        pinhole, pupil : float
        """
        return self.optics.lyot_intensities(self.pupil_opd(dm_command), self.static_amplitude)

    def dark_hole(self, inner=None):
        """Detector mask of the configured dark hole (half or full), outside ``inner``.

        Parameters
        ----------
        inner : float, optional
            Inner radius (lambda/D); default ``effective_iwa``.

        Returns
        -------
        ndarray of bool
            A new array each call (the masks are made once per inner radius and copied).
        """
        c = self.config
        inner = c.effective_iwa if inner is None else float(inner)
        if inner not in self._dark_holes:
            self._dark_holes[inner] = dark_hole_mask(self.optics.u_det, c.dark_hole_size, c.dark_hole == "half", inner)
        return self._dark_holes[inner].copy()

    def contrast(self, image):
        """5-sigma contrast over the dark hole (outside the effective IWA).

        Parameters
        ----------
        image : ndarray
            Frame from :meth:`image`.

        Returns
        -------
        float
        """
        return contrast_5sigma(image, self.psf_peak, self.dark_hole())

