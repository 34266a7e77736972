"""The FAST closed-loop study on the SCC simulator: this paper's sections 3.2.1-3.2.2 end to end.

Pipeline (:func:`simulate`): daytime calibration (no photon noise) -> open loop (the DM
flat; by default 2,000 frames, 8 s) recording the SCC coefficients -> a telemetry FITS file
(COS and SIN extensions, header TS, DELAY, GAIN = 0) -> the gain map that
``fastscc-ctrl gains TELEMETRY --model M --objective frame --out MAP.fits`` writes (the same library calls:
:func:`~fastscc_ctrl.telemetry.load_telemetry`, :func:`~fastscc_ctrl.optimize_gains` with the
command's defaults, :meth:`GainMap.write`, :meth:`GainMap.read`) -> closed loops of 2 s
(500 frames) with each constant gain, the optimised map (and the map of the other loop
model), beside the open loop over the same 2 s of atmosphere -> 5-sigma contrasts, photon-noise
limits, contrast curves, images and the measured rejection. Optionally (``synthesis_order``,
``lqg``, ``compare_objectives``, ``noise_law``, ``closed_loop_map``) also the controllers
``fastscc-ctrl synthesize`` writes from the same telemetry (Youla, LQG), the maps and controllers
of the other objective, the map made with the SCC's photon-noise law (and every loop's noise
against the law's prediction), and those made from the closed-loop record of the highest
constant gain.

The frames, the atmosphere, the photon noise and the real-time path of every loop are
those of the SCC closed-loop engine (:mod:`fastscc_ctrl.scc.engine`).
"""

import dataclasses
import json
import math
import os
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._atomic import atomic_path
from .._threads import check_threads, n_threads
from ..scc.atmosphere import AtmosphereConfig
from ..scc.calibration import noise_to_dm
from ..scc.config import SCCConfig
from ..scc.contrast import contrast_annular, contrast_curve, contrast_floor_fitted, photon_noise_limit
from ..scc.engine import ClosedLoopEngine, progress_bar
from ..scc.system import SCCSystem
from ..telemetry import write_telemetry

__all__ = ["SimulationConfig", "simulate", "run_simulation", "write_outputs", "cutoff_scan",
           "split_radius", "pair_psd", "jsonable", "gain_profiles", "atmosphere_summary", "JSON_KEYS",
           "REJECTION_NPERSEG"]

_MODELS = ("hybrid", "discrete")
#: Welch segment length of the measured rejection when ``nperseg`` is 0 (the multitaper maps).
REJECTION_NPERSEG = 256

#: Keys of the ``simulate --json`` object, in order (the first four are the interface).
JSON_KEYS = ("contrast_dh", "photon_noise_limit", "n_frames", "wall_s", "contrast_dh_annular", "contrast_dh_floor_fitted",
             "algorithmic_photon_noise_limit", "contrast_inner", "contrast_outer", "measured_residual", "low_gain_region", "pinhole_floor",
             "rejection", "optical_gain", "loop_gain_planned", "atmosphere", "adaptive", "gain_map", "synthesis", "noise_law", "snr_regime", "contrast_curve", "mean_intensity_dh", "calibration", "profile_s", "seed", "config")

_OBJECTIVES = ("frame", "science")


def _check_number(name, value, low, high, integer=False, low_open=False):
    bad_type = isinstance(value, bool) or not isinstance(value, (int, float))
    if integer and not bad_type and not isinstance(value, int):
        bad_type = not float(value).is_integer()
    lo_ok = not bad_type and math.isfinite(value) and (value > low if low_open else value >= low)
    if bad_type or not lo_ok or not value <= high:
        kind = "an integer" if integer else "a number"
        lb = "(" if low_open else "["
        raise ValueError(f"{name} must be {kind} in {lb}{low}, {high}], got {value!r}")


