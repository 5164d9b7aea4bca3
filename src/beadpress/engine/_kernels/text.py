"""Text rows of doubles, each written exactly as Python's ``"%.17g" % x`` writes it (the trajectory's frames).

``"%.17g"`` is the correctly rounded 17-significant-digit decimal of x (then %g's choice of fixed or
exponent notation, trailing zeros removed), which reads back to the same double.  Python computes it with
arbitrary-precision arithmetic (David Gay's dtoa), about half a microsecond a value; this kernel computes the
same digits in exact integer arithmetic for the values a frame holds:

    x = m 2^q (m < 2^53),   D = round_half_even(x 10^k) = round_half_even(m 5^k 2^(q + k)),   k = 16 - E,

E the decimal exponent of x (10^16 <= x 10^k < 10^17, E corrected by one where the first guess from log10
misses; a D rounded up to 10^17 is 10^16 at E + 1),
with m 5^k held in three 64-bit words (5^k for k <= 55 in two).  Values outside 1e-39 <~ |x| < 1e17 (k outside
[0, 55]), subnormals, infinities and NaN are not handled here: :func:`rows17` returns -1 and the caller formats
the rows with Python.  The readable reference is Python's own formatting (``tests/test_frames.py`` compares
both on random and awkward values).
"""

from __future__ import annotations

import math

import numba
import numpy as np

#: 5^k for k = 0 .. 55 as (high, low) 64-bit words: 5^55 < 2^128
POW5 = np.array([[(5**k) >> 64, (5**k) & (2**64 - 1)] for k in range(56)], dtype=np.uint64)
#: the longest value: sign, 17 digits, point, "e-XX" (or "0.000" before 17 digits), with room
MAX_CHARS = 26

_U32 = np.uint64(32)
_M32 = np.uint64(0xFFFFFFFF)
_ONE = np.uint64(1)
_ZERO = np.uint64(0)
_TEN = np.uint64(10)
_D_LO = np.uint64(10**16)
_D_HI = np.uint64(10**17)


@numba.njit(cache=True, inline="always")
def _mul64(a, b):
    """(high, low) words of the 128-bit product of the 64-bit words a, b."""
    a0 = a & _M32
    a1 = a >> _U32
    b0 = b & _M32
    b1 = b >> _U32
    p00 = a0 * b0
    p01 = a0 * b1
    p10 = a1 * b0
    p11 = a1 * b1
    mid = (p00 >> _U32) + (p01 & _M32) + (p10 & _M32)
    lo = (p00 & _M32) | (mid << _U32)
    hi = p11 + (p01 >> _U32) + (p10 >> _U32) + (mid >> _U32)
    return hi, lo


