"""Subsequence dynamic time warping (thesis 2.4.2, Eq. 17–21), multivariate, windowed, O(M) memory.

The query X = (x_1 … x_N) (the walker's recent field, N × K channels) is aligned with the best
stretch Y(a* : b*) of the reference Y = (y_1 … y_M) (the map, M × K):

    (a*, b*) = argmin_{a ≤ b} DTW(X, Y(a : b))                         (Eq. 19)

with the local cost c(x, y) = Σ_k w_k (x_k − y_k)² (weighted squared Euclidean; per-channel
weights w_k ≥ 0, e.g. the inverse variance of each channel on the map) and the accumulated cost

    D(1, m) = c(x_1, y_m)                                               (Eq. 20b, corrected)
    D(n, 1) = Σ_{k ≤ n} c(x_k, y_1)                                     (Eq. 20a)
    D(n, m) = min{D(n−1, m−1), D(n−1, m), D(n, m−1)} + c(x_n, y_m)      (Eq. 18d)
    b* = argmin_b D(N, b)                                               (Eq. 21)

(the text's Eq. 20b writes y_k; D(0, m) = 0 for every m means D(1, m) = c(x_1, y_m)). Only two
rows of D are kept, with the start index a of the best path into each cell carried beside them,
so the whole search is O(N·M) time and O(M) memory. The search may be restricted to a window
[lo, hi) of the reference (around the previous estimate); the whole reference is a global search.

A match also reports how distinct it is: ``cost_outside``, the best D(N, b) over ends b more than
``exclusion`` samples from b*, and ``ratio`` = cost / cost_outside (near 1: another place fits
about as well, the match is ambiguous; small: unique).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from estimator.jit import jit
from estimator.types import FloatArray


@dataclass(frozen=True, eq=False)
class DtwMatch:
    """The best alignment of the query with the reference (indices into the whole reference).

    ``cost`` D(N, b*) (Eq. 21) in the units of c (weighted squared channel units); ``start`` a*
    and ``end`` b* inclusive; ``cost_outside`` the best D(N, b) with |b − b*| > ``exclusion``
    inside the window (inf if there is none); ``profile`` D(N, b) for b in [lo, hi)."""

    cost: float
    start: int
    end: int
    cost_outside: float
    lo: int
    hi: int
    n_query: int
    profile: FloatArray

    @property
    def ratio(self) -> float:
        """cost / cost_outside in [0, 1] (0 when nothing else in the window fits)."""
        if not math.isfinite(self.cost_outside) or self.cost_outside <= 0.0:
            return 0.0 if math.isfinite(self.cost) else 1.0
        return min(1.0, self.cost / self.cost_outside)

    @property
    def mean_cost(self) -> float:
        """cost / N: the mean local cost per query sample."""
        return self.cost / self.n_query


@jit
def _sdtw_kernel(
    x: FloatArray, y: FloatArray, max_cost: float, profile: FloatArray
) -> tuple[float, int, int]:
    """Two-row subsequence DTW of x (N, K) against y (M, K), both pre-weighted (√w_k).

    Fills profile[m] = D(N, m) and returns (D(N, b*), a*, b*) relative to y, or (inf, −1, −1)
    when every cell of some row exceeds ``max_cost`` (exact early abandon: costs are ≥ 0, so a
    row's minimum never decreases down the rows).

    Rows are swept four at a time: at each column the four cells of the block are computed
    from scalars (the row above, the diagonal and the left neighbour of each), so y[m] is read
    once per four rows and the four horizontal dependency chains run side by side. The result
    is bit-identical to one row at a time (same operations, same tie order).
    """
    N, K = x.shape
    M = y.shape[0]
    prev = np.empty(M)
    cur = np.empty(M)
    sprev = np.empty(M, dtype=np.int64)
    scur = np.empty(M, dtype=np.int64)
    row_min = math.inf
    for m in range(M):  # D(1, m) = c(x_1, y_m), Eq. 20b (corrected); a path starts at m
        c = 0.0
        for k in range(K):
            d = x[0, k] - y[m, k]
            c += d * d
        prev[m] = c
        sprev[m] = m
        row_min = min(row_min, c)
    if row_min > max_cost:
        return math.inf, -1, -1
    n = 1
    while n + 4 <= N:  # rows n … n+3 in one sweep
        c0 = c1 = c2 = c3 = 0.0
        for k in range(K):
            yk = y[0, k]
            d = x[n, k] - yk
            c0 += d * d
            d = x[n + 1, k] - yk
            c1 += d * d
            d = x[n + 2, k] - yk
            c2 += d * d
            d = x[n + 3, k] - yk
            c3 += d * d
        v0 = prev[0] + c0  # D(n, 1) = Σ c(x_k, y_1), Eq. 20a
        v1 = v0 + c1
        v2 = v1 + c2
        v3 = v2 + c3
        s0 = s1 = s2 = s3 = sprev[0]
        cur[0] = v3
        scur[0] = s3
        low = v3
        for m in range(1, M):
            c0 = c1 = c2 = c3 = 0.0
            for k in range(K):
                yk = y[m, k]
                d = x[n, k] - yk
                c0 += d * d
                d = x[n + 1, k] - yk
                c1 += d * d
                d = x[n + 2, k] - yk
                c2 += d * d
                d = x[n + 3, k] - yk
                c3 += d * d
            # Eq. 18d per row: min of diagonal, vertical, horizontal (ties: that order).
            b = prev[m - 1]
            s = sprev[m - 1]
            if prev[m] < b:
                b = prev[m]
                s = sprev[m]
            if v0 < b:
                b = v0
                s = s0
            u0 = b + c0
            t0 = s
            b = v0  # row n+1: diagonal D(n, m−1), vertical D(n, m) = u0, horizontal v1
            s = s0
            if u0 < b:
                b = u0
                s = t0
            if v1 < b:
                b = v1
                s = s1
            u1 = b + c1
            t1 = s
            b = v1
            s = s1
            if u1 < b:
                b = u1
                s = t1
            if v2 < b:
                b = v2
                s = s2
            u2 = b + c2
            t2 = s
            b = v2
            s = s2
            if u2 < b:
                b = u2
                s = t2
            if v3 < b:
                b = v3
                s = s3
            u3 = b + c3
            t3 = s
            v0, v1, v2, v3 = u0, u1, u2, u3
            s0, s1, s2, s3 = t0, t1, t2, t3
            cur[m] = u3
            scur[m] = t3
            if u3 < low:
                low = u3
        if low > max_cost:  # the block's last row: its minimum bounds D(N, ·) from below
            return math.inf, -1, -1
        prev, cur = cur, prev
        sprev, scur = scur, sprev
        n += 4
    while n < N:  # the remaining rows one at a time
        c = 0.0
        for k in range(K):
            d = x[n, k] - y[0, k]
            c += d * d
        left = prev[0] + c  # Eq. 20a
        sl = sprev[0]
        cur[0] = left
        scur[0] = sl
        row_min = left
        for m in range(1, M):
            c = 0.0
            for k in range(K):
                d = x[n, k] - y[m, k]
                c += d * d
            b = prev[m - 1]  # Eq. 18d
            s = sprev[m - 1]
            if prev[m] < b:
                b = prev[m]
                s = sprev[m]
            if left < b:
                b = left
                s = sl
            left = b + c
            sl = s
            cur[m] = left
            scur[m] = s
            if left < row_min:
                row_min = left
        if row_min > max_cost:
            return math.inf, -1, -1
        prev, cur = cur, prev
        sprev, scur = scur, sprev
        n += 1
    b = 0
    for m in range(M):  # Eq. 21: the first end of least cost
        profile[m] = prev[m]
        if prev[m] < prev[b]:
            b = m
    return prev[b], int(sprev[b]), b


def _weighted(a: FloatArray, weights: FloatArray | None, name: str) -> FloatArray:
    arr = np.asarray(a, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[:, None]
    if arr.ndim != 2:
        raise ValueError(f"{name} must be (length, channels), got shape {np.shape(a)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite (resample or drop missing samples first)")
    if weights is not None:
        arr = arr * np.sqrt(weights)
    return np.ascontiguousarray(arr)


def _check_weights(weights: FloatArray | None, k: int) -> FloatArray | None:
    if weights is None:
        return None
    w = np.asarray(weights, dtype=np.float64).reshape(-1)
    if w.shape[0] != k:
        raise ValueError(f"weights must have one entry per channel ({k}), got {w.shape[0]}")
    if np.any(w < 0.0) or not np.all(np.isfinite(w)):
        raise ValueError("weights must be finite and non-negative")
    return w


def _prepared(
    query: FloatArray,
    reference: FloatArray,
    weights: FloatArray | None,
    window: tuple[int, int] | None,
) -> tuple[FloatArray, FloatArray, int, int]:
    """The subsequence searches' inputs checked and pre-weighted (√w_k): the query x (N, K),
    the reference's window y = reference[lo:hi] (M, K), and lo, hi (clipped to the reference)."""
    q = np.asarray(query, dtype=np.float64)
    r = np.asarray(reference, dtype=np.float64)
    k = q.shape[1] if q.ndim == 2 else 1
    if (r.shape[1] if r.ndim == 2 else 1) != k:
        raise ValueError(f"query and reference need the same channels, got {q.shape}, {r.shape}")
    w = _check_weights(weights, k)
    M = r.shape[0]
    lo, hi = (0, M) if window is None else (max(0, int(window[0])), min(M, int(window[1])))
    if q.shape[0] < 1:
        raise ValueError("query is empty")
    if hi <= lo:
        raise ValueError(f"window [{lo}, {hi}) of a reference of {M} samples is empty")
    return _weighted(q, w, "query"), _weighted(r[lo:hi], w, "reference"), lo, hi


def subsequence_dtw(
    query: FloatArray,
    reference: FloatArray,
    weights: FloatArray | None = None,
    window: tuple[int, int] | None = None,
    exclusion: int | None = None,
    max_cost: float = math.inf,
) -> DtwMatch:
    """Best subsequence alignment of ``query`` (N, K) in ``reference`` (M, K) (Eq. 19–21).

    ``weights`` (K,) per channel (default 1); ``window`` = (lo, hi) restricts the reference to
    Y[lo:hi] (default: all of it, a global search); ``exclusion`` in samples (default N) sets
    the neighbourhood of b* left out of ``cost_outside``; ``max_cost`` abandons early (the
    result then has cost inf and start = end = −1).
    """
    x, y, lo, hi = _prepared(query, reference, weights, window)
    profile = np.empty(hi - lo)
    cost, a, b = _sdtw_kernel(x, y, float(max_cost), profile)
    n = x.shape[0]
    if b < 0:
        return DtwMatch(math.inf, -1, -1, math.inf, lo, hi, n, np.full(hi - lo, math.inf))
    excl = n if exclusion is None else int(exclusion)
    far = np.ones(hi - lo, dtype=bool)
    far[max(0, b - excl) : b + excl + 1] = False
    outside = float(profile[far].min()) if np.any(far) else math.inf
    return DtwMatch(float(cost), a + lo, b + lo, outside, lo, hi, n, profile)


@jit
def _dtw_kernel(x: FloatArray, y: FloatArray) -> float:
    """Classical DTW (Eq. 18a–d) of pre-weighted x (N, K) and y (M, K); full matrix."""
    N, K = x.shape
    M = y.shape[0]
    D = np.full((N + 1, M + 1), math.inf)
    D[0, 0] = 0.0  # D(0, 0) = 0, D(n, 0) = D(0, m) = ∞
    for n in range(1, N + 1):
        for m in range(1, M + 1):
            c = 0.0
            for k in range(K):
                d = x[n - 1, k] - y[m - 1, k]
                c += d * d
            D[n, m] = min(D[n - 1, m - 1], D[n - 1, m], D[n, m - 1]) + c  # Eq. 18d
    return float(D[N, M])


def dtw_distance(x: FloatArray, y: FloatArray, weights: FloatArray | None = None) -> float:
    """Classical DTW cost of the whole of x against the whole of y (Eq. 17–18)."""
    xa = np.asarray(x, dtype=np.float64)
    k = xa.shape[1] if xa.ndim == 2 else 1
    w = _check_weights(weights, k)
    return _dtw_kernel(_weighted(xa, w, "x"), _weighted(y, w, "y"))


def resample_by_distance(
    distance_m: FloatArray, values: FloatArray, spacing_m: float, end_m: float | None = None
) -> tuple[FloatArray, FloatArray]:
    """Values (N, K) sampled at cumulative distances (N,) m, linearly interpolated at a fixed
    spacing: returns (distances (L,), values (L, K)), the last at ``end_m`` (default the last
    distance) and the others every ``spacing_m`` before it, back to the first distance.

    The live sequence then has the map's spacing, so a step of the DTW is a fixed distance
    whatever the walking speed (standing still adds no samples). Distances must not decrease.
    """
    d = np.asarray(distance_m, dtype=np.float64)
    v = np.asarray(values, dtype=np.float64)
    if v.ndim == 1:
        v = v[:, None]
    if d.ndim != 1 or d.shape[0] != v.shape[0]:
        raise ValueError(f"distance_m (N,) and values (N, K) disagree: {d.shape}, {v.shape}")
    if spacing_m <= 0.0:
        raise ValueError(f"spacing_m must be positive, got {spacing_m}")
    if d.shape[0] == 0:
        return np.zeros(0), np.zeros((0, v.shape[1]))
    if np.any(np.diff(d) < 0.0):
        raise ValueError("distance_m must not decrease")
    end = float(d[-1]) if end_m is None else float(end_m)
    count = int(math.floor((end - float(d[0])) / spacing_m + 1e-9)) + 1
    s = end - spacing_m * np.arange(count - 1, -1, -1, dtype=np.float64)
    # Where the walker stood still, several samples share a distance: keep the last of each.
    keep = np.concatenate([np.diff(d) > 0.0, [True]])
    dk, vk = d[keep], v[keep]
    out = np.empty((count, v.shape[1]))
    for j in range(v.shape[1]):
        out[:, j] = np.interp(s, dk, vk[:, j])
    return s, out


def banded_subsequence_dtw(
    query: FloatArray,
    reference: FloatArray,
    weights: FloatArray | None = None,
    band: int = 0,
    window: tuple[int, int] | None = None,
    exclusion: int | None = None,
) -> DtwMatch:
    """Subsequence DTW (Eq. 18d, 19, 21) with the warping path held within ``band`` samples of
    the diagonal through its start: cell (n, m) is allowed for a start a only when
    |m − a − n| ≤ band (a Sakoe–Chiba band, anchored at the start, which is free).

    When the query was resampled by the distance the IMU measured (:func:`resample_by_distance`),
    one query step is one reference step up to the IMU's distance error (1–2 %), so the
    unconstrained warping of :func:`subsequence_dtw` only adds freedom to fit the wrong place
    (it may squeeze 8 m of walk onto 2 m of map). ``band`` = 0 is the rigid sliding match
    Σ_n c(x_n, y_{a+n}); the band absorbs a distance error of band / N.

    The path starts at (1, a) (Eq. 20b: any a) and takes the steps of Eq. 18d inside the band.
    Same result type as :func:`subsequence_dtw` (``profile`` D(N, b) over the window's ends).
    Vectorised over the starts: O(N · M · (2 band + 1)) time, O(M · band) memory.
    """
    if band < 0:
        raise ValueError(f"band must not be negative, got {band}")
    x, y, lo, hi = _prepared(query, reference, weights, window)
    N, M, J = x.shape[0], y.shape[0], 2 * band + 1
    inf = math.inf
    # Row n's costs in a padded row: index a + n + j (j = 0 … 2 band) is m = a + n + j − band.
    # All rows at once (one (N, M) cost table, then its diagonals or one gather), not a row per
    # Python call.
    pad = np.full((N, M + N + 2 * band), inf)
    diff = y[None, :, :] - x[:, None, :]
    pad[:, band : band + M] = np.einsum("nmk,nmk->nm", diff, diff)  # c(x_n, y_m), weighted²
    if band == 0:
        # Rigid: D(N, a) = Σ_n c(x_n, y_{a+n}) (Eq. 18d without warping), summed in n's order
        # over the table's diagonals (a view: element (n, a) is pad[n, n + a]).
        s0, s1 = pad.strides
        diag = np.lib.stride_tricks.as_strided(pad, (N, M), (s0 + s1, s1), writeable=False)
        D = np.add.reduce(diag, axis=0)[:, None]  # the reduced axis outer: rows added in order
    else:
        cols = np.arange(N)[:, None, None] + np.arange(M)[None, :, None] + np.arange(J)
        cost = pad[np.arange(N)[:, None, None], cols]  # (N, M, J): row n, anchor a, offset j
        c0 = cost[0]
        D = np.full((M, J), inf)
        D[:, band] = c0[:, band]  # D(1, a) = c(x_1, y_a), Eq. 20b
        for j in range(band + 1, J):
            D[:, j] = D[:, j - 1] + c0[:, j]  # (1, m − 1) → (1, m)
        for n in range(1, N):
            c = cost[n]
            best = D.copy()  # (n − 1, m − 1): same offset
            np.minimum(best[:, :-1], D[:, 1:], out=best[:, :-1])  # (n − 1, m): offset + 1
            D = best + c  # Eq. 18d
            for j in range(1, J):
                np.minimum(D[:, j], D[:, j - 1] + c[:, j], out=D[:, j])  # (n, m − 1)
    # The end of anchor a at offset j is b = a + N − 1 + j − band; profile(b) = min over (a, j).
    profile = np.full(M, inf)
    start = np.full(M, -1, dtype=np.int64)
    anchors = np.arange(M)
    for j in range(J):
        b = anchors + N - 1 + j - band
        ok = (b >= 0) & (b < M)
        better = D[ok, j] < profile[b[ok]]  # b is one-to-one in a for a fixed j
        profile[b[ok][better]] = D[ok, j][better]
        start[b[ok][better]] = anchors[ok][better]
    if not np.any(np.isfinite(profile)):
        return DtwMatch(inf, -1, -1, inf, lo, hi, N, profile)
    end = int(np.argmin(profile))  # Eq. 21 (first argmin)
    excl = N if exclusion is None else int(exclusion)
    far = np.ones(M, dtype=bool)
    far[max(0, end - excl) : end + excl + 1] = False
    outside = float(profile[far].min()) if np.any(far) else inf
    return DtwMatch(float(profile[end]), int(start[end]) + lo, end + lo, outside, lo, hi, N,
                    profile)  # fmt: skip
