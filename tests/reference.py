"""Readable NumPy reference of the force/energy/virial pass (the fast kernel is tested against it).

Brute force: every pair (i, j) and every periodic image within reach, no pair list, no minimum-image
assumption.  Same conventions as the kernel: d = x_j + n L - x_i, delta = 2R - |d|, F = k delta^1.5 along
d on j; U = 2/5 k delta^2.5; W = -sum F/|d| d (x) d, so sigma = W / V (compression negative).
Vectorised over bead pairs, one periodic image n at a time.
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
    upper = np.triu(np.ones((K, K), bool), k=1)  # pairs i < j
    for n in itertools.product(*(range(-m, m + 1) for m in reach)):
        # each pair once: i < j through every image; a bead with its own image (i == j) only for n > 0,
        # since n and -n are the same contact
        use = upper | (np.eye(K, dtype=bool) if n > (0, 0, 0) else False)
        d = x[None, :, :] + np.array(n, float) * box - x[:, None, :]  # d[i, j] = x_j + n L - x_i
        r = np.linalg.norm(d, axis=2)
        delta = np.where(use, 2 * radius - r, 0.0)
        i, j = np.nonzero(delta > 0)
        if len(i) == 0:
            continue
        dl = delta[i, j]
        F = k * dl**1.5
        fv = (F / r[i, j])[:, None] * d[i, j]
        np.add.at(f, j, fv)
        np.add.at(f, i, -fv)
        energy += float((0.4 * k * dl**2.5).sum())
        virial -= fv.T @ d[i, j]
        contacts += len(i)
    return f, energy, virial, contacts
