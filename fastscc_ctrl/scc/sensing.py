"""SCC sensing: the image's MTF, its side lobe, fringe visibility and I_-.

An SCC image is ``I = |A_S|^2 + |A_R|^2 + A_S A_R^* + c.c.`` (A_S: field through the
Lyot pupil, A_R: field through the reference pinhole). Its Fourier transform (the "MTF")
has a central peak (pupil autocorrelation, radius D_L) and two side lobes at
+-pinhole_separation of radius (D_L + d_p) / 2; the lobe at +separation is the Fourier
transform of ``I_- = A_S A_R^*`` (Baudoz et al. 2006; Galicher et al. 2010, A&A 509,
A31, eq. 3-6; Mazoyer et al. 2013, A&A 557, A9, section 2). Fringe visibility is
``sum |MTF| m1 / sum |MTF| m2`` with m1 the side-lobe mask and m2 the central-peak mask
(this paper, section 2.2).

Before the transform the image is multiplied by a separable window, 1 over the square dark
hole and a cosine taper from its edge (``dark_hole_size``) to the detector edge
(``detector_radius``): the image is truncated at the detector edge, and without the taper
the truncation's sinc spreads the bright central peak into the side lobe (fringe
visibility ~7e-3 with the pinhole blocked). The taper's leak falls as 1/L^2 with its length
L = detector_radius - dark_hole_size (its second derivative jumps by (pi/L)^2/2 at each end,
so its transform's tail is ~ 1/(L^2 f^3)): 1.7e-5 with the default 6 lambda/D taper
(``tests/scc/test_optics.py``). Inside the dark hole
the window is 1, so I_- there is unchanged up to the lobe's convolution with the taper's
narrow transform.

Here I_- is returned with the fringe carrier ``exp(2 pi i separation u)`` removed, so it
is as smooth as the speckle field and can be sampled at about 1 px per lambda/D.
"""

import numpy as np

__all__ = [
    "mtf",
    "mtf_frequencies",
    "sidelobe_mask",
    "central_mask",
    "fringe_visibility",
    "i_minus",
    "dark_hole_points",
    "detector_window",
    "SideLobeSensor",
]


def mtf(image):
    """Discrete Fourier transform of an image about its on-axis pixel (centred output).

    Parameters
    ----------
    image : ndarray, shape (..., n, n)
        Detector image with the optical axis at pixel ``n // 2`` (as :class:`OpticalTrain`).

    Returns
    -------
    ndarray, complex, shape (..., n, n)
        ``MTF(f) = sum_u I(u) exp(-2 pi i f.u)`` with frequency index ``n // 2`` at f = 0.
    """
    axes = (-2, -1)
    return np.fft.fftshift(np.fft.fft2(np.fft.ifftshift(image, axes=axes)), axes=axes)


