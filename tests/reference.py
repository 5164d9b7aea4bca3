"""Readable NumPy reference of the force/energy/virial pass (the fast kernel is tested against it).

Brute force: every pair (i, j) and every periodic image within reach, no pair list, no minimum-image
assumption.  Same conventions as the kernel: d = x_j + n L - x_i, delta = 2R - |d|, F = k delta^1.5 along
d on j; U = 2/5 k delta^2.5; W = -sum F/|d| d (x) d, so sigma = W / V (compression negative).
"""

import itertools
import math

import numpy as np


def forces_energy_virial(box, positions, radius, k):
    """Returns (forces (K, 3), total energy, virial (3, 3), number of contacts)."""
    box = np.asarray(box, float)
    x = np.asarray(positions, float)
    K = len(x)
    f = np.zeros((K, 3))
    energy = 0.0
    virial = np.zeros((3, 3))
    contacts = 0
    reach = [int(math.ceil(2 * radius / L)) + 1 for L in box]
    images = [np.array(n, float) for n in itertools.product(*(range(-m, m + 1) for m in reach))]
    for i in range(K):
        for j in range(i, K):
            for n in images:
                if i == j and tuple(n) <= (0.0, 0.0, 0.0):
                    continue  # self-images: count each +n/-n pair once, never n = 0
                d = x[j] + n * box - x[i]
                r = np.linalg.norm(d)
                delta = 2 * radius - r
                if delta <= 0:
                    continue
                F = k * delta**1.5
                fv = F * d / r
                f[j] += fv
                f[i] -= fv
                energy += 0.4 * k * delta**2.5
                virial -= np.outer(fv, d)
                contacts += 1
    return f, energy, virial, contacts
