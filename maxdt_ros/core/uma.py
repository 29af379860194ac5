"""Unsupervised manifold alignment (UMA): learn the inter-state mapping chi_S (paper Eq. 4-7).

Pipeline (paper, section "Learning an Inter-State Mapping"):

1. local geometry: each point's k nearest neighbours in its own domain and the (k+1)x(k+1)
   matrix R of pairwise distances among the point and its neighbours (:func:`local_geometry`);
2. cross-domain similarity W, Eq. 4, over all k! neighbour orderings
   (:func:`cross_domain_similarity`, oracle :func:`cross_domain_similarity_reference`);
3. within-domain graphs W_S, W_T (:func:`within_domain_graph`);
4. joint Laplacian L (Eq. 5), Z and D (Eq. 6), the generalized eigenproblem
   Z L Z^T zeta = lambda Z D Z^T zeta, and chi_S = pinv(alpha_T^T) alpha_S^T (Eq. 7) (:func:`align`).

Convention: point sets are ``(n_points, dim)`` arrays, one point (a feature vector Phi(s)) per row.
The paper's X is the transpose, (features x points); so the paper's Z L Z^T is ``X^T L X`` here.
"""

from __future__ import annotations

import itertools
import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import lru_cache
from typing import NamedTuple

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from scipy.spatial import cKDTree

from .mapping import InterStateMapping
from .metrics import local_procrustes

__all__ = [
    "local_geometry",
    "geometry_distance_reference",
    "cross_domain_similarity",
    "cross_domain_similarity_reference",
    "within_domain_graph",
    "align",
    "GRAPHS",
    "MAX_K",
]

#: Largest neighbourhood size accepted: k! orderings are enumerated (8! = 40320).
MAX_K = 8

# Pairs with sin^2(theta*) below _REFINE_SIN2 (nearly similar local geometries) are recomputed
# from explicit residuals: there 1 - cos^2 cancels. Elsewhere the closed form's error in dist is
# about 1e-16 / sin(theta*) * min(|R_S|, |R_T|) <= ~1e-12 * min(|R_S|, |R_T|).
_REFINE_SIN2 = 1e-8
_REFINE_COS = math.sqrt(1.0 - _REFINE_SIN2)

# Tile of the W kernel: at most _CS source rows against _CT target points per matrix product
# (one ordering), and M*N*K kept <= _GEMM_MNK, OpenBLAS's bound for running a product on one
# thread (65536 * GEMM_MULTITHREAD_THRESHOLD); tuned on a 2-core AMD EPYC.
_CS = 128
_CT = 128
_GEMM_MNK = 262144
# Memory budget (bytes) for caching the permuted target operands (else rebuilt per row group).
_OPERAND_BYTES = 256 << 20


# --------------------------------------------------------------------------- input checks


def _check_k(k) -> int:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)):
        raise ValueError(f"k must be an integer, got {k!r}")
    k = int(k)
    if not 1 <= k <= MAX_K:
        raise ValueError(f"k must be in [1, {MAX_K}] (k! neighbour orderings are enumerated), got {k}")
    return k


def _check_scale(scale) -> float:
    return _positive(scale, "scale")


def _check_points(X, k: int, name: str) -> np.ndarray:
    """Return ``X`` as a C-contiguous float64 (n, m) array; reject what UMA cannot use."""
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] < 1:
        raise ValueError(f"{name}: expected a 2-D array (n_points, dim), got shape {np.shape(X)}")
    n = arr.shape[0]
    if n < k + 1:
        raise ValueError(f"{name}: needs at least k+1 = {k + 1} points for k = {k} neighbours, got {n}")
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ValueError(
            f"{name}: non-finite value {arr[tuple(bad)]!r} at row {int(bad[0])}, column {int(bad[1])}"
        )
    if np.all(arr == arr[0]):
        raise ValueError(f"{name}: all {n} points are identical (every distance is zero), nothing to align")
    return np.ascontiguousarray(arr)


# --------------------------------------------------------------------------- local geometry


class _Geometry(NamedTuple):
    neighbours: np.ndarray  # (n, k) int, in distance order
    upper: np.ndarray  # (n, p) strict upper triangle of R, row-major, p = k(k+1)/2
    sqnorm: np.ndarray  # (n,) |R|_F^2 = 2 * sum(upper^2)


def _knn(X: np.ndarray, k: int) -> np.ndarray:
    """The k nearest neighbours of each point, excluding the point itself, in distance order."""
    n = X.shape[0]
    _, idx = cKDTree(X).query(X, k=k + 1)
    idx = np.asarray(idx, dtype=np.int64).reshape(n, k + 1)
    # Duplicates can push the point itself out of its first slot (or out of the list):
    # move "self" last with a stable sort and keep the first k, which are then in distance order.
    order = np.argsort(idx == np.arange(n)[:, None], axis=1, kind="stable")
    return np.take_along_axis(idx, order, axis=1)[:, :k]


@lru_cache(maxsize=None)
def _triu(k: int) -> tuple[np.ndarray, np.ndarray]:
    return np.triu_indices(k + 1, 1)