@dataclass(frozen=True)
class SimulationConfig:
    """Parameters of a closed-loop SCC simulation (:func:`simulate`).

    The SCC parameters (optics, aberrations, star, frame time T = ``scc.frame_time``) are an
    :class:`SCCConfig`; here its default dark hole is the full one (atmospheric speckles,
    this paper's section 3.1). In a dict or TOML file every key sits at the top level, or
    in a ``[scc]`` table (SCC keys) and a ``[loop]`` table (the keys below).

    Parameters
    ----------
    scc : SCCConfig
        Instrument, aberrations, star and frame time.
    delay : float
        Loop delay tau (s) from the end of a frame to the DM update, in [0, 10 T].
        Default 0.001.
    substeps : int
        Equal sub-steps per frame, in [1, 64] (the DM update instant splits one more).
        Default 4.
    open_loop_frames : int
        Open-loop telemetry frames, in [64, 100000], >= 2 ``nperseg``. Default 2000 (8 s).
    closed_loop_frames : int
        Frames of each closed loop (and of the open loop beside them), in [2, 100000].
        Default 500 (2 s).
    gains : tuple of float
        Constant integrator gains, each in (0, 4], at most 8. Default (0.2, 1.1).
    modal_filter : bool
        Each constant-gain loop ``g<gain>`` drives only the pairs where its gain lowers the
        residual, predicted from the open-loop telemetry (the map ``fastscc-ctrl gains
        --constant G`` writes, with the photon-noise law when ``noise_law``, at the planned
        loop gain; ``gain_map_g<gain>.fits``), 0 on the others: the modal filter of a
        constant-gain loop. On a pair the SCC cannot see (per-frame SNR << 1) an integrator
        rejects nothing and injects noise, about g sigma^2 / 2 of it whatever the
        reconstructor's shrinkage, so an unfiltered g = 1.1 on a faint star leaves more than
        the open loop (``reports/closed_loop/magnitudes``). Default False (the paper's
        constant gains, every controlled pair).
    gain_model : str
        Loop model of the optimised map: ``"hybrid"`` (the paper's) or ``"discrete"``.
    gain_objective : str
        What the map minimises (``fastscc-ctrl gains --objective``): ``"frame"`` (default, this
        paper's eq. 2: the integral of the measured PSD times |H_rej|^2) or ``"science"`` (the
        within-frame residual a science exposure integrates, :mod:`fastscc_ctrl.science`).
    compare_models : bool
        Also run the map optimised in the other model. Default True.
    compare_objectives : bool
        Also run the map (and the synthesised controllers, the closed-loop-record ones) made
        for the other objective, as ``<name>_<objective>`` (e.g. ``optimised_science``).
        Default False.
    synthesis_order : int
        With a value in [1, 64], one more loop, ``synthesised``: per pair the controller
        ``fastscc-ctrl synthesize TELEMETRY --method youla --order N --objective OBJ`` writes from the
        open-loop telemetry (Youla + FIR of N taps on the discrete plant,
        :mod:`fastscc_ctrl.synthesis`; ``controllers.fits``), and with ``closed_loop_map``
        ``synthesised_closed_loop`` from the closed-loop record. 0 (default) for none.
    lqg : bool
        One more loop, ``lqg``: per pair the LQG controller ``fastscc-ctrl synthesize
        TELEMETRY --method lqg`` writes from the open-loop telemetry (a maximum-likelihood AR(n)
        + noise model per pair, its Kalman controller under the modulus-margin bound, with
        integral action for the static speckles, :mod:`fastscc_ctrl.lqg`;
        ``controllers_lqg.fits``), and with ``closed_loop_map`` ``lqg_closed_loop`` from the
        closed-loop record. It minimises the frame residual (eq. 2) whatever
        ``gain_objective`` says. Default False.
    min_modulus_margin : float
        Modulus margin the synthesis and the LQG controllers require, in (0, 1). Default 0.5.
    gain_map : str
        A per-mode controller file in the pair layout ``(n_ky, n_kx)``, run as one more loop,
        ``"gain_map"``: a gain map (FITS, JSON or ``.npy``) or the synthesised controllers of
        ``fastscc-ctrl synthesize`` (FITS or JSON); its TS, if any, must be the frame period.
        Empty for none. Relative paths are relative to the TOML file.
    map_gain_floor : float
        With a value in (0, 4], one more loop, ``optimised_floor``: the optimised map with
        every controlled pair's gain raised to at least this (integral action on the static
        and quasi-static speckles that the detrended PSDs do not see); 0 (default) for none.
    adaptive_blocks : int
        With a value in [1, 64], one more loop, ``adaptive``: integrators starting from the
        lowest of ``gains`` on every controlled pair, re-optimised after each of this many equal
        blocks of the closed-loop window by :class:`fastscc_ctrl.adaptive.GainAdapter` (the
        block's measurements and commands -> pseudo open loop -> the damped, margin-checked step
        towards the block's optimum, the block's PSD a whole-block multitaper; in loop-gain units,
        the commands scaled by the planned loop gain G, the gains loaded divided by it), each
        block >= 64 frames. 0 (default) for none.
    noise_law : bool
        One more loop, ``optimised_noise_law``: the map optimised (``gain_model``, frame objective)
        from the open-loop telemetry with the SCC's photon-noise law
        (:func:`fastscc_ctrl.scc.noise.photon_noise_law`: each pair's noise as a function of the
        residual its loop leaves; :func:`fastscc_ctrl.optimize_gains` ``noise=``), written as
        ``gain_map_noise_law.fits`` (the law: ``noise_law.npz``, for ``gains --noise-law``);
        and the results' ``noise_law``: every loop's noise predicted by the law from its record
        against the noise measured in it. Default False.
    noise_law_dimmed : bool
        The law's floor (the pinhole reference's and the coronagraph leak's photon noise) dimmed
        by the measured optical gain G, as the star's coherent light is under the atmosphere
        (:func:`fastscc_ctrl.scc.noise.photon_noise_law` ``dimming=G``); needs ``noise_law`` and
        ``optical_gain`` > 0. Default False (the unaberrated floor, which over-predicts a
        bright star's closed-loop noise by up to ~1 dB: ``reports/closed_loop/magnitudes``).
    closed_loop_map : bool
        One more loop after the others, ``optimised_closed_loop``: the map optimised (in
        ``gain_model``) from the closed-loop record of the highest constant gain (a telemetry
        file with GAIN = g, made pseudo open loop as ``fastscc-ctrl gains`` does), run over the
        same 2 s of atmosphere. Default False.
    nperseg : int
        PSD estimator of the gain maps and the synthesis (:class:`~fastscc_ctrl.spectra.Estimator`):
        0 (default) for the whole-record sine multitaper, the package's estimator, or Welch
        segments of this many frames, in [16, 4096] (256: the paper's). The measured rejection
        (paper eq. 3) is a ratio of Welch PSDs, of min(nperseg or 256, frames / 2) frames.
    optical_gain : float
        Least dither (coefficient units, in [0, 1]) of the optical-gain measurement: over the
        last quarter of the open-loop window (at most 500 frames) one more run beside the open
        loop commands random signs on every mode, of this amplitude or more (up to 1: the
        amplitude whose pooled measurement has a predicted standard error of 1 % on the record
        so far, :func:`~fastscc_ctrl.scc.optical_gain.dither_amplitude`), and the regression of its
        coefficients on them measures the SCC's optical gain under the atmosphere
        (:mod:`fastscc_ctrl.scc.optical_gain`), reported beside the simulator's truth; every
        map and synthesised controller is then made for it (``optimize_gains(...,
        optical_gain=G)``, the pseudo open loop of a closed-loop record with G g) and the
        measured rejection is compared with the model at G g. 0 for none (optical gain 1).
        Default 0.2.
    photon_noise : bool
        Poisson noise in every frame. Default True.
    static_aberrations : bool
        Include the static phase and amplitude screens of ``scc``. Default True.
    screen_size : int
        Frozen-flow screen size in pupil diameters, in [0, 64]; 0 (default) picks the smallest
        power of two that does not repeat during the run, and refuses a run that even 64
        diameters cannot cover (a given size may repeat).
    time_samples : int
        Times at which the contrast of the growing exposure is evaluated, in [2, 1000].
    atmosphere : AtmosphereConfig
        The ``[atmosphere]`` table (:mod:`fastscc_ctrl.scc.atmosphere`): the paper's one
        frozen-flow screen (default), layers with boiling, an extreme-AO residual or a phase
        cube. ``screen_size`` applies to the layers too.
    """

    scc: SCCConfig = dataclasses.field(default_factory=lambda: SCCConfig(dark_hole="full"))
    delay: float = 0.001
    substeps: int = 4
    open_loop_frames: int = 2000
    closed_loop_frames: int = 500
    gains: tuple = (0.2, 1.1)
    modal_filter: bool = False
    gain_model: str = "hybrid"
    gain_objective: str = "frame"
    compare_models: bool = True
    compare_objectives: bool = False
    synthesis_order: int = 0
    lqg: bool = False
    min_modulus_margin: float = 0.5
    gain_map: str = ""
    map_gain_floor: float = 0.0
    adaptive_blocks: int = 0
    noise_law: bool = False
    noise_law_dimmed: bool = False
    closed_loop_map: bool = False
    nperseg: int = 0
    optical_gain: float = 0.2
    photon_noise: bool = True
    static_aberrations: bool = True
    screen_size: int = 0
    time_samples: int = 40
    atmosphere: AtmosphereConfig = dataclasses.field(default_factory=AtmosphereConfig)

    def __post_init__(self):
        if not isinstance(self.scc, SCCConfig):
            raise ValueError(f"scc must be an SCCConfig, got {type(self.scc).__name__}")
        object.__setattr__(self, "atmosphere", AtmosphereConfig.from_dict(self.atmosphere))
        ts = self.scc.frame_time
        _check_number("delay", self.delay, 0.0, 10 * ts)
        _check_number("substeps", self.substeps, 1, 64, integer=True)
        if self.nperseg != 0:
            _check_number("nperseg", self.nperseg, 16, 4096, integer=True)
        _check_number("open_loop_frames", self.open_loop_frames, max(64, 2 * self.nperseg), 100000, integer=True)
        _check_number("closed_loop_frames", self.closed_loop_frames, 2, 100000, integer=True)
        if isinstance(self.gains, (str, bytes)) or not hasattr(self.gains, "__len__") or len(self.gains) > 8:
            raise ValueError(f"gains must be a list of at most 8 numbers in (0, 4], got {self.gains!r}")
        for g in self.gains:
            _check_number("gains", g, 0.0, 4.0, low_open=True)
        object.__setattr__(self, "gains", tuple(float(g) for g in self.gains))
        if len(set(self.gains)) != len(self.gains):
            raise ValueError(f"gains must be distinct, got {list(self.gains)}")
        if self.gain_objective not in _OBJECTIVES:
            raise ValueError(f"gain_objective must be 'frame' or 'science', got {self.gain_objective!r}")
        if self.gain_model not in _MODELS:
            raise ValueError(f"gain_model must be one of {_MODELS}, got {self.gain_model!r}")
        for name in ("compare_models", "compare_objectives", "photon_noise", "static_aberrations",
                     "closed_loop_map", "lqg", "noise_law", "modal_filter", "noise_law_dimmed"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be true or false, got {getattr(self, name)!r}")
        if self.modal_filter and self.closed_loop_map:
            raise ValueError("modal_filter and closed_loop_map cannot both be true: the closed-loop record's "
                             "pseudo open loop needs the one gain every pair ran with")
        if not isinstance(self.gain_map, str):
            raise ValueError(f"gain_map must be a file name (string), got {self.gain_map!r}")
        if self.gain_map and not Path(self.gain_map).is_file():
            raise ValueError(f"gain_map: no such file: {self.gain_map}")
        _check_number("screen_size", self.screen_size, 0, 64, integer=True)
        _check_number("time_samples", self.time_samples, 2, 1000, integer=True)
        _check_number("map_gain_floor", self.map_gain_floor, 0.0, 4.0)
        _check_number("optical_gain", self.optical_gain, 0.0, 1.0)
        object.__setattr__(self, "optical_gain", float(self.optical_gain))
        if self.noise_law_dimmed and not (self.noise_law and self.optical_gain > 0):
            raise ValueError("noise_law_dimmed needs noise_law = true and optical_gain > 0 (the measured optical "
                             "gain dims the law's floor)")
        _check_number("synthesis_order", self.synthesis_order, 0, 64, integer=True)
        _check_number("adaptive_blocks", self.adaptive_blocks, 0, 64, integer=True)
        if self.adaptive_blocks and self.closed_loop_frames // int(self.adaptive_blocks) < 64:
            raise ValueError(f"adaptive_blocks must be in [0, closed_loop_frames / 64] = [0, "
                             f"{self.closed_loop_frames // 64}] (blocks of >= 64 frames), got {self.adaptive_blocks}")
        mm = self.min_modulus_margin
        if isinstance(mm, bool) or not isinstance(mm, (int, float)) or not 0 < mm < 1:
            raise ValueError(f"min_modulus_margin must be a number in (0, 1), got {mm!r}")
        object.__setattr__(self, "min_modulus_margin", float(self.min_modulus_margin))
        object.__setattr__(self, "map_gain_floor", float(self.map_gain_floor))
        for name in ("substeps", "nperseg", "open_loop_frames", "closed_loop_frames", "screen_size", "time_samples",
                     "synthesis_order", "adaptive_blocks"):
            object.__setattr__(self, name, int(getattr(self, name)))

    @property
    def ts(self):
        """Frame period T (s): the SCC frame time."""
        return self.scc.frame_time

    @property
    def estimator(self):
        """The PSD estimator of the gain maps and the synthesis (``nperseg``; 0: multitaper)."""
        from ..spectra import Estimator

        return Estimator(self.nperseg or None)

    @property
    def plant(self):
        """The loop's :class:`~fastscc_ctrl.loop.Plant` (T, tau; the sampled, discrete model)."""
        from ..loop import Plant

        return Plant(self.ts, self.delay)

    @property
    def objectives(self):
        """The objectives of the optimised runs: ``gain_objective`` first (the runs without a
        suffix), then the other with ``compare_objectives``."""
        other = _OBJECTIVES[1 - _OBJECTIVES.index(self.gain_objective)]
        return (self.gain_objective, other) if self.compare_objectives else (self.gain_objective,)

    def suffix(self, objective):
        """Run-name suffix of an objective: none for ``gain_objective``, else ``_<objective>``.

        Parameters
        ----------
        objective : str

        Returns
        -------
        str
        """
        return "" if objective == self.gain_objective else f"_{objective}"

    @property
    def run_names(self):
        """Names of the runs, in order: ``open_loop``, ``g<gain>`` for each gain, ``optimised``
        (and ``optimised_<other model>``, ``optimised_<other objective>``, ``synthesised``,
        ``lqg``, ``optimised_noise_law``, ``gain_map``, ``optimised_floor``, ``adaptive``), then the
        closed-loop-record runs
        (:attr:`closed_loop_run_names`)."""
        names = ["open_loop"] + [f"g{g:g}" for g in self.gains] + ["optimised"]
        if self.compare_models:
            names.append(f"optimised_{self.other_model}")
        for obj in self.objectives[1:]:
            names.append(f"optimised_{obj}")
        if self.synthesis_order:
            names += [f"synthesised{self.suffix(obj)}" for obj in self.objectives]
        if self.lqg:
            names.append("lqg")
        if self.noise_law:
            names.append("optimised_noise_law")
        if self.gain_map:
            names.append("gain_map")
        if self.map_gain_floor > 0:
            names.append("optimised_floor")
        if self.adaptive_blocks:
            names.append("adaptive")
        return tuple(names) + self.closed_loop_run_names

    @property
    def closed_loop_run_names(self):
        """The runs made from the closed-loop record of the highest constant gain (run after the
        others): ``optimised_closed_loop`` (and ``synthesised_closed_loop``, with the other
        objective's suffix for each, and ``lqg_closed_loop``) with ``closed_loop_map``, else none."""
        if not self.closed_loop_map:
            return ()
        kinds = ("optimised", "synthesised") if self.synthesis_order else ("optimised",)
        names = tuple(f"{k}_closed_loop{self.suffix(obj)}" for obj in self.objectives for k in kinds)
        return names + (("lqg_closed_loop",) if self.lqg else ())

    @property
    def data_files(self):
        """The data files :func:`run_simulation` writes into its folder for this configuration.

        Returns
        -------
        tuple of str
            ``results.json``, ``telemetry.fits``, ``images.npz``, a gain map per optimised
            map (``gain_map_<model>[_<objective>].fits``, ``gain_map_closed_loop[...]``), the
            controllers of each synthesis (``controllers[_closed_loop][_<objective>].fits``), the
            LQG controllers (``controllers_lqg[_closed_loop].fits``),
            ``telemetry_closed_loop.fits`` with ``closed_loop_map``, the filtered constant gains
            (``gain_map_g<gain>.fits``) with ``modal_filter``, and ``optical_gain.npy`` (the
            loop-gain factor per pair the maps were made for) with ``optical_gain`` > 0.
        """
        files = ["results.json", "telemetry.fits", "images.npz"]
        models = (self.gain_model, self.other_model) if self.compare_models else (self.gain_model,)
        for obj in self.objectives:
            sfx = self.suffix(obj)
            files += [f"gain_map_{m}{sfx}.fits" for m in (models if not sfx else (self.gain_model,))]
            if self.synthesis_order:
                files.append(f"controllers{sfx}.fits")
            if self.closed_loop_map:
                files.append(f"gain_map_closed_loop{sfx}.fits")
                if self.synthesis_order:
                    files.append(f"controllers_closed_loop{sfx}.fits")
        if self.noise_law:
            files += ["gain_map_noise_law.fits", "noise_law.npz"]
        if self.modal_filter:
            files += [f"gain_map_g{g:g}.fits" for g in self.gains]
        if self.lqg:
            files += ["controllers_lqg.fits"] + (["controllers_lqg_closed_loop.fits"] if self.closed_loop_map else [])
        if self.closed_loop_map:
            files.append("telemetry_closed_loop.fits")
        if self.optical_gain > 0:
            files.append("optical_gain.npy")
        return tuple(files)

    @property
    def other_model(self):
        """The loop model that is not :attr:`gain_model`."""
        return _MODELS[1 - _MODELS.index(self.gain_model)]

    def to_dict(self):
        """All parameters as one flat ``dict`` (SCC keys and loop keys; TOML/JSON-ready).

        Returns
        -------
        dict
        """
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if f.name != "scc"}
        d["gains"] = list(self.gains)
        d["atmosphere"] = self.atmosphere.to_dict()
        return {**d, **self.scc.to_dict()}

    @classmethod
    def from_dict(cls, data):
        """Build from a flat mapping or from ``{"scc": {...}, "loop": {...}}`` tables.

        Parameters
        ----------
        data : mapping
            SCC keys (:class:`SCCConfig`) and loop keys (this class), flat or in tables.

        Returns
        -------
        SimulationConfig

        Raises
        ------
        ValueError
            One line naming an unknown key (with the accepted ones) or a bad value and its range.
        """
        if not isinstance(data, dict):
            raise ValueError(f"configuration must be a table of keys, got {type(data).__name__}")
        flat = {}
        for key, value in data.items():
            if key in ("scc", "loop"):
                if not isinstance(value, dict):
                    raise ValueError(f"[{key}] must be a table, got {value!r}")
                for k, v in value.items():
                    if k in flat:
                        raise ValueError(f"key {k!r} given twice")
                    flat[k] = v
            elif key in flat:
                raise ValueError(f"key {key!r} given twice")
            else:
                flat[key] = value
        loop_names = {f.name for f in dataclasses.fields(cls)} - {"scc"}
        scc_names = {f.name for f in dataclasses.fields(SCCConfig)}
        unknown = sorted(set(flat) - loop_names - scc_names)
        if unknown:
            raise ValueError(f"unknown key {unknown[0]!r}; loop keys: {', '.join(sorted(loop_names))}; "
                             "SCC keys: see SCCConfig")
        scc = SCCConfig.from_dict({"dark_hole": "full", **{k: v for k, v in flat.items() if k in scc_names}})
        return cls(scc=scc, **{k: v for k, v in flat.items() if k in loop_names})

    @classmethod
    def from_toml(cls, path):
        """Read a TOML file (top-level keys, or ``[scc]`` and ``[loop]`` tables).

        Parameters
        ----------
        path : str or Path

        Returns
        -------
        SimulationConfig

        Raises
        ------
        ValueError
            One line naming the file: not found, not TOML, or a bad key or value.
        """
        path = Path(path)
        try:
            with open(path, "rb") as fh:
                data = tomllib.load(fh)
        except FileNotFoundError:
            raise ValueError(f"CONFIG {path}: no such file") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise ValueError(f"CONFIG {path}: not valid TOML ({exc})") from None
        except OSError as exc:
            raise ValueError(f"CONFIG {path}: cannot read it ({exc.strerror})") from None
        table = data.get("loop", data) if isinstance(data.get("loop"), dict) else data
        gm = table.get("gain_map")
        if isinstance(gm, str) and gm and not Path(gm).is_absolute():
            table["gain_map"] = str(path.parent / gm)
        cube = data.get("atmosphere", {}).get("cube") if isinstance(data.get("atmosphere"), dict) else None
        if isinstance(cube, str) and cube and not Path(cube).is_absolute():
            data["atmosphere"]["cube"] = str(path.parent / cube)
        try:
            return cls.from_dict(data)
        except ValueError as exc:
            raise ValueError(f"CONFIG {path}: {exc}") from None


