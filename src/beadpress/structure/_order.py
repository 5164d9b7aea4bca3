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
from ._numeric import cabs

Q_MAX_D = 8.0
#: a cell has long-range order when its largest peak S/N exceeds max(LRO_MIN, LRO_N / N): random dense packings
#: of N = 200-800 beads (16 of them) gave N * peak <= 34, crystals with 6 % noise a peak >= 0.5
LRO_MIN = 0.05
LRO_N = 60.0


def _hmax(m: np.ndarray, n: int) -> np.ndarray:
    """Largest |h_a| with |q| d <= Q_MAX_D (q . m_a = 2 pi h_a, so |h_a| <= |q| |m_a| / 2 pi)."""
    d = (abs(np.linalg.det(m)) / n) ** (1 / 3)
    return np.floor(Q_MAX_D / d * np.linalg.norm(m, axis=1) / (2 * np.pi)).astype(int)


@numba.njit(cache=True, nogil=True, error_model="numpy")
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
    d = (abs(np.linalg.det(m)) / n) ** (1 / 3)
    # cloud-in-cell window: sinc^2 per axis
    sw = [np.ascontiguousarray(np.sinc(hs[a] / g[a]) ** 2) for a in range(3)]
    best = _peak(f, [np.ascontiguousarray(h, dtype=np.int64) for h in hs], sw,
                 np.ascontiguousarray(np.linalg.inv(m)), d, float(n**2), Q_MAX_D)
    if best < 0:
        return 0.0
    return float(min(best, 1.0))


@numba.njit(cache=True, nogil=True, error_model="numpy")
def _peak_kernel(f, h0, h1, h2, s0, s1, s2, inv, d, n2, qmax):
    """max over (h, k, l) with 1e-9 < |q| d <= qmax of |f|^2 / window^2 / N^2 (-1 if none), q = 2 pi inv(m) hkl."""
    g0 = f.shape[0]
    g1 = f.shape[1]
    best = -1.0
    tp = 2 * np.pi
    for a in range(h0.shape[0]):
        for b in range(h1.shape[0]):
            for c in range(h2.shape[0]):
                x = tp * h0[a]
                y = tp * h1[b]
                z = tp * h2[c]
                q0 = x * inv[0, 0] + y * inv[0, 1] + z * inv[0, 2]
                q1 = x * inv[1, 0] + y * inv[1, 1] + z * inv[1, 2]
                q2 = x * inv[2, 0] + y * inv[2, 1] + z * inv[2, 2]
                qd = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2) * d
                if not (qd > 1e-9 and qd <= qmax):
                    continue
                v = f[h0[a] % g0, h1[b] % g1, h2[c]]
                ab = cabs(v)
                win = ((1.0 * s0[a]) * s1[b]) * s2[c]
                s = ab**2 / win**2 / n2
                if s > best:
                    best = s
    return best


def _peak(f, hs, sw, inv, d, n2, qmax):
    return _peak_kernel(f, hs[0], hs[1], hs[2], sw[0], sw[1], sw[2], inv, d, n2, qmax)


def has_long_range_order(box, positions, peak: float | None = None) -> bool:
    """True when the largest Bragg peak S/N exceeds max(LRO_MIN, LRO_N / N)."""
    n = len(positions)
    p = structure_factor_peak(box, positions) if peak is None else peak
    return p >= max(LRO_MIN, LRO_N / n)