@numba.njit(cache=True, inline="always")
def _bit(w, i):
    """Bit i (0: the lowest) of the 192-bit number w (3 words, lowest first)."""
    return (w[i // 64] >> np.uint64(i % 64)) & _ONE


@numba.njit(cache=True)
def _digits(m, q, k, pow5, w):
    """(floor, round-up) of m 5^k 2^(q + k) for 0 <= k <= 55: floor(x 10^k), and 1 where round-half-even
    takes it up (w: a scratch array of 3 words); floor 0 where it would not fit 64 bits."""
    hi5 = pow5[k, 0]
    lo5 = pow5[k, 1]
    a1, a0 = _mul64(m, lo5)
    b1, b0 = _mul64(m, hi5)
    s = a1 + b0
    carry = _ONE if s < a1 else _ZERO
    w[0] = a0
    w[1] = s
    w[2] = b1 + carry
    e = q + k
    if e >= 0:  # an integer times 2^e: no rounding
        if w[1] != _ZERO or w[2] != _ZERO or e > 10 or w[0] >> np.uint64(63 - e) != _ZERO:
            return _ZERO, _ZERO
        return w[0] << np.uint64(e), _ZERO
    t = -e
    if t >= 192:
        return _ZERO, _ZERO
    word = t // 64
    off = t % 64
    d = w[word] >> np.uint64(off)
    if off and word + 1 < 3:
        d |= w[word + 1] << np.uint64(64 - off)
    # the bits above the 64 kept must be zero
    if word + 1 < 3 and off and (w[word + 1] >> np.uint64(off)) != _ZERO:
        return _ZERO, _ZERO
    if word + 1 < 3 and not off and w[word + 1] != _ZERO:
        return _ZERO, _ZERO
    if word + 2 < 3 and w[word + 2] != _ZERO:
        return _ZERO, _ZERO
    half = _bit(w, t - 1)
    sticky = False
    for i in range((t - 1) // 64):
        if w[i] != _ZERO:
            sticky = True
    r = (t - 1) % 64
    if r and (w[(t - 1) // 64] & ((_ONE << np.uint64(r)) - _ONE)) != _ZERO:
        sticky = True
    if half and (sticky or (d & _ONE)):
        return d, _ONE
    return d, _ZERO


@numba.njit(cache=True)
def _put(x, bits, pow5, w, dig, out, pos):
    """Write x as "%.17g" at out[pos:]; returns the new position, or -1 where x is not handled here."""
    neg = (bits >> np.uint64(63)) != _ZERO
    eb = np.int64((bits >> np.uint64(52)) & np.uint64(0x7FF))
    frac = bits & np.uint64(0xFFFFFFFFFFFFF)
    if eb == 0 and frac == _ZERO:  # zero: "0" or "-0"
        if neg:
            out[pos] = 45
            pos += 1
        out[pos] = 48
        return pos + 1
    if eb == 0 or eb == 0x7FF:  # subnormal, infinite, NaN
        return -1
    m = frac | (_ONE << np.uint64(52))
    q = eb - 1075
    E = int(math.floor(math.log10(abs(x))))
    d = up = _ZERO
    for _ in range(3):
        k = 16 - E
        if k < 0 or k > 55:
            return -1
        d, up = _digits(m, q, k, pow5, w)
        if d == _ZERO:
            return -1
        # E is right when 10^16 <= x 10^k < 10^17, i.e. when its floor is (10^16 and 10^17 are integers)
        if d >= _D_HI:
            E += 1
        elif d < _D_LO:
            E -= 1
        else:
            break
    else:
        return -1
    d += up
    if d == _D_HI:  # 17 nines rounded up: the next power of ten
        d = _D_LO
        E += 1
    for i in range(16, -1, -1):  # the 17 digits, most significant first
        dig[i] = np.int64(d % _TEN)
        d //= _TEN
    nd = 17
    while nd > 1 and dig[nd - 1] == 0:
        nd -= 1
    if neg:
        out[pos] = 45
        pos += 1
    if -4 <= E < 17:  # fixed notation
        if E >= 0:
            for i in range(E + 1):
                out[pos] = 48 + dig[i]
                pos += 1
            if nd > E + 1:
                out[pos] = 46
                pos += 1
                for i in range(E + 1, nd):
                    out[pos] = 48 + dig[i]
                    pos += 1
        else:
            out[pos] = 48
            out[pos + 1] = 46
            pos += 2
            for _ in range(-E - 1):
                out[pos] = 48
                pos += 1
            for i in range(nd):
                out[pos] = 48 + dig[i]
                pos += 1
        return pos
    out[pos] = 48 + dig[0]
    pos += 1
    if nd > 1:
        out[pos] = 46
        pos += 1
        for i in range(1, nd):
            out[pos] = 48 + dig[i]
            pos += 1
    out[pos] = 101  # e
    out[pos + 1] = 45 if E < 0 else 43
    pos += 2
    a = abs(E)
    if a >= 100:
        out[pos] = 48 + a // 100
        pos += 1
    out[pos] = 48 + (a // 10) % 10
    out[pos + 1] = 48 + a % 10
    return pos + 2


@numba.njit(cache=True)
def rows17(vals, bits, prefix, pow5, out):
    """Rows ``prefix`` + the values of each row of vals (K, C) as "%.17g", separated by spaces, each row
    ending in a newline, into the byte buffer out (at least K (len(prefix) + C MAX_CHARS + 1)); bits: vals
    viewed as 64-bit words.  Returns the bytes written, or -1 where a value is not handled (see the module)."""
    w = np.empty(3, dtype=np.uint64)
    dig = np.empty(17, dtype=np.int64)
    pos = 0
    for i in range(vals.shape[0]):
        for c in range(prefix.shape[0]):
            out[pos] = prefix[c]
            pos += 1
        for c in range(vals.shape[1]):
            if c:
                out[pos] = 32
                pos += 1
            pos = _put(vals[i, c], bits[i, c], pow5, w, dig, out, pos)
            if pos < 0:
                return -1
        out[pos] = 10
        pos += 1
    return pos