def _geometry(X: np.ndarray, k: int) -> _Geometry:
    nb = _knn(X, k)
    rows, cols = _triu(k)
    n = X.shape[0]
    upper = np.empty((n, rows.size))
    step = max(1, (1 << 22) // max(1, rows.size * X.shape[1]))
    for i0 in range(0, n, step):
        pts = np.concatenate([np.arange(i0, min(n, i0 + step))[:, None], nb[i0 : i0 + step]], axis=1)
        P = X[pts]  # (b, k+1, m)
        diff = P[:, rows, :] - P[:, cols, :]
        np.sqrt(np.einsum("bqm,bqm->bq", diff, diff), out=upper[i0 : i0 + step])
    return _Geometry(nb, upper, 2.0 * np.einsum("bq,bq->b", upper, upper))


def _full_R(geo: _Geometry, k: int) -> np.ndarray:
    rows, cols = _triu(k)
    R = np.zeros((geo.upper.shape[0], k + 1, k + 1))
    R[:, rows, cols] = geo.upper
    R[:, cols, rows] = geo.upper
    return R


def local_geometry(X, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Each point's k nearest neighbours and its local distance matrix R.

    Parameters
    ----------
    X : array_like, shape (n, m)
        Points of one domain, one per row.
    k : int
        Neighbours per point (excluding the point itself), found with a KD-tree.

    Returns
    -------
    neighbours : ndarray of int, shape (n, k)
        Indices of the neighbours of each point, nearest first.
    R : ndarray, shape (n, k+1, k+1)
        Pairwise Euclidean distances among ``[point, neighbours...]`` (point first,
        neighbours in distance order): the R_x of the paper.
    """
    k = _check_k(k)
    X = _check_points(X, k, "X")
    geo = _geometry(X, k)
    return geo.neighbours, _full_R(geo, k)


# --------------------------------------------------------------------------- Eq. 4


@lru_cache(maxsize=None)
def _orderings(k: int) -> np.ndarray:
    """Gather table of the k! orderings: entry q of the permuted flat upper triangle.

    Row h lists, for each upper-triangle position (a, b) of ``<R_T>_h`` (rows and columns of
    R_T permuted by h, the point itself kept first), the flat upper-triangle index of
    ``R_T[h(a), h(b)]``. Orderings follow :func:`itertools.permutations` order.
    """
    rows, cols = _triu(k)
    flat = np.full((k + 1, k + 1), -1, dtype=np.intp)
    flat[rows, cols] = np.arange(rows.size)
    flat[cols, rows] = flat[rows, cols]
    table = []
    for perm in itertools.permutations(range(1, k + 1)):
        h = np.array((0,) + perm)
        table.append(flat[h[rows], h[cols]])
    out = np.array(table, dtype=np.intp)
    out.setflags(write=False)
    return out


def geometry_distance_reference(R_source, R_target) -> float:
    """Eq. 4 computed literally, ordering by ordering: the oracle for the fast W.

    dist = min over the k! orderings h of the neighbours (the point stays first) of
    min(|<R_T>_h - gamma1 R_S|_F, |R_S - gamma2 <R_T>_h|_F), with
    gamma1 = tr(R_S^T <R_T>_h) / tr(R_S^T R_S) and gamma2 = tr(<R_T>_h^T R_S) / tr(<R_T>_h^T <R_T>_h).
    A gamma whose denominator is zero (a neighbourhood of duplicates, R = 0) is taken as 0.

    Parameters
    ----------
    R_source, R_target : array_like, shape (k+1, k+1)
        Local distance matrices of one source and one target point.

    Returns
    -------
    float
        The distance of Eq. 4.
    """
    S = np.asarray(R_source, dtype=np.float64)
    T = np.asarray(R_target, dtype=np.float64)
    if S.ndim != 2 or S.shape[0] != S.shape[1] or S.shape != T.shape:
        raise ValueError(f"R_source and R_target must be equal square matrices, got {S.shape} and {T.shape}")
    k = S.shape[0] - 1
    ss = np.trace(S.T @ S)
    best = math.inf
    for perm in itertools.permutations(range(1, k + 1)):
        h = (0,) + perm
        Th = T[np.ix_(h, h)]
        tt = np.trace(Th.T @ Th)
        gamma1 = np.trace(S.T @ Th) / ss if ss > 0 else 0.0
        gamma2 = np.trace(Th.T @ S) / tt if tt > 0 else 0.0
        dist = min(np.linalg.norm(Th - gamma1 * S, "fro"), np.linalg.norm(S - gamma2 * Th, "fro"))
        best = min(best, float(dist))
    return best


def cross_domain_similarity_reference(X_source, X_target, k: int, *, scale: float = 1.0, pairs=None):
    """W of Eq. 4 the plain way: every pair, every ordering, with :func:`geometry_distance_reference`.

    Slow (pure Python loops); it is the test oracle and the benchmark baseline.

    Parameters
    ----------
    X_source, X_target : array_like, shapes (n_S, m_S), (n_T, m_T)
    k : int
    scale : float, default 1.0
        w_ij = exp(-dist_ij / scale).
    pairs : tuple of two int arrays, optional
        ``(i, j)``: evaluate only these pairs and return their weights as a 1-D array.

    Returns
    -------
    ndarray
        ``(n_S, n_T)`` weights, or the weights of ``pairs``.
    """
    k = _check_k(k)
    scale = _check_scale(scale)
    _, RS = local_geometry(_check_points(X_source, k, "X_source"), k)
    _, RT = local_geometry(_check_points(X_target, k, "X_target"), k)
    if pairs is None:
        W = np.empty((RS.shape[0], RT.shape[0]))
        for i in range(RS.shape[0]):
            for j in range(RT.shape[0]):
                W[i, j] = math.exp(-geometry_distance_reference(RS[i], RT[j]) / scale)
        return W
    I, J = (np.asarray(a, dtype=np.intp).ravel() for a in pairs)
    return np.array([math.exp(-geometry_distance_reference(RS[i], RT[j]) / scale) for i, j in zip(I, J)])


def _pair_sqdist_exact(s: np.ndarray, t: np.ndarray, table: np.ndarray) -> np.ndarray:
    """Squared Eq. 4 distance for paired rows of flat upper triangles, from explicit residuals.

    Well conditioned also when the distance is tiny (no cancellation); used where the closed
    form is not accurate enough, and for within-domain pairs.
    """
    out = np.empty(s.shape[0])
    H, p = table.shape
    step = max(1, (1 << 21) // (H * p))
    for i0 in range(0, s.shape[0], step):
        a = s[i0 : i0 + step]  # (b, p)
        th = t[i0 : i0 + step][:, table]  # (b, H, p)
        ss = 2.0 * np.einsum("bq,bq->b", a, a)[:, None]
        tt = 2.0 * np.einsum("bhq,bhq->bh", th, th)
        c = 2.0 * np.einsum("bq,bhq->bh", a, th)
        with np.errstate(divide="ignore", invalid="ignore"):
            g1 = np.where(ss > 0, c / ss, 0.0)
            g2 = np.where(tt > 0, c / tt, 0.0)
        r1 = th - g1[:, :, None] * a[:, None, :]
        r2 = a[:, None, :] - g2[:, :, None] * th
        d2 = np.minimum(np.einsum("bhq,bhq->bh", r1, r1), np.einsum("bhq,bhq->bh", r2, r2))
        out[i0 : i0 + step] = 2.0 * d2.min(axis=1)
    return out


class _CrossKernel:
    """Exact Eq. 4 weights for all source-target pairs, tile by tile.

    Closed form. For ordering h let c_h = <R_S, <R_T>_h>_F; |<R_T>_h|_F = |R_T|_F. The two inner
    minima of Eq. 4 are |<R_T>_h - gamma1 R_S|^2 = |R_T|^2 - c_h^2/|R_S|^2 (gamma1 = c_h/|R_S|^2)
    and |R_S - gamma2 <R_T>_h|^2 = |R_S|^2 - c_h^2/|R_T|^2 (gamma2 = c_h/|R_T|^2); their minimum is
    (|R_S|^2 |R_T|^2 - c_h^2) / max(|R_S|^2, |R_T|^2) = min(|R_S|^2, |R_T|^2) sin^2(theta_h),
    cos(theta_h) = c_h / (|R_S| |R_T|). Distances are non-negative, so c_h >= 0 and the best
    ordering is the one with the largest cos(theta_h): dist = min(|R_S|, |R_T|) sin(theta*).

    The products. With the strict upper triangles of R flattened (weight 2 off the diagonal)
    and normalised, cos(theta_h) of a tile of pairs is one matrix product of source rows with
    target columns permuted by h; a running maximum over the k! orderings follows each
    product. Where sin^2(theta*) < _REFINE_SIN2 the closed form cancels badly; those pairs are
    recomputed from explicit residuals (:func:`_pair_sqdist_exact`).

    Tiles keep each product below OpenBLAS's single-thread bound (M*N*K <= 262144) and in L2.
    Row groups of tiles are spread over ``n_jobs`` Python threads (numpy releases the GIL):
    the parallelism is ours, not BLAS's, which was faster here and degrades gracefully when
    other processes share the cores. Results do not depend on ``n_jobs``.
    """

    def __init__(self, gs: _Geometry, gt: _Geometry, k: int, scale: float, n_jobs: int | None = None):
        self.gs, self.gt, self.k, self.scale = gs, gt, k, scale
        self.table = _orderings(k)
        H, p = self.table.shape
        self.norm_s = np.sqrt(gs.sqnorm)
        self.norm_t = np.sqrt(gt.sqnorm)
        with np.errstate(divide="ignore"):
            inv_s = np.where(self.norm_s > 0, 1.0 / self.norm_s, 0.0)
            inv_t = np.where(self.norm_t > 0, 1.0 / self.norm_t, 0.0)
        self.A = (2.0 * inv_s)[:, None] * gs.upper  # rows: 2 u_S / |R_S|
        self.U = inv_t[:, None] * gt.upper  # rows: u_T / |R_T|
        self.n_s, self.n_t = gs.upper.shape[0], gt.upper.shape[0]
        self.ct = _CT
        self.cs = max(8, min(_CS, (_GEMM_MNK // (_CT * p)) // 8 * 8))
        self.n_jobs = _n_jobs(n_jobs)
        self.cached = self.n_t * H * p * 8 <= _OPERAND_BYTES
        self._operands = [self._operand(j0) for j0 in range(0, self.n_t, self.ct)] if self.cached else None

    def _operand(self, j0: int) -> np.ndarray:
        """Permuted, normalised target triangles of one target chunk, (k!, p, ct): [h] is (p, ct)."""
        g = self.U[j0 : j0 + self.ct][:, self.table]  # (ct, H, p)
        return np.ascontiguousarray(g.transpose(1, 2, 0))

    def _tiles(self, r0: int, r1: int, out: np.ndarray | None):
        """Yield (j0, tile) for the tiles of rows r0:r1, each finished as weights.

        Tiles are computed in a contiguous scratch buffer (a strided ``out`` view makes the
        small products ~1.6x slower), then copied into ``out`` (shape (r1 - r0, n_T)) if given.
        The yielded tile is overwritten by the next one.
        """
        a = self.A[r0:r1]
        rows = r1 - r0
        buf = np.empty((rows, self.ct))
        lo = np.empty((rows, self.ct))
        scratch = np.empty((rows, self.ct))
        neg_s = self.norm_s[r0:r1, None] * (-1.0 / self.scale)
        neg_t = self.norm_t * (-1.0 / self.scale)
        for jc, j0 in enumerate(range(0, self.n_t, self.ct)):
            B = self._operands[jc] if self.cached else self._operand(j0)
            w = B.shape[2]
            if w == self.ct:
                o, b, lt = scratch, buf, lo
            else:
                o, b, lt = (np.empty((rows, w)) for _ in range(3))
            np.matmul(a, B[0], out=o)
            for h in range(1, B.shape[0]):
                np.matmul(a, B[h], out=b)
                np.maximum(o, b, out=o)
            # o = max cos(theta_h)  ->  w = exp(-min(|R_S|, |R_T|) sin(theta*) / scale). Where
            # cos > _REFINE_COS (including rounding above 1, where sqrt gives NaN) the value is
            # replaced by the refined one below.
            fi, fj = np.nonzero(o > _REFINE_COS)
            np.multiply(o, o, out=o)
            np.subtract(1.0, o, out=o)
            with np.errstate(invalid="ignore"):
                np.sqrt(o, out=o)
            np.maximum(neg_s, neg_t[None, j0 : j0 + w], out=lt)  # -min(|R_S|, |R_T|) / scale
            np.multiply(o, lt, out=o)
            np.exp(o, out=o)
            if fi.size:
                d2 = _pair_sqdist_exact(self.gs.upper[r0 + fi], self.gt.upper[j0 + fj], self.table)
                o[fi, fj] = np.exp(-np.sqrt(d2) / self.scale)
            if out is not None:
                out[:, j0 : j0 + w] = o
            yield j0, o

    def _map(self, fn):
        """Yield fn(r0, r1) for the row groups, in order, computed by ``n_jobs`` threads."""
        groups = [(r0, min(self.n_s, r0 + self.cs)) for r0 in range(0, self.n_s, self.cs)]
        if self.n_jobs == 1 or len(groups) == 1:
            for g in groups:
                yield fn(*g)
            return
        with ThreadPoolExecutor(self.n_jobs) as pool:
            yield from pool.map(lambda g: fn(*g), groups)

    def dense(self) -> np.ndarray:
        """The full W, (n_S, n_T)."""
        W = np.empty((self.n_s, self.n_t))

        def run(r0, r1):
            for _ in self._tiles(r0, r1, W[r0:r1]):
                pass

        for _ in self._map(run):
            pass
        return W

    def top_q(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Column indices (sorted per row) and values of the q largest weights of each row."""
        idx = np.empty((self.n_s, q), dtype=np.int64)
        val = np.empty((self.n_s, q))

        def run(r0, r1):
            block = np.empty((r1 - r0, self.n_t))
            for _ in self._tiles(r0, r1, block):
                pass
            idx[r0:r1], val[r0:r1] = _top_q(block, q)

        for _ in self._map(run):
            pass
        return idx, val

    def stream(self, Xt: np.ndarray):
        """Row sums, column sums and W @ Xt, without storing W."""

        def run(r0, r1):
            rs = np.zeros(r1 - r0)
            cs = np.empty(self.n_t)
            wx = np.zeros((r1 - r0, Xt.shape[1]))
            for j0, o in self._tiles(r0, r1, None):
                rs += o.sum(axis=1)
                cs[j0 : j0 + o.shape[1]] = o.sum(axis=0)
                wx += o @ Xt[j0 : j0 + o.shape[1]]
            return r0, r1, rs, cs, wx

        g1 = np.empty(self.n_s)
        g4 = np.zeros(self.n_t)
        WX = np.empty((self.n_s, Xt.shape[1]))
        for r0, r1, rs, cs, wx in self._map(run):
            g1[r0:r1], WX[r0:r1] = rs, wx
            g4 += cs
        return g1, g4, WX


def _n_jobs(n_jobs) -> int:
    if n_jobs is None:
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not on Linux
            return max(1, os.cpu_count() or 1)
    if isinstance(n_jobs, bool) or not isinstance(n_jobs, (int, np.integer)) or n_jobs < 1:
        raise ValueError(f"n_jobs must be a positive integer or None, got {n_jobs!r}")
    return int(n_jobs)


def _cross_kernel(X_source, X_target, k, scale, n_jobs=None):
    k = _check_k(k)
    scale = _check_scale(scale)
    Xs = _check_points(X_source, k, "X_source")
    Xt = _check_points(X_target, k, "X_target")
    gs, gt = _geometry(Xs, k), _geometry(Xt, k)
    return Xs, Xt, gs, gt, _CrossKernel(gs, gt, k, scale, n_jobs)


def _check_q(top_q) -> int:
    if isinstance(top_q, bool) or not isinstance(top_q, (int, np.integer)) or top_q < 1:
        raise ValueError(f"top_q must be a positive integer, got {top_q!r}")
    return int(top_q)


def _top_q(block: np.ndarray, q: int) -> tuple[np.ndarray, np.ndarray]:
    """Column indices (sorted) and values of the q largest entries of each row."""
    if q >= block.shape[1]:
        idx = np.broadcast_to(np.arange(block.shape[1]), block.shape)
    else:
        idx = np.sort(np.argpartition(-block, q - 1, axis=1)[:, :q], axis=1)
    return idx, np.take_along_axis(block, idx, axis=1)


def _csr(idx: np.ndarray, val: np.ndarray, n_t: int) -> sp.csr_matrix:
    n_s, q = idx.shape
    indptr = np.arange(0, n_s * q + 1, q, dtype=np.int64)
    return sp.csr_matrix((val.ravel(), idx.ravel(), indptr), shape=(n_s, n_t))


def cross_domain_similarity(
    X_source, X_target, k: int, *, scale: float = 1.0, top_q: int | None = None, n_jobs: int | None = None
):
    """Cross-domain similarity W of Eq. 4, exact, computed tile by tile.

    w_ij = exp(-dist(R_i^S, R_j^T) / scale), dist the minimum over the k! neighbour orderings
    (the point itself stays first) and both scaling directions (gamma1, gamma2) of the
    Frobenius distance. Uses the closed form described in :class:`_CrossKernel` (float64
    matrix products and a max over the orderings); it agrees with
    :func:`cross_domain_similarity_reference` to ~1e-13 for neighbourhoods of size ~1.

    Parameters
    ----------
    X_source, X_target : array_like, shapes (n_S, m_S), (n_T, m_T)
        Points of the two domains (rows); the dimensions may differ.
    k : int
        Neighbours per point (1 <= k <= 8; the cost grows with k!).
    scale : float, default 1.0
        Distance scale of the weights; the paper uses 1. dist is in the units of the features
        (it is min(|R_S|, |R_T|) sin(theta)), so choose ``scale`` well below the typical dist,
        or nearly every weight is close to 1 and the matches drown in the background.
    top_q : int, optional
        Keep only the q strongest matches of each source point and return a CSR matrix
        (n_S x n_T, n_S*q entries). Use it when W itself must be kept for large sets
        (a dense 20000 x 20000 W is 3.2 GB). It takes as long as the dense W (every pair is
        still evaluated); :func:`align` never needs the dense W in memory (it streams it).
    n_jobs : int, optional
        Worker threads; default: the CPUs this process may run on.

    Returns
    -------
    ndarray (n_S, n_T) or scipy.sparse.csr_matrix
    """
    Xs, Xt, gs, gt, kern = _cross_kernel(X_source, X_target, k, scale, n_jobs)
    if top_q is None:
        return kern.dense()
    q = min(_check_q(top_q), kern.n_t)
    return _csr(*kern.top_q(q), kern.n_t)


# --------------------------------------------------------------------------- W_S, W_T


GRAPHS = ("heat", "geometry")


def _within_graph(X: np.ndarray, geo: _Geometry, k: int, method: str, scale: float) -> sp.csr_matrix:
    n = X.shape[0]
    nb = geo.neighbours
    rows = np.repeat(np.arange(n), nb.shape[1])
    cols = nb.ravel()
    # Symmetrise on the union of the k-NN relations (i ~ j if either is among the other's k-NN).
    keys = np.unique(np.minimum(rows, cols) * n + np.maximum(rows, cols))
    i, j = keys // n, keys % n
    keep = i != j  # duplicates may list each other; a self-loop does not change a Laplacian
    i, j = i[keep], j[keep]
    if method == "heat":
        sq = np.einsum("bm,bm->b", X[i] - X[j], X[i] - X[j])
        knn_d = np.sqrt(np.einsum("bm,bm->b", X[rows] - X[cols], X[rows] - X[cols]))
        positive = knn_d[knn_d > 0]
        sigma = float(np.median(positive)) if positive.size else 1.0
        w = np.exp(-sq / sigma**2)
    elif method == "geometry":
        d2 = _pair_sqdist_exact(geo.upper[i], geo.upper[j], _orderings(k))
        w = np.exp(-np.sqrt(d2) / scale)
    else:
        raise ValueError(f"graph must be one of {GRAPHS}, got {method!r}")
    G = sp.coo_matrix((np.concatenate([w, w]), (np.concatenate([i, j]), np.concatenate([j, i]))), shape=(n, n))
    return G.tocsr()


def within_domain_graph(X, k: int, *, method: str = "heat", scale: float = 1.0) -> sp.csr_matrix:
    """Within-domain similarity graph W_S or W_T (sparse, symmetric, zero diagonal).

    Both are restricted to k-NN pairs (the union of the k-NN relations), so the graph has at
    most n*k edges.

    ``"heat"`` (default): heat kernel w_ij = exp(-|x_i - x_j|^2 / sigma^2), sigma the median
    non-zero k-NN distance of the domain (so the graph does not depend on the domain's units).
    ``"geometry"``: the paper's "computed similar to W": w_ij = exp(-dist(R_i, R_j) / scale)
    with dist of Eq. 4, comparing the local geometries of two neighbouring points.

    Why heat is the default: measured with ``benchmarks/bench_uma.py --compare-graphs``
    (a 3-D curved sheet of 400 points against a rotated, 1.7x scaled, shifted, shuffled copy
    in 5-D; k=5, mu=1, d=3; 5 seeds), the relative error of chi_S was, heat vs geometry:
    median 2.1e-4 vs 7.1e-4 (worst 3.6e-4 vs 1.0e-2) with scale=0.01, and 6.3e-5 vs 4.5e-4
    (worst 7.4e-5 vs 6.4e-4) with top_q=1; building the graph took ~2 ms vs ~140 ms (the
    geometry graph searches k! orderings per edge). Heat weights fall with distance, so its
    Laplacian keeps near points near; geometry weights measure shape similarity, not
    proximity, and depend on the domain's units.

    Parameters
    ----------
    X : array_like, shape (n, m)
    k : int
    method : {"heat", "geometry"}
    scale : float, default 1.0
        Distance scale of the ``"geometry"`` weights (ignored by ``"heat"``).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (n, n)
    """
    k = _check_k(k)
    if method not in GRAPHS:
        raise ValueError(f"method must be one of {GRAPHS}, got {method!r}")
    X = _check_points(X, k, "X")
    return _within_graph(X, _geometry(X, k), k, method, _check_scale(scale))


# --------------------------------------------------------------------------- Eq. 5-7


def _sign_flip(vectors: np.ndarray) -> np.ndarray:
    """Make the largest-|.| entry of each column positive (first one on ties), like svd_flip."""
    rows = np.argmax(np.abs(vectors), axis=0)
    signs = np.sign(vectors[rows, np.arange(vectors.shape[1])])
    signs[signs == 0] = 1.0
    return vectors * signs


def _regularise(B: np.ndarray, reg: float) -> tuple[np.ndarray, float]:
    """Add reg * trace/dim * I to a PSD block when it is singular or ill-conditioned."""
    ev = np.linalg.eigvalsh(B)
    top = max(float(ev[-1]), 0.0)
    if top == 0.0:
        return B + reg * np.eye(B.shape[0]), reg
    if ev[0] > 1e-12 * top:
        return B, 0.0
    eps = reg * float(np.trace(B)) / B.shape[0]
    return B + eps * np.eye(B.shape[0]), eps


def _positive(value, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a positive number, got {value!r}") from None
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name} must be a positive finite number, got {value!r}")
    return v


def _check_d(d, m_s: int, m_t: int) -> int:
    if d is None:
        d = min(m_s, m_t)
    if isinstance(d, bool) or not isinstance(d, (int, np.integer)) or d < 1:
        raise ValueError(f"d must be a positive integer, got {d!r}")
    if d > min(m_s, m_t):
        raise ValueError(f"d = {d} exceeds min(m_S, m_T) = min({m_s}, {m_t}) = {min(m_s, m_t)}")
    return int(d)


def _cross_term(Xs, Xt, gs, gt, k, scale, top_q, n_jobs):
    """Eq. 5's cross term: Γ1 (row sums of W), Γ4 (column sums) and X_Sᵀ W X_T. The exact dense W
    is streamed tile by tile and never stored; ``top_q`` keeps q matches per source point."""
    kern = _CrossKernel(gs, gt, k, scale, n_jobs)
    if top_q is None:
        g1, g4, WX = kern.stream(Xt)
        return g1, g4, Xs.T @ WX
    Wq = _csr(*kern.top_q(min(_check_q(top_q), Xt.shape[0])), Xt.shape[0])
    return np.asarray(Wq.sum(axis=1)).ravel(), np.asarray(Wq.sum(axis=0)).ravel(), Xs.T @ (Wq @ Xt)


def _joint_problem(Xs, Xt, Ws, Wt, g1, g4, cross, mu, constraint, reg):
    """Z L Zᵀ (Eq. 5) and Z D Zᵀ (Eq. 6) of the generalized eigenproblem, in feature space.

    Returns A, B (regularised), the unregularised diagonal blocks of B, and the ridges used.
    """
    ds, dt = np.asarray(Ws.sum(axis=1)).ravel(), np.asarray(Wt.sum(axis=1)).ravel()
    # X^T L X for L = diag(deg) - W, plus the mu*Gamma diagonal terms of Eq. 5.
    A_ss = (Xs * (ds + mu * g1)[:, None]).T @ Xs - Xs.T @ (Ws @ Xs)
    A_tt = (Xt * (dt + mu * g4)[:, None]).T @ Xt - Xt.T @ (Wt @ Xt)
    A = np.block([[A_ss, -mu * cross], [-mu * cross.T, A_tt]])
    A = 0.5 * (A + A.T)
    # D of Eq. 6: the within-domain degrees; "joint" adds the cross degrees mu*Gamma.
    cs_, ct_ = (mu * g1, mu * g4) if constraint == "joint" else (0.0, 0.0)
    B_data_s = (Xs * (ds + cs_)[:, None]).T @ Xs
    B_data_t = (Xt * (dt + ct_)[:, None]).T @ Xt
    B_ss, reg_s = _regularise(B_data_s, reg)
    B_tt, reg_t = _regularise(B_data_t, reg)
    B = scipy.linalg.block_diag(0.5 * (B_ss + B_ss.T), 0.5 * (B_tt + B_tt.T))
    return A, B, scipy.linalg.block_diag(B_data_s, B_data_t), (reg_s, reg_t)


def _embedding_vectors(Xs, Xt, zeta, B_data, d: int):
    """The d smallest non-trivial eigenvectors (see :func:`align`'s Notes) and the trivial mask.

    Trivial: the embedding is constant over all points, or it is ~0 and the B-normalisation of
    zeta comes from the ridge alone (a direction the data do not span).
    """
    m_s = Xs.shape[1]
    emb = np.concatenate([Xs @ zeta[:m_s], Xt @ zeta[m_s:]], axis=0)
    energy = np.einsum("ij,ij->j", zeta, B_data @ zeta)
    trivial = emb.std(axis=0) <= 1e-9 * np.sqrt(np.mean(emb**2, axis=0))
    trivial |= energy <= 1e-6
    keep = np.flatnonzero(~trivial)
    if keep.size < d:
        raise ValueError(
            f"d = {d} but only {keep.size} non-trivial eigenvectors exist "
            f"({int(trivial.sum())} of {zeta.shape[1]} give a constant embedding)"
        )
    return keep[:d], trivial


def align(
    X_source,
    X_target,
    *,
    k: int = 5,
    mu: float = 1.0,
    d: int | None = None,
    scale: float = 1.0,
    graph: str = "heat",
    top_q: int | None = None,
    constraint: str = "within",
    center: bool = True,
    reg: float = 1e-8,
    source_domain: str = "source",
    target_domain: str = "target",
    feature_map: str = "identity",
    n_jobs: int | None = None,
) -> InterStateMapping:
    """Align two state-feature sets without correspondences and return chi_S (Eq. 4-7).

    Parameters
    ----------
    X_source : array_like, shape (n_S, m_S)
        Source feature vectors Phi^(S)(s), one per row (the paper's X^(S) transposed).
    X_target : array_like, shape (n_T, m_T)
        Target feature vectors, one per row; m_T may differ from m_S.
    k : int, default 5
        Neighbours of the local geometry R (Eq. 4) and of the within-domain graphs.
    mu : float, default 1.0
        Weight of the cross-domain term of the joint Laplacian (Eq. 5).
    d : int, optional
        Latent dimension; default min(m_S, m_T), which it must not exceed.
    scale : float, default 1.0
        Distance scale of W, w_ij = exp(-dist_ij / scale) (the paper's 1). See Notes: with
        the dense W it must be well below the typical dist, or use ``top_q``.
    graph : {"heat", "geometry"}
        Within-domain graphs W_S, W_T; :func:`within_domain_graph` says why heat is default.
    top_q : int, optional
        Keep only the q strongest cross matches of each source point (sparse W). Default:
        the exact dense W of Eq. 4, streamed tile by tile and never stored.
    constraint : {"within", "joint"}
        D of Eq. 6: "within" (the paper) uses the within-domain degrees D_S, D_T; "joint"
        adds the cross degrees mu*Gamma1, mu*Gamma4 (the degree matrix of the joint graph).
    center : bool, default True
        Subtract each domain's mean first. The mapping is then affine,
        y = mean_T + chi_S (x - mean_S), so domains at different offsets align, and a
        constant feature drops out (it would give a trivial eigenvector). False: the paper's
        linear map on the raw features.
    reg : float, default 1e-8
        A block of Z D Z^T that is singular or has condition number above 1e12 (constant or
        collinear features) gets reg * trace(block)/dim * I added; reported in the metadata.
    source_domain, target_domain, feature_map : str
        Names stored in the mapping's metadata.
    n_jobs : int, optional
        Worker threads of the W computation; default: the CPUs this process may use.

    Returns
    -------
    InterStateMapping
        chi_S (m_T x m_S), chi_S^+ (m_S x m_T), alpha_S (m_S x d), alpha_T (m_T x d), the
        offsets, and metadata (dims, k, mu, d, Procrustes scores, eigenvalues, timings).

    Notes
    -----
    Every source-target pair has a weight in the dense W, and dist is in feature units
    (min(|R_S|, |R_T|) sin(theta)). When dist/scale is small for most pairs, W is nearly
    uniform; its row sums then swamp the true matches and the alignment fails. On a rotated,
    scaled copy (see ``benchmarks/bench_uma.py --compare-graphs``) the paper's scale = 1 gave
    a relative error of ~3e2, scale = 0.01 gave 2e-4, and top_q = 1 (scale 1) gave 6e-5.

    Z L Z^T and Z D Z^T are (m_S + m_T)^2 and are assembled from sparse and streamed products
    (X_S^T W X_T accumulates tile by tile); the joint Laplacian of all points is never formed.
    The generalized problem is solved with :func:`scipy.linalg.eigh`.

    Trivial eigenvectors: a zeta whose embedding Z^T zeta is constant over all points (spread
    below 1e-9 of its size), or whose B-normalisation comes from the ridge alone
    (zeta^T Z D Z^T zeta <= 1e-6 before regularisation: a direction the data do not span),
    carries no geometry and has lambda ~ 0. It arises from a bias feature in both domains
    (without centring), or from feature directions on which a domain does not vary. Such
    eigenvectors are skipped; the d smallest of the rest are used.

    Signs: each eigenvector is flipped so that its largest-|.| entry is positive (first on
    ties), as scikit-learn's svd_flip. chi_S and chi_S^+ do not depend on the signs; alpha_S
    and alpha_T do and are therefore identical across runs.
    """
    t_start = time.perf_counter()
    k, scale, mu, reg = _check_k(k), _check_scale(scale), _positive(mu, "mu"), _positive(reg, "reg")
    if graph not in GRAPHS:
        raise ValueError(f"graph must be one of {GRAPHS}, got {graph!r}")
    if constraint not in ("within", "joint"):
        raise ValueError(f"constraint must be 'within' or 'joint', got {constraint!r}")
    Xs_raw = _check_points(X_source, k, "X_source")
    Xt_raw = _check_points(X_target, k, "X_target")
    (n_s, m_s), (n_t, m_t) = Xs_raw.shape, Xt_raw.shape
    d = _check_d(d, m_s, m_t)
    off_s = Xs_raw.mean(axis=0) if center else np.zeros(m_s)
    off_t = Xt_raw.mean(axis=0) if center else np.zeros(m_t)
    Xs, Xt = Xs_raw - off_s, Xt_raw - off_t
    timings = {}

    t0 = time.perf_counter()
    gs, gt = _geometry(Xs, k), _geometry(Xt, k)
    timings["geometry_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    g1, g4, cross = _cross_term(Xs, Xt, gs, gt, k, scale, top_q, n_jobs)
    timings["w_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    Ws, Wt = _within_graph(Xs, gs, k, graph, scale), _within_graph(Xt, gt, k, graph, scale)
    timings["graph_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    A, B, B_data, (reg_s, reg_t) = _joint_problem(Xs, Xt, Ws, Wt, g1, g4, cross, mu, constraint, reg)
    lam, zeta = scipy.linalg.eigh(A, B)
    sel, trivial = _embedding_vectors(Xs, Xt, zeta, B_data, d)
    Z = _sign_flip(zeta[:, sel])
    alpha_s, alpha_t = Z[:m_s].copy(), Z[m_s:].copy()
    chi_s = np.linalg.pinv(alpha_t.T) @ alpha_s.T
    chi_s_pinv = np.linalg.pinv(alpha_s.T) @ alpha_t.T
    timings["eigen_seconds"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    p_s = local_procrustes(Xs, Xs @ alpha_s, neighbours=gs.neighbours, scaling=True)
    p_t = local_procrustes(Xt, Xt @ alpha_t, neighbours=gt.neighbours, scaling=True)
    timings["procrustes_seconds"] = time.perf_counter() - t0
    timings["align_seconds"] = time.perf_counter() - t_start

    pooled = np.concatenate([p_s, p_t])
    pooled = pooled[np.isfinite(pooled)]
    metadata = {
        "source_domain": str(source_domain), "target_domain": str(target_domain),
        "source_dim": m_s, "target_dim": m_t, "n_source": n_s, "n_target": n_t,
        "k": k, "mu": mu, "d": d, "scale": scale, "graph": graph,
        "top_q": None if top_q is None else int(top_q), "constraint": constraint, "center": bool(center),
        "feature_map": str(feature_map),
        "procrustes": float(pooled.mean()) if pooled.size else float("nan"),
        "procrustes_source": float(np.nanmean(p_s)) if np.isfinite(p_s).any() else float("nan"),
        "procrustes_target": float(np.nanmean(p_t)) if np.isfinite(p_t).any() else float("nan"),
        "eigenvalues": [float(v) for v in lam[sel]],
        "n_trivial": int(trivial[: sel[-1] + 1].sum()),
        "alpha_rank": [int(np.linalg.matrix_rank(alpha_s)), int(np.linalg.matrix_rank(alpha_t))],
        "reg_source": reg_s, "reg_target": reg_t, "timings": timings,
    }
    return InterStateMapping(
        chi_s, chi_s_pinv, alpha_s, alpha_t, source_offset=off_s, target_offset=off_t, metadata=metadata
    )