def _controllers(config, modes, maps, extra=None):
    """One controller per run (None for the open loop), shaped as the pair layout."""
    from ..controllers import FilterController, Integrator, LeakyIntegrator

    shape = modes.pair_shape
    out = {"open_loop": None}
    for name, c in (extra or {}).items():
        if not hasattr(c, "coefficients"):
            raise ValueError(f"controllers[{name!r}] must be a controller (FilterController, Integrator, ...), "
                             f"got {type(c).__name__}")
        b, a = c.coefficients()
        try:
            out[name] = FilterController(np.broadcast_to(b, shape + b.shape[-1:]),
                                         np.broadcast_to(a, shape + a.shape[-1:]))
        except ValueError:
            raise ValueError(f"controllers[{name!r}] has shape {c.shape}; expected () or the pair layout "
                             f"{shape}") from None
    for g in config.gains:
        out[f"g{g:g}"] = Integrator(np.full(shape, g))
    for name, gm in maps.items():
        gains = np.asarray(gm.gains, float)
        if gains.shape != shape:
            raise ValueError(f"gain map {name}: shape {gains.shape}, expected the pair layout {shape}")
        out[name] = Integrator(gains) if gm.leaks is None else LeakyIntegrator(gains, np.asarray(gm.leaks, float))
    # A FilterController of the pair shape (b, a broadcast): its state steps all pairs at once.
    return {k: None if c is None else FilterController(*c.coefficients()) for k, c in out.items()}


def _check_extra(config, controllers):
    if controllers is None:
        return {}
    if not isinstance(controllers, dict):
        raise ValueError(f"controllers must be a dict name -> controller, got {type(controllers).__name__}")
    taken = set(config.run_names)
    for name in controllers:
        if not isinstance(name, str) or not name or name in taken:
            raise ValueError(f"controllers: run name {name!r} must be a new non-empty string (taken: {sorted(taken)})")
    return controllers


def _gain_map(telemetry_path, config, model, path, objective=None, noise=None, optical_gain=1.0, constant=None):
    """What ``fastscc-ctrl gains TELEMETRY --model MODEL --objective OBJ --nperseg N --optical-gain G
    [--constant C] --out PATH`` does (``objective`` defaults to ``config.gain_objective``; ``noise``: a
    noise law, :func:`fastscc_ctrl.optimize_gains`)."""
    from .. import GainMap, optimize_gains
    from ..gains import GainSearch
    from ..optimize import DEFAULT_LEAKS
    from ..telemetry import load_telemetry

    tel = load_telemetry(telemetry_path)
    # a record with GAIN > 0 is closed-loop: the command turns it into pseudo open-loop data
    gm = optimize_gains(tel.series, tel.plant(model), "integrator", config.estimator.nperseg, "sum",
                        GainSearch(), DEFAULT_LEAKS, closed_loop_gain=tel.gain or None,
                        objective=objective or config.gain_objective, optical_gain=optical_gain, noise=noise,
                        constant=constant)
    gm.write(path, force=True)
    out = GainMap.read(path)
    if noise is not None:  # the map's own prediction of its closed-loop noise and its law's calibration
        out.diagnostics["noise_closed_loop"] = gm.diagnostics["noise_closed_loop"]
        out.diagnostics["noise_coupling_scale"] = gm.diagnostics["noise_coupling_scale"]
    return out


