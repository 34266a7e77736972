"""Parameters of the SCC simulator: one frozen dataclass, validated on construction.

Defaults follow Gerard et al. (2018, SPIE, "Fast focal plane wavefront sensing on
ground-based telescopes"), section 3.1, which reuses the G18 set-up (Gerard et al. 2018,
AJ 156, 106): lambda_0 = 1.65 um, 1 % bandpass, 32 x 32 actuator DM, 2.5 lambda/D IWA
apodized Lyot coronagraph with an SCC focal-plane mask, 25 nm rms (PSD ~ k^-1.5) static
phase, 1 % rms (PSD ~ k^-2) amplitude, 100 nm rms (PSD ~ k^-2) residual AO atmosphere.
Telescope: an unobstructed 8 m circular pupil (8-10 m class).
"""

import dataclasses
import math
import tomllib
from dataclasses import dataclass

__all__ = ["SCCConfig", "load_config"]

_FPM_KINDS = ("scc", "opaque")
_DARK_HOLES = ("half", "full")
_PROBE_NORMS = ("pupil", "actuators")
_RECONSTRUCTORS = ("map", "tsvd")


def _check_range(name, value, low, high, low_open=False, high_open=False, allow_inf=False):
    """Raise ValueError naming ``name`` unless ``value`` lies in the interval (``allow_inf``: an
    infinite value is checked against the interval like any other)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) or math.isnan(value) \
            or (math.isinf(value) and not allow_inf):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    lo_ok = value > low if low_open else value >= low
    hi_ok = value < high if high_open else value <= high
    if not (lo_ok and hi_ok):
        lb = "(" if low_open else "["
        hb = ")" if high_open else "]"
        raise ValueError(f"{name} must be in {lb}{low}, {high}{hb}, got {value}")


def _check_int(name, value, low, high):
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{name} must be an integer in [{low}, {high}], got {value!r}")
    _check_range(name, value, low, high)


@dataclass(frozen=True)
class SCCConfig:
    """Parameters of the SCC optical train, aberrations, DM, detector and calibration.

    All lengths are in metres, angles in the focal plane in lambda_0/D, pupil-plane
    positions in units of the pupil diameter D.

    Parameters
    ----------
    wavelength : float
        Central wavelength lambda_0 (m), in [1e-7, 2e-5]. Default 1.65e-6 (H band).
    bandwidth : float
        Fractional bandpass Delta lambda / lambda_0, in (0, 0.5]. Used for the photon flux
        and, with ``n_wavelengths > 1``, for the polychromatic sum. Default 0.01.
    n_wavelengths : int
        Number of wavelengths summed over the bandpass, in [1, 21]; 1 = monochromatic.
    diameter : float
        Telescope diameter D (m), in (0, 100]. Default 8.0 (unobstructed circle).
    n_pupil : int
        Pupil samples across D, even, in [16, 1024]. Default 128.
    fpm : str
        Focal-plane mask: ``"scc"`` (phase-only inside the IWA, G18 section 2) or
        ``"opaque"`` (amplitude mask of the same radius, a classical APLC).
    fpm_iwa : float
        Radius of the focal-plane mask (lambda_0/D), in (0.5, 10]. Default 2.5.
    fpm_sampling : int
        Focal-plane-mask samples per lambda_0/D (semi-analytic propagation), in [4, 64].
    bump_fwhm : float
        FWHM of the Gaussian bump of the SCC mask (lambda_0/D), in (0, 10]. Default 0.64,
        the fringe-visibility optimum of this model (``sims/scc_calibration.py``); the
        paper's optimum for its own APLC is 2.4.
    bump_amplitude : float
        Peak optical path difference of the bump (m, transmitted OPD, phase
        2 pi OPD / lambda), in [0, 2e-5]. Default 1.7e-7 (this model's optimum; the
        paper's is 2.8e-6).
    fpm_piston : float
        Extra OPD inside the SCC mask's IWA (m), in [-2e-5, 2e-5]. Default 0.
    pinhole_separation : float
        Distance of the Lyot-stop reference pinhole from the pupil centre along +x
        (units of D), in [1.5, 3]; rounded to the pupil pixel lattice. Default 1.6.
    pinhole_diameter : float
        Pinhole diameter (units of D), in (0, 0.2]. Default 0.05: the reference PSF's first
        null (1.22 / 0.05 = 24.4 lambda/D) lies beyond the dark-hole corners (22.6 lambda/D).
    lyot_diameter : float
        Diameter of the Lyot stop's pupil (units of D), in (0, 1]. Default 1.
    detector_sampling : int
        Detector pixels per lambda_0/D, in [2, 32]. Default 8. Sensing needs >= 4 (the MTF
        side lobe reaches separation + (D_L + d_p)/2 = 2.1 D and the image's Nyquist
        frequency is sampling/2 D); 2 or 3 serve imaging only (e.g. the benchmark).
    detector_radius : float
        Half-width of the detector field (lambda_0/D), in [4, 64]. Default 22.
    n_actuators : int
        Actuators across D (square DM), even, in [4, 64]. Default 32.
    actuator_coupling : float
        Gaussian influence-function value at the neighbouring actuator, in (0, 0.5].
    static_phase_rms, static_phase_exponent : float
        Static OPD rms over the pupil (m, in [0, 1e-6]) and PSD exponent p (PSD ~ k^-p,
        in [0, 6]). Defaults 25e-9 and 1.5.
    static_amplitude_rms, static_amplitude_exponent : float
        Static fractional amplitude rms (in [0, 0.5]) and PSD exponent. Defaults 0.01, 2.
    atmosphere_rms, atmosphere_exponent : float
        Residual AO OPD rms (m, in [0, 1e-5]) and PSD exponent. Defaults 100e-9, 2.
    wind_speed : float
        Frozen-flow speed (m/s), in [0, 100]. Default 10.
    wind_direction_deg : float
        Frozen-flow direction, degrees counter-clockwise from +x, in [-360, 360].
    star_magnitude : float
        H-band (Vega) magnitude of the star, in [-5, 25]. Default 0.
    throughput : float
        End-to-end optical throughput outside the simulated coronagraph, in (0, 1].
    quantum_efficiency : float
        Detector QE, in (0, 1]. Default 0.8.
    frame_time : float
        Exposure time of one frame (s), in (0, 100]. Default 0.004 (250 Hz).
    dark_hole : str
        ``"half"`` (x > 0; static aberrations: phase and amplitude) or ``"full"``
        (atmosphere, ~no amplitude error), paper section 3.1.
    dark_hole_size : float
        Half-width of the square dark hole (lambda_0/D), in (0, 64], at most
        ``detector_radius`` and ``n_actuators / 2`` (the DM's reach). Default 16 (N/2).
    effective_iwa : float
        Probes with separation <= this (lambda_0/D) are set to zero, in [0, 64]. Default 5.
    probe_amplitude : float
        Amplitude (m OPD) of the sine/cosine probes, in (0, 1e-6].
    probe_normalisation : str
        ``"pupil"`` (default): ``probe_amplitude`` is the probe's amplitude in the pupil (the
        paper's "entrance pupil sine/cosine"; actuator patterns divided by the DM's response,
        :func:`~fastscc_ctrl.scc.dm.fourier_modes`); ``"actuators"``: its amplitude on the
        actuators (the Gaussian influence functions then pass 0.30 of it at 15.5 cycles/D).
    svd_cutoff : float
        Relative singular-value cutoff of the covariance pseudo-inverse, in [0, 1). Default
        3e-3, tuned on the photon-noise closed loop of ``sims/configs/paper.toml``
        (``reports/calibration/``: the full-dark-hole contrast after 2 s with g = 1.1 is
        lowest there; 1e-3 is within 2 %). The paper's 0.15, tuned on one static correction
        of its system, keeps only 117 of 944 modes here; a cutoff c on C = R R^T is sqrt(c) on
        the singular values of R (0.15 -> 0.387, 3e-3 -> 0.055).
    sensing_sampling : int
        Samples per lambda_0/D of the I_- vector used by the reconstructor, in [1, 8].
    reconstructor : str
        ``"map"`` (default): the maximum a posteriori reconstructor, regularised by the star's
        photon noise and the aberrations' modal variance, nothing tuned; ``"tsvd"``: the
        truncated-SVD least squares with ``svd_cutoff``
        (:mod:`fastscc_ctrl.scc.calibration`). The truncated SVD tuned at m_H = 0 diverges
        on a fainter star (``reports/closed_loop``).
    """

    wavelength: float = 1.65e-6
    bandwidth: float = 0.01
    n_wavelengths: int = 1
    diameter: float = 8.0
    n_pupil: int = 128
    fpm: str = "scc"
    fpm_iwa: float = 2.5
    fpm_sampling: int = 16
    bump_fwhm: float = 0.64
    bump_amplitude: float = 1.7e-7
    fpm_piston: float = 0.0
    pinhole_separation: float = 1.6
    pinhole_diameter: float = 0.05
    lyot_diameter: float = 1.0
    detector_sampling: int = 8
    detector_radius: float = 22.0
    n_actuators: int = 32
    actuator_coupling: float = 0.15
    static_phase_rms: float = 25e-9
    static_phase_exponent: float = 1.5
    static_amplitude_rms: float = 0.01
    static_amplitude_exponent: float = 2.0
    atmosphere_rms: float = 100e-9
    atmosphere_exponent: float = 2.0
    wind_speed: float = 10.0
    wind_direction_deg: float = 0.0
    star_magnitude: float = 0.0
    throughput: float = 0.1
    quantum_efficiency: float = 0.8
    frame_time: float = 0.004
    dark_hole: str = "half"
    dark_hole_size: float = 16.0
    effective_iwa: float = 5.0
    probe_amplitude: float = 5e-9
    probe_normalisation: str = "pupil"
    svd_cutoff: float = 3e-3
    sensing_sampling: int = 1
    reconstructor: str = "map"

    def __post_init__(self):
        _check_range("wavelength", self.wavelength, 1e-7, 2e-5)
        _check_range("bandwidth", self.bandwidth, 0, 0.5, low_open=True)
        _check_int("n_wavelengths", self.n_wavelengths, 1, 21)
        _check_range("diameter", self.diameter, 0, 100, low_open=True)
        _check_int("n_pupil", self.n_pupil, 16, 1024)
        if self.n_pupil % 2:
            raise ValueError(f"n_pupil must be even, in [16, 1024], got {self.n_pupil}")
        if self.fpm not in _FPM_KINDS:
            raise ValueError(f"fpm must be one of {_FPM_KINDS}, got {self.fpm!r}")
        _check_range("fpm_iwa", self.fpm_iwa, 0.5, 10, low_open=True)
        _check_int("fpm_sampling", self.fpm_sampling, 4, 64)
        _check_range("bump_fwhm", self.bump_fwhm, 0, 10, low_open=True)
        _check_range("bump_amplitude", self.bump_amplitude, 0, 2e-5)
        _check_range("fpm_piston", self.fpm_piston, -2e-5, 2e-5)
        _check_range("pinhole_separation", self.pinhole_separation, 1.5, 3)
        _check_range("pinhole_diameter", self.pinhole_diameter, 0, 0.2, low_open=True)
        _check_range("lyot_diameter", self.lyot_diameter, 0, 1, low_open=True)
        _check_int("detector_sampling", self.detector_sampling, 2, 32)
        _check_range("detector_radius", self.detector_radius, 4, 64)
        _check_int("n_actuators", self.n_actuators, 4, 64)
        if self.n_actuators % 2:
            raise ValueError(f"n_actuators must be even, in [4, 64], got {self.n_actuators}")
        _check_range("actuator_coupling", self.actuator_coupling, 0, 0.5, low_open=True)
        _check_range("static_phase_rms", self.static_phase_rms, 0, 1e-6)
        _check_range("static_phase_exponent", self.static_phase_exponent, 0, 6)
        _check_range("static_amplitude_rms", self.static_amplitude_rms, 0, 0.5)
        _check_range("static_amplitude_exponent", self.static_amplitude_exponent, 0, 6)
        _check_range("atmosphere_rms", self.atmosphere_rms, 0, 1e-5)
        _check_range("atmosphere_exponent", self.atmosphere_exponent, 0, 6)
        _check_range("wind_speed", self.wind_speed, 0, 100)
        _check_range("wind_direction_deg", self.wind_direction_deg, -360, 360)
        _check_range("star_magnitude", self.star_magnitude, -5, 25)
        _check_range("throughput", self.throughput, 0, 1, low_open=True)
        _check_range("quantum_efficiency", self.quantum_efficiency, 0, 1, low_open=True)
        _check_range("frame_time", self.frame_time, 0, 100, low_open=True)
        if self.dark_hole not in _DARK_HOLES:
            raise ValueError(f"dark_hole must be one of {_DARK_HOLES}, got {self.dark_hole!r}")
        _check_range("dark_hole_size", self.dark_hole_size, 0, 64, low_open=True)
        _check_range("effective_iwa", self.effective_iwa, 0, 64)
        _check_range("probe_amplitude", self.probe_amplitude, 0, 1e-6, low_open=True)
        if self.probe_normalisation not in _PROBE_NORMS:
            raise ValueError(f"probe_normalisation must be one of {_PROBE_NORMS}, got {self.probe_normalisation!r}")
        _check_range("svd_cutoff", self.svd_cutoff, 0, 1, high_open=True)
        _check_int("sensing_sampling", self.sensing_sampling, 1, 8)
        if self.reconstructor not in _RECONSTRUCTORS:
            raise ValueError(f"reconstructor must be one of {_RECONSTRUCTORS}, got {self.reconstructor!r}")
        if self.dark_hole_size > self.detector_radius:
            raise ValueError(
                f"dark_hole_size must be <= detector_radius ({self.detector_radius}), "
                f"got {self.dark_hole_size}"
            )
        if self.dark_hole_size > self.n_actuators / 2:
            raise ValueError(
                f"dark_hole_size must be <= n_actuators / 2 = {self.n_actuators / 2:g} lambda_0/D "
                f"(the highest spatial frequency the DM controls), got {self.dark_hole_size:g}; "
                "set dark_hole_size with n_actuators"
            )

    def to_dict(self):
        """Return the parameters as a plain ``dict`` (TOML/JSON-ready).

        Returns
        -------
        dict
        """
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, data):
        """Build from a mapping; unknown keys raise ``ValueError`` naming them.

        Parameters
        ----------
        data : mapping
            Field names and values.

        Returns
        -------
        SCCConfig
        """
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(f"unknown SCCConfig key(s) {unknown}; accepted: {sorted(names)}")
        kwargs = dict(data)
        for f in dataclasses.fields(cls):
            # TOML writes 4.0 for an integer field only by mistake; accept exact integers.
            if f.type == "int" and isinstance(kwargs.get(f.name), float):
                value = kwargs[f.name]
                if value.is_integer():
                    kwargs[f.name] = int(value)
        return cls(**kwargs)


def load_config(path):
    """Read an :class:`SCCConfig` from a TOML file.

    The parameters are read from the top level or from an ``[scc]`` table.

    Parameters
    ----------
    path : str or Path
        TOML file.

    Returns
    -------
    SCCConfig
    """
    with open(path, "rb") as fh:
        try:
            data = tomllib.load(fh)
        except tomllib.TOMLDecodeError as exc:
            raise ValueError(f"CONFIG {path}: not valid TOML ({exc})") from None
        except UnicodeDecodeError:
            raise ValueError(f"CONFIG {path}: not a TOML file (not UTF-8 text)") from None
    if "scc" in data:
        if set(data) != {"scc"}:
            raise ValueError(f"CONFIG {path}: put every key in the [scc] table or none")
        data = data["scc"]
    try:
        return SCCConfig.from_dict(data)
    except ValueError as exc:
        raise ValueError(f"CONFIG {path}: {exc}") from None