def mtf_frequencies(n, sampling):
    """MTF frequencies (units of D, i.e. cycles per lambda/D) for an n-pixel image.

    Parameters
    ----------
    n : int
        Image size.
    sampling : float
        Detector pixels per lambda/D.

    Returns
    -------
    ndarray, shape (n,)
        ``(j - n // 2) * sampling / n``.
    """
    return (np.arange(n) - n // 2) * sampling / n


def sidelobe_mask(f, separation, lyot_diameter, pinhole_diameter):
    """Side-lobe mask m1: disk of radius (D_L + d_p)/2 centred on (+separation, 0).

    Parameters
    ----------
    f : ndarray, shape (n,)
        Frequencies (D), from :func:`mtf_frequencies`.
    separation, lyot_diameter, pinhole_diameter : float
        Lyot-stop geometry (units of D).

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    r = (lyot_diameter + pinhole_diameter) / 2
    return (f[None, :] - separation) ** 2 + f[:, None] ** 2 <= r**2


def central_mask(f, lyot_diameter):
    """Central-peak mask m2: disk of radius D_L (support of the pupil autocorrelation).

    Parameters
    ----------
    f : ndarray, shape (n,)
        Frequencies (D).
    lyot_diameter : float
        Lyot pupil diameter (D).

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    return f[None, :] ** 2 + f[:, None] ** 2 <= lyot_diameter**2


def detector_window(optics):
    """1-D detector window: 1 for ``|u| <= dark_hole_size``, cosine taper to 0 at the edge.

    Parameters
    ----------
    optics : OpticalTrain

    Returns
    -------
    ndarray, shape (n_det,)
        The 2-D window is ``w[:, None] * w[None, :]`` (Tukey window, Harris 1978,
        Proc. IEEE 66, 51, section 5.4).
    """
    c = optics.config
    a = np.abs(optics.u_det)
    taper = (a - c.dark_hole_size) / max(c.detector_radius - c.dark_hole_size, 1e-12)
    return np.where(a <= c.dark_hole_size, 1.0, 0.5 * (1 + np.cos(np.pi * np.clip(taper, 0, 1))))


def _windowed(image, optics):
    w = detector_window(optics)
    return image * w[:, None] * w[None, :]


def _masks(optics):
    c = optics.config
    if c.detector_sampling < 4:
        raise ValueError(f"detector_sampling must be >= 4 for SCC sensing, got {c.detector_sampling}")
    f = mtf_frequencies(optics.n_det, c.detector_sampling)
    m1 = sidelobe_mask(f, optics.pinhole_separation, c.lyot_diameter, c.pinhole_diameter)
    return f, m1, central_mask(f, c.lyot_diameter)


def fringe_visibility(image, optics):
    """Fringe visibility ``sum |MTF| m1 / sum |MTF| m2`` (this paper, section 2.2).

    Parameters
    ----------
    image : ndarray, shape (n_det, n_det)
        SCC image.
    optics : OpticalTrain
        Gives the Lyot-stop geometry and detector sampling.

    Returns
    -------
    float
    """
    _, m1, m2 = _masks(optics)
    a = np.abs(mtf(_windowed(image, optics)))
    return float(a[m1].sum() / a[m2].sum())


def i_minus(image, optics):
    """I_- on the detector grid: inverse FFT of the masked side lobe, carrier removed.

    Parameters
    ----------
    image : ndarray, shape (..., n_det, n_det)
        SCC image (or a difference of images).
    optics : OpticalTrain

    Returns
    -------
    ndarray, complex, shape (..., n_det, n_det)
        ``A_S A_R^* exp(-2 pi i separation u)``.
    """
    _, m1, _ = _masks(optics)
    axes = (-2, -1)
    lobe = mtf(_windowed(image, optics)) * m1
    field = np.fft.fftshift(np.fft.ifft2(np.fft.ifftshift(lobe, axes=axes)), axes=axes)
    return field * np.exp(-2j * np.pi * optics.pinhole_separation * optics.u_det)[None, :]


def dark_hole_points(config):
    """Sample points of the I_- vector: the dark hole at ``sensing_sampling`` per lambda/D.

    Points sit at ``(k + 1/2) / sensing_sampling`` (for 1 per lambda/D, exactly the probe
    spots of section 3.1), inside the square of half-width ``dark_hole_size``, with
    x > 0 for the half dark hole, and outside ``effective_iwa``.

    Parameters
    ----------
    config : SCCConfig

    Returns
    -------
    u, v : ndarray
        Grid coordinates (lambda/D) along x and y.
    inside : ndarray of bool, shape (len(v), len(u))
        Points used (radius > effective_iwa).
    """
    s = config.sensing_sampling
    n_half = int(round(config.dark_hole_size * s))
    v = (np.arange(-n_half, n_half) + 0.5) / s
    u = v[v > 0] if config.dark_hole == "half" else v
    inside = np.hypot(u[None, :], v[:, None]) > config.effective_iwa
    return u, v, inside


class SideLobeSensor:
    """Fast I_- at the dark-hole points: only the side lobe of the image's DFT is computed.

    ``lobe = A_y @ image @ A_x.T`` (partial DFT over the side lobe's bounding box, with the
    detector window folded into ``A_x`` and ``A_y``), then
    ``I_- = B_y @ (m1 lobe) @ B_x.T`` at the points of :func:`dark_hole_points`; both steps
    are exact evaluations of the FFT route of :func:`i_minus`. The lobe's rows are the
    frequencies ``-f_y .. f_y`` about 0 and the image is real, so ``A_y @ image`` is computed
    for f_y >= 0 only, as one real matrix product with ``[Re A_y; Im A_y]``, and its rows at
    -f_y are the complex conjugates of those at +f_y: half the work of the first, largest
    product (n_det^2 x rows); the second is one more real product that gives both halves
    (:meth:`lobe`).

    Parameters
    ----------
    optics : OpticalTrain
    dtype : numpy dtype
        Real type of the image (``float32`` for the real-time path).

    Attributes
    ----------
    u, v, inside : ndarray
        From :func:`dark_hole_points`.
    """

    def __init__(self, optics, dtype=np.float32):
        c = optics.config
        f, m1, _ = _masks(optics)
        rows = np.flatnonzero(m1.any(axis=1))
        cols = np.flatnonzero(m1.any(axis=0))
        self.u, self.v, self.inside = dark_hole_points(c)
        ud = optics.u_det
        w = detector_window(optics)
        n = optics.n_det
        cdt = np.result_type(dtype, np.complex64)
        # rows of the lobe: frequency indices n/2 - r + 1 .. n/2 + r - 1 (symmetric about f = 0)
        r = rows.size // 2 + 1
        if rows.size % 2 == 0 or not np.array_equal(rows, n // 2 + np.arange(1 - r, r)):
            raise ValueError("the side lobe's rows must be symmetric about f_y = 0")
        self._r = r
        ay_pos = np.exp(-2j * np.pi * np.outer(f[n // 2: n // 2 + r], ud)) * w  # (r, n), f_y >= 0
        self._ay_ri = np.ascontiguousarray(np.vstack([ay_pos.real, ay_pos.imag]), dtype=dtype)  # (2r, n)
        self._cdtype = cdt
        self._axt = np.ascontiguousarray((np.exp(-2j * np.pi * np.outer(f[cols], ud)) * w).T, dtype=cdt)
        self._ax_ri = np.ascontiguousarray(np.hstack([self._axt.real, self._axt.imag]), dtype=dtype)  # (n, 2c)
        self._m1 = m1[np.ix_(rows, cols)].astype(dtype)
        sep = optics.pinhole_separation
        self._by = (np.exp(2j * np.pi * np.outer(self.v, f[rows])) / n).astype(cdt)
        self._bxt = (np.exp(2j * np.pi * np.outer(self.u, f[cols] - sep)) / n).T.astype(cdt)
        self.dtype = np.dtype(dtype)
        ay = (np.exp(-2j * np.pi * np.outer(f[rows], ud)) * w).astype(cdt)  # (2r - 1, n): all lobe rows
        self._ay_t_ri = np.ascontiguousarray(np.hstack([ay.T.real, -ay.T.imag]), dtype=dtype)  # the adjoint's
        # Positions of (Re, Im) of each inside point in the complex grid read as real pairs.
        inside = np.flatnonzero(self.inside.ravel())
        self._gather = np.empty(2 * inside.size, dtype=np.intp)
        self._gather[0::2] = 2 * inside
        self._gather[1::2] = 2 * inside + 1

    def lobe(self, image):
        """Masked side lobe ``m1 MTF`` on its bounding box.

        The image is real, so its DFT's rows at -f_y are the conjugates of those at +f_y:
        ``P = A_y+ X`` is formed for f_y >= 0 only (real and imaginary parts, one real product),
        and one more real product ``[P_re; P_im] [A_re, A_im]`` (A = A_x^T on the lobe's columns)
        gives the four real parts of both halves: ``P A`` for the rows at +f_y and
        ``conj(P) A = (P_re A_re + P_im A_im) + i (P_re A_im - P_im A_re)`` for those at -f_y,
        half the work of the complex product over all 2 r - 1 rows.

        Parameters
        ----------
        image : ndarray, shape (..., n_det, n_det)

        Returns
        -------
        ndarray, complex
        """
        r = self._r
        p = self._ay_ri @ np.asarray(image, dtype=self.dtype)  # (..., 2r, n): Re, Im of A_y+ @ image
        q = p @ self._ax_ri  # (..., 2r, 2c): [P_re A_re, P_re A_im; P_im A_re, P_im A_im]
        c = q.shape[-1] // 2
        rr, ri, ir, ii = q[..., :r, :c], q[..., :r, c:], q[..., r:, :c], q[..., r:, c:]
        t = np.empty(q.shape[:-2] + (2 * r - 1, c), dtype=self._cdtype)
        np.subtract(rr, ii, out=t.real[..., r - 1:, :])  # rows at f_y >= 0: P A
        np.add(ri, ir, out=t.imag[..., r - 1:, :])
        np.add(rr[..., r - 1:0:-1, :], ii[..., r - 1:0:-1, :], out=t.real[..., :r - 1, :])  # f_y < 0: conj(P) A
        np.subtract(ri[..., r - 1:0:-1, :], ir[..., r - 1:0:-1, :], out=t.imag[..., :r - 1, :])
        t *= self._m1
        return t

    def __call__(self, image):
        """I_- at the dark-hole grid (all grid points; use :attr:`inside` to select).

        Parameters
        ----------
        image : ndarray, shape (..., n_det, n_det)

        Returns
        -------
        ndarray, complex, shape (..., len(v), len(u))
        """
        return self._by @ self.lobe(image) @ self._bxt

    @property
    def n_points(self):
        """Number of dark-hole points in the I_- vector."""
        return int(self.inside.sum())

    def vector(self, image):
        """Real vector ``[Re I_-, Im I_-]`` at the points inside the dark hole.

        Parameters
        ----------
        image : ndarray, shape (..., n_det, n_det)

        Returns
        -------
        ndarray, shape (..., 2 * n_points)
        """
        z = self(image)[..., self.inside]
        return np.concatenate([z.real, z.imag], axis=-1)

    def adjoint(self, weights):
        """The images g with ``sum(g * X) == weights @ vector(X)`` for every real image X.

        :meth:`vector` is real-linear, ``z = B_y (m1 o (A_y X A_x^T)) B_x^T`` at the inside points
        and ``vector = [Re z, Im z]``, so with C the grid of ``w_re - i w_im`` at the inside
        points (0 elsewhere), ``weights @ vector(X) = Re sum(C o z)``, and moving the products to
        C gives ``g = Re(A_y^T ((B_y^T C B_x) o m1) A_x)``. Row k of a reconstructor matrix
        gives the pixels' weights in coefficient k (the photon-noise propagation of
        :mod:`fastscc_ctrl.scc.noise`). Only the real part is formed: with H = D A_x,
        ``Re(A_y^T H) = [Re A_y^T, -Im A_y^T] [Re H; Im H]``, one real product of half the work
        of the complex one.

        Parameters
        ----------
        weights : ndarray, shape (..., 2 * n_points)
            In :meth:`vector` order.

        Returns
        -------
        ndarray, shape (..., n_det, n_det)
        """
        w = np.asarray(weights, dtype=float)
        k = self.n_points
        c = np.zeros(w.shape[:-1] + self.inside.shape, dtype=self._cdtype)
        c[..., self.inside] = w[..., :k] - 1j * w[..., k:]
        d = (self._by.T @ c @ self._bxt.T) * self._m1
        h = d @ self._axt.T  # (..., 2r - 1, n)
        return self._ay_t_ri @ np.concatenate([h.real, h.imag], axis=-2).astype(self.dtype, copy=False)

    def interleaved_vector(self, image):
        """The I_- vector as ``[Re_0, Im_0, Re_1, Im_1, ...]`` (the order an RTC reads).

        The same numbers as :meth:`vector`, permuted: they are gathered straight from the
        complex I_- grid read as real pairs, with no concatenation. Use
        :meth:`interleave_columns` on a matrix built for :meth:`vector`.

        Parameters
        ----------
        image : ndarray, shape (..., n_det, n_det)

        Returns
        -------
        ndarray of :attr:`dtype`, shape (..., 2 * n_points)
        """
        z = np.ascontiguousarray(self(image))
        flat = z.view(self.dtype).reshape(z.shape[:-2] + (-1,))
        return flat[..., self._gather]

    def interleave_columns(self, matrix):
        """Permute the last axis of a matrix from :meth:`vector` order to :meth:`interleaved_vector` order.

        Parameters
        ----------
        matrix : ndarray, shape (..., 2 * n_points)

        Returns
        -------
        ndarray, same shape: ``out @ interleaved_vector(im) == matrix @ vector(im)``.
        """
        matrix = np.asarray(matrix)
        n = self.n_points
        if matrix.shape[-1] != 2 * n:
            raise ValueError(f"matrix must have {2 * n} columns (2 x n_points), got {matrix.shape[-1]}")
        out = np.empty_like(matrix)
        out[..., 0::2] = matrix[..., :n]
        out[..., 1::2] = matrix[..., n:]
        return out