def _gain_map_file(config, pair_shape, ts):
    """The ``gain_map`` file, any per-mode controller file: (GainMap, None) for a gain map (its
    flags go into the results), (None, FilterController) for synthesised controllers."""
    from ..controller_file import read_controller_file
    from ..gainmap import GainMap

    try:
        cf = read_controller_file(config.gain_map)
    except (ValueError, OSError) as exc:
        raise ValueError(f"gain_map: {exc}") from None
    if cf.mode_shape != tuple(pair_shape):
        raise ValueError(f"gain_map {config.gain_map}: mode layout {cf.mode_shape}, expected the "
                         f"pair layout {tuple(pair_shape)}")
    if cf.plant is not None and not math.isclose(cf.plant.ts, ts, rel_tol=1e-9):
        raise ValueError(f"gain_map {config.gain_map}: TS = {cf.plant.ts:g} s, but the simulated "
                         f"frame period is {ts:g} s")
    if cf.control == "filter":
        return None, cf.controller
    return GainMap.read(config.gain_map), None


def _synthesis(telemetry_path, config, objective, path, pair_shape, method="youla", optical_gain=1.0):
    """What ``fastscc-ctrl synthesize TELEMETRY --method METHOD --order N --min-modulus-margin M
    --objective OBJ --nperseg NPERSEG --out PATH`` does; the controllers as read back from PATH, in the pair
    layout, and a summary of the synthesis. With an optical gain G the recorded loop of a
    closed-loop record ran at G g, and the controllers run are those designed (for the
    measured coefficients, whose loop gain is 1) divided by G."""
    from ..controllers import FilterController, Integrator
    from ..design import design_controllers
    from ..loop import LoopModel
    from ..science import spectra_from_telemetry
    from ..synthesis import SynthesisSpec, read_controllers
    from ..telemetry import load_telemetry

    tel = load_telemetry(telemetry_path)
    recorded = LoopModel(tel.plant(), Integrator(optical_gain * tel.gain)) if tel.gain else tel.plant()
    spectra = spectra_from_telemetry(tel.series, recorded, estimator=config.estimator)
    spec = SynthesisSpec(config.synthesis_order or SynthesisSpec().order, config.min_modulus_margin,
                         objective=objective)
    res = design_controllers(tel.series, recorded, spectra, spec, method)
    res.write(path, force=True, mode_shape=pair_shape)
    ctrl, _ = read_controllers(path)
    b, a = ctrl.coefficients()
    on = ~np.all(b == 0, axis=-1)
    summary = {"objective": objective, "order": spec.order, "min_modulus_margin": spec.min_modulus_margin,
               "n_controlled": int(on.sum()), "n_fallback": int((res.fallback & on).sum()),
               "smallest_modulus_margin": float(np.min(res.modulus_margin[on])),
               "predicted_cost": float(res.predicted_cost[on].sum()),
               "integrator_cost": float(res.integrator_cost[on].sum()),
               "solve_s_per_mode": float(res.timing["solve_s_per_mode"]), "file": Path(path).name,
               "method": method}
    if res.limit is not None:  # LQG: the fitted models' limit and the prediction on them
        summary.update(n_lqg=int(np.sum(res.method[on] == "lqg")), limit=float(res.limit[on].sum()),
                       model_cost=float(res.model_cost[on].sum()),
                       model_cost_se=float(np.sqrt(np.sum(res.model_cost_se[on] ** 2))))
    og = np.asarray(optical_gain, float)
    summary["optical_gain"] = float(np.median(og))
    return (FilterController(b.reshape(pair_shape + b.shape[-1:]) / (og[..., None] if og.ndim else og),
                             a.reshape(pair_shape + a.shape[-1:])), summary)


def _optical_gain(eng, dither, truth_states, seed):
    """The dither run's measurement of the optical gain beside the truth at its states."""
    from ..scc.optical_gain import OpticalGain, daytime_response, dither_response, pooled_gain, response_diagonal

    modes = eng.modes
    day = daytime_response(eng.recon)
    u = modes.join_pairs(np.array(dither.cos_state.history), np.array(dither.sin_state.history))
    d, se = dither_response(dither.coeffs, u, eng.lag_weights)
    t0 = time.perf_counter()
    truth, truth_se = response_diagonal(eng.system, eng.recon, np.array(truth_states),
                                        np.random.default_rng(np.random.SeedSequence([seed, 7])))
    eng.prof["optics"] += time.perf_counter() - t0
    with np.errstate(invalid="ignore", divide="ignore"):  # over the daytime response; NaN off the active modes
        ratio, ratio_se, t_ratio, t_se = (np.where(modes.active, x / day, np.nan) for x in (d, se, truth, truth_se))
    g, g_se = pooled_gain(ratio, ratio_se)
    gt, gt_se = pooled_gain(t_ratio, t_se)
    return OpticalGain(g, g_se, gt, gt_se, ratio, t_ratio, ratio_se, t_se, np.hypot(modes.kx, modes.ky))


