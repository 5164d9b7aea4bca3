"""Long-range order of a periodic cell: the largest Bragg peak of the normalised structure factor.

    S(q) / N = |sum_j exp(i q . r_j)|^2 / N^2,   q = 2 pi (h b1 + k b2 + l b3), (h, k, l) integers != 0,

over the reciprocal vectors of the periodic cell with |q| d <= Q_MAX_D (d = (V/N)^(1/3), the mean spacing;
this holds the first Bragg peaks of every structure here: SC (100) at q d = 6.3, FCC (111) 7.7, BCC (110)
7.7, the cI16 {211} and cI8 {211} superlattice peaks 6.7).  A crystal filling the cell gives ~1 (times the
Debye-Waller factor exp(-q^2 <u^2>): 0.7-0.8 at 6 % noise); a glass gives ~ln(M)/N over M vectors.

Computed with an FFT of the density on a grid of the fractional coordinates (cloud-in-cell assignment,
corrected by its window; 2 h_max + 2 grid points along every cell vector, so |h| <= h_max stays below the Nyquist
index), so the cost is O(N + G log G).
"""

from __future__ import annotations

import numba
import numpy as np

from ._box import box_matrix, check_positions

Q_MAX_D = 8.0
#: a cell has long-range order when its largest peak S/N exceeds max(LRO_MIN, LRO_N / N): random dense packings
#: of N = 200-800 beads (16 of them) gave N * peak <= 34, crystals with 6 % noise a peak >= 0.5
LRO_MIN = 0.05
LRO_N = 60.0


def _hmax(m: np.ndarray, n: int) -> np.ndarray:
    """Largest |h_a| with |q| d <= Q_MAX_D (q . m_a = 2 pi h_a, so |h_a| <= |q| |m_a| / 2 pi)."""
    d = (abs(np.linalg.det(m)) / n) ** (1 / 3)
    return np.floor(Q_MAX_D / d * np.linalg.norm(m, axis=1) / (2 * np.pi)).astype(int)


@numba.njit(cache=True, nogil=True)
def _cloud_in_cell(frac, g, rho):
    """rho (prod(g),) += the cloud-in-cell weights of every bead (fractional coordinates frac (K, 3)) on the
    g[0] x g[1] x g[2] grid, corner by corner, bead by bead (the order of numpy.bincount over the 8 corners)."""
    n = frac.shape[0]
    i0 = np.empty((n, 3), dtype=np.int64)
    w1 = np.empty((n, 3))
    for i in range(n):
        for a in range(3):
            x = frac[i, a] * g[a]
            c = np.floor(x)
            i0[i, a] = int(c)
            w1[i, a] = x - i0[i, a]
    for dx in range(2):
        for dy in range(2):
            for dz in range(2):
                for i in range(n):
                    ix = (i0[i, 0] + dx) % g[0]
                    iy = (i0[i, 1] + dy) % g[1]
                    iz = (i0[i, 2] + dz) % g[2]
                    wx = w1[i, 0] if dx else 1 - w1[i, 0]
                    wy = w1[i, 1] if dy else 1 - w1[i, 1]
                    wz = w1[i, 2] if dz else 1 - w1[i, 2]
                    rho[(ix * g[1] + iy) * g[2] + iz] += wx * wy * wz


def structure_factor_peak(box, positions) -> float:
    """Largest S(q)/N over reciprocal vectors 0 < |q| d <= Q_MAX_D (see module docstring); 0 for box None."""
    m = box_matrix(box)
    if m is None:
        return 0.0
    pos = check_positions(positions)
    n = len(pos)
    frac = pos @ np.linalg.inv(m)
    frac -= np.floor(frac)
    hmax = _hmax(m, n)
    if not hmax.any():
        return 0.0
    g = np.maximum(2 * hmax + 2, 8)
    g = g + (g % 2)
    rho = np.zeros(int(np.prod(g)))
    _cloud_in_cell(np.ascontiguousarray(frac), g.astype(np.int64), rho)
    f = np.fft.rfftn(rho.reshape(g))
    hs = [np.r_[0 : hmax[0] + 1, -hmax[0] : 0], np.r_[0 : hmax[1] + 1, -hmax[1] : 0], np.arange(hmax[2] + 1)]
    sub = f[np.ix_(hs[0] % g[0], hs[1] % g[1], hs[2])]
    hh = np.meshgrid(*hs, indexing="ij")
    hkl = np.stack(hh, -1).astype(float)
    d = (abs(np.linalg.det(m)) / n) ** (1 / 3)
    qd = np.linalg.norm(2 * np.pi * hkl @ np.linalg.inv(m).T, axis=-1) * d  # q = 2 pi inv(m) @ hkl
    # cloud-in-cell window: sinc^2 per axis (per axis on the 1-d indices, then the outer product)
    sw = [np.sinc(hs[a] / g[a]) ** 2 for a in range(3)]
    win = (np.ones_like(qd) * sw[0][:, None, None]) * sw[1][None, :, None] * sw[2][None, None, :]
    ok = (qd > 1e-9) & (qd <= Q_MAX_D)
    if not ok.any():
        return 0.0
    s = np.abs(sub[ok]) ** 2 / win[ok] ** 2 / n**2
    return float(min(s.max(), 1.0))


def has_long_range_order(box, positions, peak: float | None = None) -> bool:
    """True when the largest Bragg peak S/N exceeds max(LRO_MIN, LRO_N / N)."""
    n = len(positions)
    p = structure_factor_peak(box, positions) if peak is None else peak
    return p >= max(LRO_MIN, LRO_N / n)