def simulate(config, seed=1, workdir=None, progress=False, controllers=None, threads=None):
    """Run the pipeline of the module docstring.

    Parameters
    ----------
    config : SimulationConfig
    seed : int
        Seed (>= 0) of the static aberrations, the atmosphere and the photon noise.
    workdir : str or Path, optional
        Folder for the telemetry FITS file and the gain maps (a temporary one when omitted).
    progress : bool
        Progress bars on stderr.
    controllers : dict, optional
        More closed loops: run name -> any linear controller
        (:class:`~fastscc_ctrl.controllers.FilterController`, ``Integrator``, ...) of shape ()
        or the pair layout ``(n_ky, n_kx)`` (:attr:`FourierModes.pair_shape`), one per
        sine/cosine pair; run beside the others over the same atmosphere.
    threads : int, optional
        Threads (>= 1) for the images, photon noise and reconstructions of a frame's loops and
        for the probe images (:class:`~fastscc_ctrl.scc.engine.ClosedLoopEngine`); every result
        is the same for any number. Default: the CPUs this process may use, fewer where
        ``OMP_NUM_THREADS`` says so (:func:`fastscc_ctrl._threads.n_threads`; a dask worker's is 1).

    Returns
    -------
    summary : dict
        The ``simulate --json`` object (:data:`JSON_KEYS`).
    data : dict
        Images, time series, telemetry and maps, for the report.
    """
    import tempfile

    from threadpoolctl import threadpool_limits

    if not isinstance(config, SimulationConfig):
        raise ValueError(f"config must be a SimulationConfig, got {type(config).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    extra = _check_extra(config, controllers)
    threads = n_threads() if threads is None else check_threads(threads)
    if workdir is None:
        with tempfile.TemporaryDirectory() as tmp:
            return simulate(config, seed, tmp, progress, controllers, threads)
    # Matrices of a frame are small (<= 352 x 138): BLAS threads only spin, and on a busy
    # machine they slow a frame down ~20x (measured in benchmarks/bench_scc.py); the frame's
    # loops and images are shared among threads instead, each on one BLAS thread.
    with threadpool_limits(limits=1, user_api="blas"):
        return _simulate(config, int(seed), Path(workdir), progress, extra, threads)


def _load():
    """1-minute load average of the machine (NaN where the OS has none)."""
    try:
        return os.getloadavg()[0]
    except (AttributeError, OSError):
        return float("nan")


def _say(progress, text):
    """A stage's line on standard error when progress is shown (a log is never silent)."""
    if progress:
        import sys

        sys.stderr.write(f"simulate: {text}\n")
        sys.stderr.flush()


def _simulate(config, seed, workdir, progress, extra, threads):
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    load_start = _load()
    eng = ClosedLoopEngine(config, seed, threads=threads)  # a bad atmosphere is refused here, before any line
    _say(progress, f"atmosphere ({config.atmosphere.model}) made and the SCC calibrated in "
                   f"{eng.prof['calibration']:.1f} s: {eng.recon.kind.upper()} reconstructor, "
                   f"{int(eng.modes.active.sum())} modes")
    prof, system, recon, modes = eng.prof, eng.system, eng.recon, eng.modes
    c = config.scc
    ts = c.frame_time
    # the gain_map file (any per-mode controller file), checked before the loops run
    file_map, file_ctrl = _gain_map_file(config, modes.pair_shape, ts) if config.gain_map else (None, None)
    rt = recon.real_time()
    dh = system.dark_hole()
    peak = system.psf_peak
    u_det = system.optics.u_det
    floor_img = SCCSystem(c, apodizer=system.optics.apodizer).image()
    n_ol, n_cl = config.open_loop_frames, config.closed_loop_frames
    frame = eng.frame

    # Open loop: the telemetry; over its last quarter (at most 500 frames) the dither run of the
    # optical-gain measurement beside it, and the truth at 8 of its states.
    ol = eng.new_run("open_loop", None, rt, n_ol)
    ol_sum = np.zeros_like(floor_img)
    n_dither = min(500, n_ol // 4) if config.optical_gain > 0 else 0
    dither, dither_amp = None, None
    truth_frames = set(np.linspace(n_ol - n_dither, n_ol - 1, 8).round().astype(int).tolist()) if n_dither else set()
    truth_states = []
    with progress_bar(progress, n_ol, "open loop (telemetry)") as bar:
        for k, clean, _, ys in eng.open_loop_blocks([ol], 0, n_ol - n_dither):  # the open loop alone
            for i, (y,) in enumerate(ys):
                ol.coeffs[k + i] = y
                ol_sum += clean[i, 0]
            if bar is not None:
                bar.update(len(ys))
        if n_dither:  # the dither run from here, its amplitude sized on the record so far
            from ..scc.optical_gain import DitherController, daytime_response, dither_amplitude

            dither_amp = dither_amplitude(ol.coeffs[:n_ol - n_dither], daytime_response(recon), eng.lag_weights, n_dither,
                                          least=config.optical_gain)
            dither = eng.new_run("dither", DitherController(modes.pair_shape, dither_amp, seed), rt, n_dither)
        for k in range(n_ol - n_dither, n_ol):
            if k in truth_frames:  # the dither run's pupil over the frame's last segment
                truth_states.append(eng.static + eng.atm.opd(k * ts + eng.mid[-1])
                                    + dither.dm_opd[eng.lag[-1] - 1])
            clean, _, ys = frame([ol, dither], k)
            ol.coeffs[k] = ys[0]
            ol_sum += clean[0]
            dither.coeffs[k - (n_ol - n_dither)] = ys[1]
            if bar is not None:
                bar.update(1)
    ol_mean = ol_sum / n_ol
    optical = _optical_gain(eng, dither, truth_states, seed) if dither is not None else None
    # the loop gain the optimisers plan for, per pair: the measured optical gain times the
    # reconstructor's own gain on each mode (1 for the truncated SVD, the MAP's filter factors)
    lg_cos, lg_sin = modes.split_pairs(recon.loop_gain)
    lg = 0.5 * (lg_cos + lg_sin)
    og = np.where(lg > 0, lg, 1.0) * (1.0 if optical is None else optical.measured)
    if optical is not None:  # what `gains --optical-gain FILE` reads
        with atomic_path(workdir / "optical_gain.npy", force=True) as tmp:
            with open(tmp, "wb") as fh:
                np.save(fh, og)
    if np.ptp(og) == 0:
        og = float(og.flat[0])
    t0 = time.perf_counter()
    _say(progress, "gain maps and controllers from the open-loop telemetry")
    cos, sin = modes.split_pairs(ol.coeffs)
    tel_path = workdir / "telemetry.fits"
    write_telemetry(tel_path, (cos, sin), config.plant, force=True)
    maps = {"optimised": _gain_map(tel_path, config, config.gain_model, workdir / f"gain_map_{config.gain_model}.fits",
                                   optical_gain=og)}
    if config.compare_models:
        other = config.other_model
        maps[f"optimised_{other}"] = _gain_map(tel_path, config, other, workdir / f"gain_map_{other}.fits",
                                               optical_gain=og)
    for obj in config.objectives[1:]:
        maps[f"optimised_{obj}"] = _gain_map(tel_path, config, config.gain_model,
                                             workdir / f"gain_map_{config.gain_model}_{obj}.fits", obj,
                                             optical_gain=og)
    law, dimming = None, 1.0
    if config.noise_law:
        from ..scc.noise import pair_law, photon_noise_law

        dimming = min(1.0, optical.measured) if config.noise_law_dimmed else 1.0
        if not dimming > 0:
            raise ValueError(f"noise_law_dimmed: the measured optical gain is {optical.measured:.3g}, not > 0; "
                             "set noise_law_dimmed = false or a larger optical_gain dither")
        law = pair_law(photon_noise_law(system, recon, dimming=dimming), modes)
        law.write(workdir / "noise_law.npz", force=True)  # what `gains --noise-law` reads
        maps["optimised_noise_law"] = _gain_map(tel_path, config, config.gain_model,
                                                workdir / "gain_map_noise_law.fits", "frame", law, og)
    filtered = {}
    if config.modal_filter:  # the constant gains on the pairs they help (`gains --constant G`)
        for g in config.gains:
            filtered[f"g{g:g}"] = _gain_map(tel_path, config, config.gain_model, workdir / f"gain_map_g{g:g}.fits",
                                            "frame", law, og, constant=g)
        maps.update(filtered)
    synth = {}
    if config.synthesis_order:
        for obj in config.objectives:
            sfx = config.suffix(obj)
            synth[f"synthesised{sfx}"] = _synthesis(tel_path, config, obj, workdir / f"controllers{sfx}.fits",
                                                    modes.pair_shape, optical_gain=og)
    if config.lqg:
        synth["lqg"] = _synthesis(tel_path, config, "frame", workdir / "controllers_lqg.fits", modes.pair_shape, "lqg",
                                  og)
    file_runs = {}
    if file_map is not None:  # a gain map joins the maps; synthesised controllers the other runs
        maps["gain_map"] = file_map
    elif file_ctrl is not None:
        file_runs["gain_map"] = file_ctrl
    if config.map_gain_floor > 0:
        gm = maps["optimised"]
        controlled = modes.split_pairs(modes.active)[0]
        floored = np.where(controlled, np.maximum(np.asarray(gm.gains, float), config.map_gain_floor), 0.0)
        maps["optimised_floor"] = dataclasses.replace(gm, gains=floored, leaks=None)
    adaptive = _Adaptive(config, modes, og) if config.adaptive_blocks else None
    controllers = _controllers(config, modes, maps, {**{n: c for n, (c, _) in synth.items()}, **file_runs,
                                                     **({"adaptive": adaptive.initial} if adaptive else {}), **extra})
    prof["gain_maps"] += time.perf_counter() - t0

    # Closed loops, with the open loop beside them over the same atmosphere.
    first = [n for n in config.run_names if n not in config.closed_loop_run_names]
    runs = [eng.new_run(name, controllers[name], rt, n_cl) for name in first + list(extra)]
    samples = set(np.unique(np.geomspace(1, n_cl, config.time_samples).round().astype(int)).tolist())
    after = None
    if adaptive is not None:
        a_run = next(r for r in runs if r.name == "adaptive")
        a_run.commands = np.zeros_like(a_run.coeffs)
        after = (adaptive.block, lambda done: adaptive.update(a_run, done))
    eng.closed_loops(runs, n_ol, n_cl, samples, progress, f"closed loops ({len(runs)} runs)", after)
    if adaptive is not None:  # the analyses take the adaptive loop at its last gains
        controllers["adaptive"] = _pair_integrators(adaptive.gains)

    if config.closed_loop_map:
        # The highest constant gain's closed-loop record -> telemetry file (GAIN = g) -> the gain
        # map `fastscc-ctrl gains` (and the controllers `fastscc-ctrl synthesize`) make from it
        # (pseudo open loop) -> those loops over the same 2 s.
        t0 = time.perf_counter()
        g = max(config.gains)
        _say(progress, f"maps and controllers from the g = {g:g} closed-loop record")
        src = next(r for r in runs if r.name == f"g{g:g}")
        cl_path = workdir / "telemetry_closed_loop.fits"
        write_telemetry(cl_path, tuple(modes.split_pairs(src.coeffs)), config.plant, gain=g, force=True)
        second_maps, second_synth = {}, {}
        for obj in config.objectives:
            sfx = config.suffix(obj)
            second_maps[f"optimised_closed_loop{sfx}"] = _gain_map(
                cl_path, config, config.gain_model, workdir / f"gain_map_closed_loop{sfx}.fits", obj,
                optical_gain=og)
            if config.synthesis_order:
                second_synth[f"synthesised_closed_loop{sfx}"] = _synthesis(
                    cl_path, config, obj, workdir / f"controllers_closed_loop{sfx}.fits", modes.pair_shape,
                    optical_gain=og)
        if config.lqg:
            second_synth["lqg_closed_loop"] = _synthesis(cl_path, config, "frame",
                                                         workdir / "controllers_lqg_closed_loop.fits",
                                                         modes.pair_shape, "lqg", og)
        ctrl = _controllers(config, modes, second_maps, {n: c for n, (c, _) in second_synth.items()})
        controllers = {**controllers, **ctrl}
        maps.update(second_maps)
        synth.update(second_synth)
        prof["gain_maps"] += time.perf_counter() - t0
        again = [eng.new_run(name, ctrl[name], rt, n_cl) for name in config.closed_loop_run_names]
        eng.closed_loops(again, n_ol, n_cl, samples, progress,
                         f"closed loops from the closed-loop record ({len(again)} runs)")
        runs += again

    t0 = time.perf_counter()
    times = np.array(sorted(samples)) * ts
    images = {r.name: r.sum_noisy / n_cl for r in runs}
    clean_images = {r.name: r.sum_clean / n_cl for r in runs}
    half = c.dark_hole == "half"
    curves = {k: contrast_curve(im, u_det, peak, c.dark_hole_size, half, inner=c.effective_iwa)
              for k, im in images.items()}
    limit_curves = {k: _limit_curve(im, u_det, peak, c, n_cl * system.n_photons) for k, im in clean_images.items()}
    r_grid = np.hypot(u_det[None, :], u_det[:, None])
    split = split_radius(c)
    inner = dh & (r_grid <= split)
    outer = dh & (r_grid > split) & (r_grid <= c.dark_hole_size)
    rejection = _rejection(runs, modes, config, og, filtered)
    measured = _measured_noise((cos, sin), runs, modes, config, controllers, og)
    # each loop's image less the floor's, fitted by least squares: (contrast, the floor's amplitude)
    floor_fits = {k: contrast_floor_fitted(im, floor_img, peak, dh) for k, im in images.items()}
    summary = {
        "contrast_dh": {r.name: r.contrast_t[-1] for r in runs},
        "photon_noise_limit": {r.name: r.limit_t[-1] for r in runs},
        "n_frames": {"open_loop_telemetry": n_ol, "closed_loop": n_cl, "segments_per_frame": eng.mid.size,
                     "segments_per_frame_open_loop": eng.mid_open.size, "images_computed": eng.images_computed},
        "wall_s": None,
        "contrast_dh_annular": {r.name: r.annular_t[-1] for r in runs},
        "contrast_dh_floor_fitted": {k: fit[0] for k, fit in floor_fits.items()},
        "algorithmic_photon_noise_limit": runs[0].limit_t[-1],
        "contrast_inner": {k: _c5(im, inner, peak) for k, im in images.items()},
        "contrast_outer": {k: _c5(im, outer, peak) for k, im in images.items()},
        "measured_residual": _measured_residual(runs, modes, config),
        "low_gain_region": _low_gain_region(maps.get("optimised"), modes, images, u_det, dh, peak),
        "pinhole_floor": {"contrast_dh": system.contrast(floor_img),
                          "contrast_dh_annular": contrast_annular(floor_img, u_det, peak, dh),
                          # the floor's least-squares amplitude in each loop's image (the floor's and
                          # any light of its shape)
                          "amplitude_in_loop": {k: fit[1] for k, fit in floor_fits.items()}},
        "rejection": rejection,
        "loop_gain_planned": {"median": float(np.median(og)), "min": float(np.min(og)), "max": float(np.max(og))},
        "optical_gain": None if optical is None else {
            "measured": optical.measured, "measured_error": optical.measured_error,
            "truth": optical.truth, "truth_error": optical.truth_error,
            "relative_error": optical.measured / optical.truth - 1, "dither": dither_amp,
            "frames": n_dither, "by_radius": optical.by_radius(np.arange(c.effective_iwa, c.dark_hole_size * 1.5, 2.0))},
        "atmosphere": atmosphere_summary(eng.atm, config),
        "adaptive": None if adaptive is None else {
            "blocks": config.adaptive_blocks, "block_frames": adaptive.block, "initial_gain": min(config.gains),
            # the median gain over the controlled pairs at the start and after each update
            "median_gain": adaptive.history, "n_updates": adaptive.state.n_updates,
            "rejected_last_update": 0 if adaptive.state.rejected is None else int(np.sum(adaptive.state.rejected))},
        "gain_map": {name: _map_summary(gm, modes) for name, gm in maps.items() if gm.flags is not None},
        "synthesis": {name: info for name, (_, info) in synth.items()},
        "noise_law": None if law is None else {**_noise_check(law, measured, modes, maps["optimised_noise_law"]),
                                               "floor_dimming": dimming},
        "snr_regime": _snr_regime(measured, modes),
        # the science image's mean over the dark hole: the within-frame residual (plus the
        # pinhole PSF's floor), the quantity the science objective minimises
        "mean_intensity_dh": {k: float(im[dh].mean() / peak) for k, im in images.items()},
        "contrast_curve": {"separation": next(iter(curves.values()))[0],
                           "contrast": {k: c for k, (_, c) in curves.items()}},
        "calibration": {"reconstructor": recon.kind, "svd_cutoff": c.svd_cutoff,
                        "n_singular_values_kept": recon.n_kept, "effective_rank": recon.effective_rank,
                        # one open-loop frame's photon noise on the DM through the reconstructor (nm rms)
                        "noise_to_dm_nm": 1e9 * noise_to_dm(recon, ol_mean, system.n_photons)[0],
                        "n_active_modes": int(modes.active.sum()), "calibration_s": recon.calibration_s,
                        "photons_per_frame": system.n_photons,
                        # the response W R^T passes effective_rank directions: the measured
                        # coefficient of a probe is on average this fraction of it
                        "projection_trace_per_mode": recon.effective_rank / int(modes.active.sum())},
        "profile_s": prof,
        "seed": seed,
        "config": config.to_dict(),
    }
    data = {"system": system, "images": images, "clean_images": clean_images, "curves": curves,
            "limit_curves": limit_curves, "times": times,
            "contrast_t": {r.name: np.array(r.contrast_t) for r in runs},
            "annular_t": {r.name: np.array(r.annular_t) for r in runs},
            "limit_t": {r.name: np.array(r.limit_t) for r in runs},
            "telemetry": (cos, sin), "closed_loop_coeffs": {r.name: modes.split_pairs(r.coeffs) for r in runs},
            "maps": maps, "floor_image": floor_img, "dark_hole": dh,
            "load_average": {"start": load_start, "end": _load(), "cpus": os.cpu_count(),
                             "cpu_s": time.process_time() - cpu_start, "threads": eng.threads}}
    prof["other"] += time.perf_counter() - t0
    summary["wall_s"] = time.perf_counter() - t_start
    return summary, data


def cutoff_scan(config, cutoffs, seed=1, progress=False, include_map=False):
    """2 s contrast of the constant-gain closed loops for several SVD cutoffs (photon noise on).

    One instrument and calibration (the references do not depend on the cutoff); for each
    cutoff the reconstructor ``pinv(C, cutoff) R`` and, for each gain of ``config.gains``,
    a closed loop of ``config.closed_loop_frames`` frames from a flat DM (on every pair: no
    open-loop telemetry here for ``modal_filter``), all in lockstep
    over the same atmosphere and with the same frame timing as :func:`simulate`; with
    ``include_map`` the MAP reconstructor's loops beside them (the last row).

    Parameters
    ----------
    config : SimulationConfig
    cutoffs : sequence of float
        Relative cutoffs on the covariance's singular values, each in [0, 1).
    seed : int
        Random seed, >= 0.
    progress : bool
        Progress bar on stderr.
    include_map : bool
        Also run the MAP reconstructor (the default) beside the truncated SVDs.

    Returns
    -------
    list of dict
        Per cutoff: ``svd_cutoff``, ``n_kept``, ``interaction_cutoff`` (sqrt of the cutoff:
        the same threshold on the singular values of R), and per gain name the 5-sigma
        full-dark-hole contrast ``contrast_dh`` and ``contrast_dh_annular`` after the run; the
        MAP row has ``reconstructor = "map"``, ``effective_rank`` and ``n_kept`` (directions of
        SNR >= 1) instead of the cutoffs.
    """
    from threadpoolctl import threadpool_limits

    from ..scc.calibration import Reconstructor

    cutoffs = [float(x) for x in cutoffs]
    for x in cutoffs:
        _check_number("cutoff", x, 0.0, 1.0)
        if x >= 1:
            raise ValueError(f"cutoff must be in [0, 1), got {x}")
    if include_map:
        config = dataclasses.replace(config, scc=dataclasses.replace(config.scc, reconstructor="map"))
    with threadpool_limits(limits=1, user_api="blas"):
        eng = ClosedLoopEngine(config, int(seed))
        base = eng.recon
        runs, meta = [], []
        recons = [(x, Reconstructor(eng.system.optics, eng.modes, base.references, base.probe_amplitude, x))
                  for x in cutoffs] + ([("map", base)] if include_map else [])
        for x, r in recons:
            rt = r.real_time()
            meta.append({"reconstructor": "map", "effective_rank": r.effective_rank, "n_kept": r.n_kept}
                        if x == "map" else {"svd_cutoff": x, "interaction_cutoff": math.sqrt(x), "n_kept": r.n_kept})
            controllers = _controllers(config, eng.modes, {})
            for g in config.gains:
                runs.append(eng.new_run(f"{x:g}|g{g:g}" if x != "map" else f"map|g{g:g}", controllers[f"g{g:g}"], rt,
                                        config.closed_loop_frames))
        n = config.closed_loop_frames
        eng.closed_loops(runs, 0, n, {n}, progress, f"SVD cutoff scan ({len(runs)} loops)")
    it = iter(runs)
    for m in meta:
        for g in config.gains:
            r = next(it)
            m[f"g{g:g}"] = {"contrast_dh": r.contrast_t[-1], "contrast_dh_annular": r.annular_t[-1]}
    return meta


def _pair_integrators(gains):
    """Integrators of the pair layout as the FilterController the SCC loop steps."""
    from ..controllers import FilterController, Integrator

    return FilterController(*Integrator(gains).coefficients())


def _controlled(modes, act, series, start=0):
    """(cos, sin) of the controlled pairs of a (n_frames, n_modes) record, from frame ``start``."""
    return tuple(x[start:, act].astype(float) for x in modes.split_pairs(series))


class _Adaptive:
    """The ``adaptive`` loop of :func:`simulate`: its adapter, gains and block updates.

    The adapter works in loop-gain units (the loop's gain is G g, G the planned loop-gain factor
    per pair, :func:`simulate`): its commands are scaled by G, its gains divided by G to load.
    """

    def __init__(self, config, modes, og):
        from ..adaptive import AdaptiveConfig, GainAdapter

        self.modes = modes
        self.block = config.closed_loop_frames // config.adaptive_blocks
        self.act = modes.split_pairs(modes.active)[0]
        self.og = np.broadcast_to(np.asarray(og, float), modes.pair_shape)[self.act]
        # the block's PSD: the whole-block multitaper (a block is too short for nperseg-frame segments)
        self.adapter = GainAdapter(config.plant, AdaptiveConfig(self.block, None))
        self.gains = np.where(self.act, min(config.gains), 0.0)
        self.state = self.adapter.initial_state(self.gains[self.act] * self.og)
        self.history = [float(np.median(self.gains[self.act]))]
        self.initial = _pair_integrators(self.gains)

    def update(self, run, done):
        """After ``done`` frames: the last block of ``run`` -> new gains, loaded into its filters."""
        from ..controllers import Integrator

        if done >= run.coeffs.shape[0]:  # the window's end: no frame left to load gains into
            return
        lo = done - self.block
        y = _controlled(self.modes, self.act, run.coeffs[lo:done])
        u = tuple(x * self.og for x in _controlled(self.modes, self.act, run.commands[lo:done]))
        self.state = self.adapter.update(self.state, y, u)
        self.gains = np.zeros(self.act.shape)
        self.gains[self.act] = self.state.gains / self.og
        for st in (run.cos_state, run.sin_state):
            st.retune(*Integrator(self.gains).coefficients())
        self.history.append(float(np.median(self.gains[self.act])))


def _measured_residual(runs, modes, config):
    """Per loop: the variance of the measured coefficients, mean over the controlled pairs.

    What the gain optimisation minimises (this paper's eq. 2: the integral of the measured
    closed-loop PSD, atmosphere and noise): cos + sin variance per pair after the first
    ``min(64, n / 4)`` frames, in units of the probe amplitude squared.
    """
    n = config.closed_loop_frames
    settle = min(64, n // 4)
    active = np.asarray(modes.active, bool)
    return {r.name: float(np.var(r.coeffs[settle:, active].astype(float), axis=0).sum() / (active.sum() / 2))
            for r in runs}


def _measured_noise(telemetry, runs, modes, config, controllers, optical_gain=1.0):
    """Per record, the open-loop telemetry (``open_loop``) and each closed loop after its first
    ``min(64, n / 4)`` frames: on the controlled pairs (flattened pair layout), the noise
    variance measured in it, its PSD's level over the upper half of the band divided there by
    the loop's |H_rej|^2 (the residual's own power sits below it: the atmosphere's lines are at
    k v / D; the loop's controller times ``optical_gain``, scalar or pair layout, the factor of
    its loop gain over the controller's), and its mean square (cos + sin, probe units^2).
    Returns ``{name: (noise, m2)}``."""
    from scipy.signal import welch

    from ..controllers import FilterController
    from ..loop import LoopModel

    on = modes.split_pairs(modes.active)[0].ravel()
    n_cl = config.closed_loop_frames
    settle = min(64, n_cl // 4)
    nper = min(REJECTION_NPERSEG, (n_cl - settle) // 2)
    records = [("open_loop", telemetry, None)]
    records += [(r.name, modes.split_pairs(r.coeffs[settle:]), controllers[r.name]) for r in runs
                if r.name != "open_loop"]
    out = {}
    for name, (cos, sin), ctrl in records:
        flat = [np.asarray(x, float).reshape(x.shape[0], -1)[:, on] for x in (cos, sin)]
        f, p = welch(flat[0], fs=1 / config.ts, nperseg=nper, axis=0)
        p = p + welch(flat[1], fs=1 / config.ts, nperseg=nper, axis=0)[1]
        upper = f > 0.5 * f[-1]
        if ctrl is not None:  # one controller per pair, flattened as the pairs are
            b, a = ctrl.coefficients()
            og = np.broadcast_to(optical_gain, modes.pair_shape).ravel()[on]
            flat_ctrl = FilterController(b.reshape(-1, b.shape[-1])[on] * og[:, None], a.reshape(-1, a.shape[-1])[on])
            p = p.copy()
            p[upper] /= (np.abs(LoopModel(config.plant, flat_ctrl).h_rej(f[upper])) ** 2).T
        out[name] = (p[upper].mean(axis=0) * f[-1], sum(np.mean(x ** 2, axis=0) for x in flat))
    return out


def _noise_check(law, measured, modes, law_map):
    """Each record's noise, predicted by the law as the map's optimisation calibrated it on the
    open-loop telemetry (its coupling scaled by ``noise_coupling_scale``,
    :meth:`AffineNoise.calibrated`) from the record's mean square (:meth:`AffineNoise.recorded`),
    and measured (:func:`_measured_noise`), summed over the controlled pairs (probe units^2);
    the uncalibrated law's prediction (``law_only_db``); the scale; and the map's own
    prediction of its closed-loop noise."""
    from ..sensor_noise import AffineNoise

    scale = float(law_map.diagnostics["noise_coupling_scale"])
    calibrated = AffineNoise(law.floor, law.coupling * scale)
    on = modes.split_pairs(modes.active)[0].ravel()
    out = {}
    for name, (noise, m2) in measured.items():
        full = np.zeros(on.size)
        full[on] = m2
        out[name] = {**_noise_pair(float(calibrated.recorded(full)[1][on].sum()), float(noise.sum())),
                     "law_only_db": _noise_pair(float(law.recorded(full)[1][on].sum()), float(noise.sum()))["db"]}
    out["map_prediction"] = float(np.sum(law_map.diagnostics["noise_closed_loop"]))
    out["coupling_scale"] = scale
    return out


def _snr_regime(measured, modes):
    """Per 1 lambda/D radius bin of the controlled pairs' spots, each record's SNR: the
    atmosphere's (residual's) variance over the noise's, sum_bin (m2 - noise) / sum_bin noise
    (:func:`_measured_noise`)."""
    on = modes.split_pairs(modes.active)[0].ravel()
    ky, kx = np.unique(modes.ky), np.unique(modes.kx)
    radius = np.hypot(kx[None, :], ky[:, None]).ravel()[on]
    edges = np.arange(np.floor(radius.min()), np.ceil(radius.max()) + 1.0)
    k = np.clip(np.digitize(radius, edges) - 1, 0, edges.size - 2)
    filled = np.unique(k)
    out = {"radius": [float(0.5 * (edges[i] + edges[i + 1])) for i in filled]}
    for name, (noise, m2) in measured.items():
        sig = np.bincount(k, weights=m2 - noise, minlength=edges.size - 1)[filled]
        out[name] = (sig / np.bincount(k, weights=noise, minlength=edges.size - 1)[filled]).tolist()
    return out


def _noise_pair(pred, meas):
    return {"predicted": pred, "measured": meas, "db": float(10 * np.log10(pred / meas))}


def _low_gain_region(gm, modes, images, u, dh, peak, threshold=0.05):
    """Contrast of each loop over the speckle spots of the pairs the map gives gain < threshold.

    Pair (kx, ky) makes speckles at +-(kx, ky) lambda/D; its spots are the dark-hole pixels
    within 0.5 lambda/D (in x and y) of them.
    """
    if gm is None:
        return {}
    ky, kx = np.unique(modes.ky), np.unique(modes.kx)
    active = modes.split_pairs(modes.active)[0]
    low = active & (np.asarray(gm.gains) < threshold)
    mask = np.zeros(dh.shape, bool)
    for iy, ix in zip(*np.nonzero(low)):
        for sgn in (1, -1):
            mask |= (np.abs(u[None, :] - sgn * kx[ix]) <= 0.5) & (np.abs(u[:, None] - sgn * ky[iy]) <= 0.5)
    mask &= dh
    return {"threshold": threshold, "n_pairs": int(low.sum()), "n_active_pairs": int(active.sum()),
            "contrast": {k: _c5(im, mask, peak) for k, im in images.items()}}


def _map_summary(gm, modes):
    """Range, counts, the mean gain per kx column and the radial and azimuthal profiles
    (:func:`gain_profiles`) of a gain map's controlled pairs."""
    on = ~gm.masked
    kx = np.unique(modes.kx)
    cols = [(float(k), float(np.mean(gm.gains[:, j][on[:, j]]))) for j, k in enumerate(kx) if on[:, j].any()]
    return {"min": float(np.min(gm.gains[on])), "max": float(np.max(gm.gains[on])), "mean": float(np.mean(gm.gains[on])),
            "n_controlled": int(on.sum()), "n_low_snr": int(gm.low_snr.sum()), "n_switched_off": int(gm.switched_off.sum()),
            "mean_by_kx": [[k for k, _ in cols], [m for _, m in cols]], **gain_profiles(gm.gains, on, modes)}


def gain_profiles(gains, controlled, modes, ring=1.0, sector_deg=30.0):
    """Radial and azimuthal profiles of per-pair values (a gain map's gains).

    A pair (kx, ky) sits at radius |k| (cycles/D = lambda/D) and angle atan2(ky, kx) modulo
    180 degrees (the pair and its mirror -k are one mode).

    Parameters
    ----------
    gains : ndarray, shape (n_ky, n_kx)
        Per-pair values in the pair layout.
    controlled : ndarray of bool, same shape
        The pairs to use.
    modes : FourierModes
        The pair layout's frequencies.
    ring : float
        Radial bin width (lambda/D).
    sector_deg : float
        Azimuthal bin width (degrees).

    Returns
    -------
    dict
        ``radial``: ``{"radius", "median", "p16", "p84", "n"}`` per ring of pairs;
        ``azimuthal``: ``{"angle_deg", "median", "n"}`` per sector, in each third of the
        controlled radii (``"rings"``: their edges).
    """
    ky, kx = np.unique(modes.ky), np.unique(modes.kx)
    kxx, kyy = np.meshgrid(kx, ky)
    r = np.hypot(kxx, kyy)[controlled]
    ang = np.degrees(np.arctan2(kyy, kxx))[controlled] % 180.0
    g = np.asarray(gains, float)[controlled]
    if g.size == 0:
        return {"radial": {}, "azimuthal": {}}
    edges = np.arange(np.floor(r.min()), r.max() + ring, ring)
    radial = {"radius": [], "median": [], "p16": [], "p84": [], "n": []}
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (r >= lo) & (r < hi)
        if sel.any():
            radial["radius"].append(float(0.5 * (lo + hi)))
            radial["median"].append(float(np.median(g[sel])))
            radial["p16"].append(float(np.percentile(g[sel], 16)))
            radial["p84"].append(float(np.percentile(g[sel], 84)))
            radial["n"].append(int(sel.sum()))
    rings = np.linspace(r.min(), r.max() + 1e-9, 4)
    sectors = np.arange(0.0, 180.0 + 1e-9, sector_deg)
    az = {"rings": [float(x) for x in rings], "angle_deg": [float(x) for x in 0.5 * (sectors[:-1] + sectors[1:])],
          "median": [], "n": []}
    for lo, hi in zip(rings[:-1], rings[1:]):
        med, cnt = [], []
        for a0, a1 in zip(sectors[:-1], sectors[1:]):
            sel = (r >= lo) & (r < hi) & (ang >= a0) & (ang < a1)
            med.append(float(np.median(g[sel])) if sel.any() else float("nan"))
            cnt.append(int(sel.sum()))
        az["median"].append(med)
        az["n"].append(cnt)
    return {"radial": radial, "azimuthal": az}


def atmosphere_summary(atm, config):
    """What the run's atmosphere was: model, rms, screen and layers (and the AO's budget).

    Parameters
    ----------
    atm : FrozenFlowScreen, FourierAtmosphere or CubeAtmosphere
        The engine's atmosphere.
    config : SimulationConfig

    Returns
    -------
    dict
        ``model``, ``rms_nm`` (expected over the pupil, piston removed; the configured rms for
        the frozen screen, the cube's mean over its frames), ``screen_diameters``,
        ``wrap_time_s``, ``layers``; for ``"xao"`` ``budget_nm`` (fitting, servo, aliasing,
        noise) and ``ao``.
    """
    a = config.atmosphere
    c = config.scc
    out = {"model": a.model, "wrap_time_s": None if math.isinf(atm.wrap_time) else float(atm.wrap_time)}
    if a.model == "frozen":
        out.update(rms_nm=1e9 * c.atmosphere_rms, screen_diameters=atm.n_screen // atm.n_pupil,
                   layers=[{"weight": 1.0, "speed": c.wind_speed, "direction_deg": c.wind_direction_deg,
                            "coherence_time": "inf"}])
    elif a.model == "cube":
        times = np.linspace(0, atm.wrap_time, 16)
        pupil = atm._pupil
        out.update(rms_nm=1e9 * float(np.sqrt(np.mean([np.mean(atm.opd(t)[pupil] ** 2) for t in times]))),
                   cube=str(a.cube), pixel_scale_m=atm.pixel_scale, time_step_s=atm.time_step,
                   frames=int(atm.data.shape[0]), remove_tiptilt=a.remove_tiptilt)
    else:
        budget = {k: 1e9 * v for k, v in atm.budget().items()}
        out.update(rms_nm=budget["total"], screen_diameters=atm.size, layers=a.to_dict()["layers"] or [
            {"weight": 1.0, "speed": c.wind_speed, "direction_deg": c.wind_direction_deg, "coherence_time": "inf"}],
            r0=a.r0, outer_scale="inf" if math.isinf(a.outer_scale) else a.outer_scale)
        if a.model == "xao":
            out.update(budget_nm=budget, ao=a.to_dict()["ao"])
    return out


def _c5(image, mask, peak):
    return float(5 * np.std(image[mask]) / peak) if mask.sum() >= 2 else float("nan")


def split_radius(config):
    """Radius (lambda/D) between the inner and outer halves of the dark hole:
    ``(effective_iwa + dark_hole_size) / 2`` (10.5 for the paper's 5 and 16).

    Parameters
    ----------
    config : SCCConfig

    Returns
    -------
    float
    """
    return 0.5 * (config.effective_iwa + config.dark_hole_size)


def _limit_curve(mean_image, u, peak, c, n_photons):
    """Photon-noise limit in the contrast curve's annuli."""
    edges = np.arange(c.effective_iwa, 22.0 + 1e-9, 1.0)
    from ..scc.contrast import dark_hole_mask

    dh = dark_hole_mask(u, c.dark_hole_size, c.dark_hole == "half")
    r = np.hypot(u[None, :], u[:, None])
    out = np.full(edges.size - 1, np.nan)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        sel = dh & (r > lo) & (r <= hi)
        if sel.sum() >= 2:
            out[i] = photon_noise_limit(mean_image, peak, sel, n_photons)
    return (edges[:-1] + edges[1:]) / 2, out


def _rejection(runs, modes, config, optical_gain=1.0, filtered=None):
    """Measured |H_rej|^2 of each constant-gain loop against the discrete loop model at G g.

    G: ``optical_gain`` (scalar or pair layout), the factor of the loop's gain over g (the
    optical gain times the reconstructor's own gain), averaged over the pairs used.

    ``sum_m PSD_CL,m(f) / sum_m PSD_OL,m(f)`` over the same frames (the open loop beside the
    closed loops), summed over the pairs with the most open-loop power (the top quarter of
    the active ones), after the first ``settle`` frames (a quarter of the run, at most 64:
    the integrators converge on the static aberration there). PSDs as the gain optimiser's
    (Welch, :func:`~fastscc_ctrl.psd.welch_psd`, of the cosine plus that of the sine).
    """
    from .. import Integrator, LoopModel

    ts = config.ts
    by_name = {r.name: r for r in runs}
    n = config.closed_loop_frames
    settle = min(64, n // 4)
    nperseg = min(config.nperseg or REJECTION_NPERSEG, (n - settle) // 2)
    nperseg -= nperseg % 2
    if nperseg < 16:
        return {}
    ol = modes.split_pairs(by_name["open_loop"].coeffs[settle:])
    active = modes.split_pairs(modes.active)[0].ravel()
    power = (np.var(ol[0], axis=0) + np.var(ol[1], axis=0)).ravel()
    order = np.argsort(np.where(active, power, -np.inf))[::-1]
    bright = order[: max(1, int(active.sum()) // 4)]
    og_pairs = np.broadcast_to(optical_gain, modes.pair_shape).ravel()
    f, p_ol_pairs = pair_psd(ol, ts, nperseg)
    p_ol_pairs = p_ol_pairs.reshape(f.size, -1).astype(float)
    out = {}
    for g in config.gains:
        name = f"g{g:g}"
        # a filtered constant gain (``modal_filter``): the bright pairs it drives
        use = bright if name not in (filtered or {}) else bright[np.asarray(filtered[name].gains).ravel()[bright] > 0]
        if use.size == 0:
            continue
        # the loop gain's factor over g on those pairs (optical gain x the reconstructor's own)
        og = float(np.mean(og_pairs[use]))
        p_ol = p_ol_pairs[:, use].sum(axis=1)
        _, p_cl = pair_psd(modes.split_pairs(by_name[name].coeffs[settle:]), ts, nperseg)
        p_cl = p_cl.reshape(f.size, -1)[:, use].astype(float).sum(axis=1)
        model = 20 * np.log10(np.abs(LoopModel(config.plant, Integrator(og * g)).h_rej(f)))
        nominal = 20 * np.log10(np.abs(LoopModel(config.plant, Integrator(g)).h_rej(f)))
        out[name] = {"f_hz": f.tolist(), "measured_db": (10 * np.log10(p_cl / p_ol)).tolist(),
                     "model_db": model.tolist(), "model_db_nominal": nominal.tolist(),
                     "optical_gain": og, "n_pairs": int(use.size), "nperseg": nperseg,
                     "settle_frames": settle}
    return out


def run_simulation(config, seed=1, out=None, progress=False, controllers=None, threads=None):
    """Run :func:`simulate`; with ``out``, write its files there.

    Parameters
    ----------
    config : SimulationConfig
    seed : int
        Random seed, >= 0.
    out : str or Path, optional
        Output folder: ``results.json`` (the returned object), ``telemetry.fits``, the gain
        maps, the synthesised controllers and ``images.npz`` (the 2 s images)
        (:attr:`SimulationConfig.data_files`). Existing files are replaced.
    progress : bool
        Progress bars on stderr.
    controllers : dict, optional
        More closed loops, as in :func:`simulate`.
    threads : int, optional
        As in :func:`simulate`.

    Returns
    -------
    dict
        Exactly the JSON object ``fastscc-ctrl simulate --json`` prints.
    """
    summary, data = simulate(config, seed, out, progress, controllers, threads)
    if out is not None:
        write_outputs(out, summary, data)
    return json.loads(json.dumps(jsonable({k: summary[k] for k in JSON_KEYS})))


def write_outputs(out, summary, data):
    """Write ``results.json`` and ``images.npz`` (the telemetry and maps are already there).

    Parameters
    ----------
    out : str or Path
        Folder (the :func:`simulate` ``workdir``).
    summary, data : dict
        From :func:`simulate`.
    """
    out = Path(out)
    with atomic_path(out / "results.json", force=True) as tmp:
        tmp.write_text(json.dumps(jsonable({k: summary[k] for k in JSON_KEYS}), indent=2) + "\n")
    with atomic_path(out / "images.npz", force=True) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **{k: v.astype(np.float32) for k, v in data["images"].items()},
                                u_det=data["system"].optics.u_det)


def jsonable(value):
    """``value`` with numpy arrays and scalars as lists and numbers, NaN/inf as None (JSON-ready).

    Parameters
    ----------
    value : object

    Returns
    -------
    object
    """
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return jsonable(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def pair_psd(pairs, ts, nperseg):
    """Welch PSD of the cosine plus that of the sine of each pair (the paper's section 3.2.1).

    Parameters
    ----------
    pairs : (ndarray, ndarray)
        Cosine and sine series, (n_frames, ...) each.
    ts : float
        Frame period (s).
    nperseg : int
        Welch segment length.

    Returns
    -------
    f : ndarray (K,)
    psd : ndarray (K, ...)
    """
    from ..psd import welch_psd

    f, p = welch_psd(np.asarray(pairs[0]), ts, nperseg, name="cos")
    return f, p + welch_psd(np.asarray(pairs[1]), ts, nperseg, name="sin")[1]