"""Quality measures of an alignment and of a transfer. A plain module of functions.

Alignment: the local Procrustes measure (Goldberg & Ritov). Transfer: learning-curve statistics —
jumpstart (a difference of means with its interval), area under the curve, gap closed, 95%
Student-t confidence intervals. Curves are average rewards (Eq. 1, negative costs here), one row
per seed, column 0 being the policy before any target policy-gradient update.
"""

from __future__ import annotations

import numpy as np
from scipy import stats
from scipy.spatial import cKDTree

__all__ = ["local_procrustes", "procrustes_measure", "t_interval", "mean_ci", "auc", "auc_ratio", "gap_closed",
           "success", "log_cost_ratio", "episodes_to_threshold", "paired_ci", "realised_fraction", "scalar_distance",
           "cross_domain_procrustes", "FallCounter", "best_reaching", "rank_candidates", "SUCCESS_TOLERANCE",
           "judged_states"]


def _points(X, name: str) -> np.ndarray:
    arr = np.asarray(X, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D array (n_points, dim), got shape {np.shape(X)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    return arr


def local_procrustes(X, Y, k: int | None = None, *, neighbours=None, scaling: bool = False) -> np.ndarray:
    """Per-point local Procrustes distance of an embedding (Goldberg & Ritov 2009).

    For point i let X_i be the (k+1) x D matrix of x_i and its k nearest neighbours in the
    original space X, Y_i the same points in the embedding, H = I - 11^T/(k+1). Then

        G(X_i, Y_i) = min_{A, b} |X_i - Y_i A - 1 b^T|_F^2,  A (d x D) with A A^T = I_d,
                    = |H X_i|^2 + |H Y_i|^2 - 2 |(H Y_i)^T H X_i|_*     (* = nuclear norm),

    and the value for point i is G(X_i, Y_i) / |H X_i|_F^2: 0 when the neighbourhood is
    embedded isometrically (rotation + translation), growing with local distortion.
    ``scaling=True`` also minimises over a global factor c > 0 of Y_i A (the conformal
    variant, G_S = |H X_i|^2 - |(H Y_i)^T H X_i|_*^2 / |H Y_i|^2, in [0, 1]); use it for
    embeddings whose scale is arbitrary, such as the UMA embedding X alpha.

    Parameters
    ----------
    X : array_like, shape (n, D)
        Original points.
    Y : array_like, shape (n, d)
        Their embedding, row i of Y the image of row i of X; d <= D.
    k : int, optional
        Neighbours per point; required unless ``neighbours`` is given.
    neighbours : array_like of int, shape (n, k), optional
        Precomputed neighbours of each point in X (excluding the point itself).
    scaling : bool, default False

    Returns
    -------
    ndarray, shape (n,)
        The normalised distance per point; NaN where |H X_i| = 0 (all k+1 points coincide).
    """
    X = _points(X, "X")
    Y = _points(Y, "Y")
    n, D = X.shape
    if Y.shape[0] != n:
        raise ValueError(f"X and Y must have the same number of points, got {n} and {Y.shape[0]}")
    if Y.shape[1] > D:
        raise ValueError(f"embedding dimension d = {Y.shape[1]} exceeds the original dimension D = {D}")
    if neighbours is None:
        if k is None or isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k < n:
            raise ValueError(f"k must be an integer in [1, n-1] = [1, {n - 1}], got {k!r}")
        _, nb = cKDTree(X).query(X, k=int(k) + 1)
        nb = np.asarray(nb).reshape(n, -1)
        order = np.argsort(nb == np.arange(n)[:, None], axis=1, kind="stable")
        nb = np.take_along_axis(nb, order, axis=1)[:, : int(k)]
    else:
        nb = np.asarray(neighbours, dtype=np.intp)
        if nb.ndim != 2 or nb.shape[0] != n:
            raise ValueError(f"neighbours must have shape (n, k) = ({n}, k), got {nb.shape}")
    idx = np.concatenate([np.arange(n)[:, None], nb], axis=1)
    out = np.empty(n)
    step = 8192
    for i0 in range(0, n, step):
        Xi = X[idx[i0 : i0 + step]]
        Yi = Y[idx[i0 : i0 + step]]
        Xi = Xi - Xi.mean(axis=1, keepdims=True)
        Yi = Yi - Yi.mean(axis=1, keepdims=True)
        xx = np.einsum("bij,bij->b", Xi, Xi)
        yy = np.einsum("bij,bij->b", Yi, Yi)
        nuc = np.linalg.svd(np.einsum("bid,biD->bdD", Yi, Xi), compute_uv=False).sum(axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            if scaling:
                g = xx - np.where(yy > 0, nuc**2 / yy, 0.0)
            else:
                g = xx + yy - 2.0 * nuc
            val = np.maximum(g, 0.0) / xx
        val[xx == 0] = np.nan
        out[i0 : i0 + step] = val
    return out


def procrustes_measure(X, Y, k: int, *, scaling: bool = False) -> float:
    """Procrustes measure R(X, Y) of Goldberg & Ritov (2009): the mean of :func:`local_procrustes`.

    R(X, Y) = (1/n) sum_i G(X_i, Y_i) / |H X_i|_F^2 over the points whose neighbourhood does not
    collapse to one point. 0 for an isometric embedding; smaller is better.

    Parameters
    ----------
    X : array_like, shape (n, D)
    Y : array_like, shape (n, d)
    k : int
    scaling : bool, default False
        Allow a global scale per neighbourhood (conformal variant).

    Returns
    -------
    float
    """
    vals = local_procrustes(X, Y, k, scaling=scaling)
    vals = vals[np.isfinite(vals)]
    if vals.size == 0:
        raise ValueError("every neighbourhood of X collapses to a single point; the measure is undefined")
    return float(vals.mean())


# ------------------------------------------------------------------------ learning curves


def t_interval(values, axis: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Mean along ``axis`` and the half-width of its 95% Student-t interval (NaN for one value)."""
    v = np.asarray(values, dtype=np.float64)
    n = v.shape[axis]
    mean = v.mean(axis=axis)
    if n < 2:
        return mean, np.full_like(mean, np.nan)
    return mean, stats.t.ppf(0.975, n - 1) * v.std(axis=axis, ddof=1) / np.sqrt(n)


def mean_ci(values) -> dict:
    """``{"mean", "ci95", "median", "n"}`` of all values; ci95 is the half-width of the t interval."""
    v = np.asarray(values, dtype=np.float64).ravel()
    mean, half = t_interval(v)
    return {"mean": float(mean), "ci95": float(half), "median": float(np.median(v)), "n": int(v.size)}


def auc(curves) -> np.ndarray:
    """Area under each learning curve by the trapezoid rule, per iteration (so: a mean return)."""
    c = np.atleast_2d(np.asarray(curves, dtype=np.float64))
    if c.shape[1] < 2:
        return c[:, 0].copy()
    return np.trapezoid(c, axis=1) / (c.shape[1] - 1)


def auc_ratio(transfer, baseline) -> float:
    """Baseline's mean cost over the curve divided by the transfer's (returns are −cost).

    > 1 means the transfer-initialised learner accumulated less cost; computed from the seed
    means of the areas.
    """
    a_t = float(np.mean(auc(transfer)))
    a_b = float(np.mean(auc(baseline)))
    if a_t == 0:
        return float("inf")
    return a_b / a_t


def gap_closed(j_transfer0, j_random0, j_star) -> np.ndarray:
    """``(J_tr(0) − J_rand(0)) / (J* − J_rand(0))`` per seed: 1 = transfer starts at the optimum."""
    jt, jr, js = (np.asarray(x, dtype=np.float64) for x in (j_transfer0, j_random0, j_star))
    return (jt - jr) / (js - jr)


# ----------------------------------------------------------------------------- is the task solved

def judged_states(rollouts) -> np.ndarray:
    """The states a rollout is judged on (success, falls): its true states where it has them
    (``rollouts.true_states``, a task with sensor noise), else the states returned.

    A robot falls when its true state leaves the safe box, not when a noisy reading does; the
    rewards stay those of the observed states (what the learners see).
    """
    true = getattr(rollouts, "true_states", None)
    return rollouts.states if true is None else true


def success(system, states) -> np.ndarray:
    """Per trajectory: it never leaves the safe box and ends inside the start region.

    ``states`` (n, H+1, m) of deterministic rollouts of a policy, or the
    :class:`~maxdt_ros.core.pg.Rollouts` themselves: then they are judged on
    :func:`judged_states` (the true states under sensor noise). The start region is
    ``goal ± start_spread``; the safe box ``goal ± SAFE_FACTOR · start_spread`` (see
    :func:`maxdt_ros.core.pg.safe_box`). A policy that stabilises the target passes both.
    """
    from .pg import left_box

    if hasattr(states, "states"):
        states = judged_states(states)
    s = np.asarray(states, dtype=np.float64)
    inside_start = np.all(np.abs(s[:, -1] - system.goal) <= np.asarray(system.start_spread) + 1e-12, axis=-1)
    return inside_start & ~left_box(system, s)[:, -1]


def log_cost_ratio(j, j_star) -> np.ndarray:
    """log₁₀(J / J*) of average rewards J (negative costs): 0 is optimal, 1 is ten times the cost."""
    j = np.asarray(j, dtype=np.float64)
    j_star = np.asarray(j_star, dtype=np.float64)
    if np.any(j_star >= 0):
        raise ValueError(f"log_cost_ratio: J* must be < 0 (a cost), got {j_star}")
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.log10(np.maximum(j / j_star, 1e-300))


def episodes_to_threshold(episodes, curve, threshold) -> tuple[float, bool]:
    """The first target-episode count at which ``curve`` reaches ``threshold`` (J ≥ threshold).

    Returns (episodes, reached); a curve that never reaches it is censored at its last episode
    count (the budget), with ``reached`` False.
    """
    x = np.asarray(episodes, dtype=np.float64)
    y = np.asarray(curve, dtype=np.float64)
    if x.shape != y.shape or x.size == 0:
        raise ValueError(f"episodes and curve must have the same non-empty shape, got {x.shape} and {y.shape}")
    hit = np.nonzero(y >= threshold)[0]
    if hit.size:
        return float(x[hit[0]]), True
    return float(x[-1]), False


def paired_ci(a, b) -> dict:
    """``a − b`` paired per seed: ``{"mean", "ci95", "median", "n"}`` (NaN pairs dropped)."""
    d = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return mean_ci(d[np.isfinite(d)])


def realised_fraction(j_map, j_control, j_oracle) -> np.ndarray:
    """Per seed: (J_map − J_control) / (J_oracle − J_control), the fraction of the oracle's
    advantage over the control that a mapping realises (NaN where the oracle has none)."""
    jm, jc, jo = (np.asarray(x, dtype=np.float64) for x in (j_map, j_control, j_oracle))
    gain = jo - jc
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(gain > 0, (jm - jc) / np.where(gain > 0, gain, 1.0), np.nan)


def scalar_distance(chi, reference) -> float:
    """min_c ‖c·χ − χ_ref‖_F / ‖χ_ref‖_F: 0 when χ is the reference up to scale (and sign), ≤ 1."""
    a = np.asarray(chi, dtype=np.float64).ravel()
    b = np.asarray(reference, dtype=np.float64).ravel()
    nb = np.linalg.norm(b)
    if nb == 0:
        raise ValueError("scalar_distance: the reference is zero")
    na2 = a @ a
    c = (a @ b) / na2 if na2 > 0 else 0.0
    return float(np.linalg.norm(c * a - b) / nb)


def cross_domain_procrustes(mapping, reference, source_points) -> float:
    """How far χ_S puts the source points from where the reference mapping puts them.

    min_c ‖c·χ(X) − χ_ref(X)‖²_F / ‖χ_ref(X)‖²_F over the source points X (n, m_S), in the
    target's coordinates: 0 when both mappings agree up to scale on the data, 1 when χ(X) is
    orthogonal to the reference image (or zero). Unlike the within-domain Procrustes score of
    the embedding, it sees a mapping that sends the source to the wrong target coordinates.
    """
    X = _points(source_points, "source_points")
    return scalar_distance(mapping.to_target(X) - mapping.target_offset, reference.to_target(X) - reference.target_offset) ** 2


# ----------------------------------------------------------------------------- falls and censoring

class FallCounter:
    """A target environment that counts, in order, the episodes rolled out on it and which of them
    left the safe box (the failure condition of :func:`success`: :func:`~maxdt_ros.core.pg.left_box`).

    Every ``reset`` starts a batch of episodes; the rows equal to ``eval_starts`` (a whole batch, or
    the deterministic tail :func:`~maxdt_ros.core.pg.rollout_with_eval` appends) are evaluations,
    not episodes spent, and are not counted. Everything else is passed through unchanged (the
    states returned are the wrapped environment's), so a row's numbers do not change. A fall is
    judged on the wrapped environment's ``true_states`` where it offers them (sensor noise: a
    noisy reading outside the box is no fall), else on the states returned.
    """

    def __init__(self, env, eval_starts=None) -> None:
        from .pg import safe_box

        self.env = env
        self.system = env.system
        self._eval = None if eval_starts is None else np.asarray(eval_starts, dtype=np.float64)
        self._box = safe_box(env.system)
        self._goal = np.asarray(env.system.goal, dtype=np.float64)
        self._live: np.ndarray | None = None  # the current batch's spent rows: left the box yet?
        self._done: list[np.ndarray] = []

    def __getattr__(self, name):  # env_steps, recover, send/receive, ... of the wrapped environment
        return getattr(self.__dict__["env"], name)

    def _close_batch(self) -> None:
        if self._live is not None and self._live.size:
            self._done.append(self._live)
        self._live = None

    def _out(self, observed) -> np.ndarray:
        true = getattr(self.env, "true_states", None)
        s = np.asarray(observed if true is None else true)
        return np.any(np.abs(s[: self._live.size] - self._goal) > self._box, axis=-1)

    def reset(self, initial_states):
        self._close_batch()
        s0 = np.asarray(initial_states, dtype=np.float64)
        n = s0.shape[0]
        e = self._eval
        if e is not None and n >= e.shape[0] and s0.shape[1:] == e.shape[1:] and np.array_equal(s0[n - e.shape[0]:], e):
            n -= e.shape[0]
        out = self.env.reset(initial_states)
        self._live = np.zeros(n, dtype=bool)
        self._live |= self._out(out)
        return out

    def step(self, actions):
        out = self.env.step(actions)
        if self._live is not None and self._live.size:
            self._live |= self._out(out)
        return out

    def falls(self) -> np.ndarray:
        """(episodes,) bool, in the order rolled out: which spent episodes left the safe box."""
        parts = self._done + ([self._live] if self._live is not None and self._live.size else [])
        return np.concatenate(parts) if parts else np.zeros(0, dtype=bool)

    def summary(self, first: int) -> dict:
        """``{to_first, total, episodes}``: falls among the first ``first`` episodes (those spent before
        the first policy), falls in all of them, and how many episodes were counted."""
        f = self.falls()
        return {"to_first": int(f[:first].sum()), "total": int(f.sum()), "episodes": int(f.size)}


#: success rates within this of each other are equal to the selection (evaluation noise: the m
#: line-3 starts are ~20 episodes, so one episode is 0.05)
SUCCESS_TOLERANCE = 0.1


def rank_candidates(entries: dict, tolerance: float = SUCCESS_TOLERANCE):
    """The best of ``{name: (return J, success rate)}``: the highest success, where rates within
    ``tolerance`` of the best count as equal, then the highest J among those. A candidate that keeps
    the system in the box more often wins over a cheaper one that falls, and evaluation noise in the
    success rate does not override a clear cost difference. Ties keep the earlier entry."""
    items = [(k, float(j), float(s)) for k, (j, s) in entries.items()]
    top = max(s for _, _, s in items)
    ok = [(k, j) for k, j, s in items if s >= top - tolerance]
    best = ok[0]
    for k, j in ok[1:]:
        if j > best[1]:
            best = (k, j)
    return best[0]


def best_reaching(e2x: dict, reached: dict) -> tuple[np.ndarray, np.ndarray, list]:
    """Per seed, the row of ``e2x`` (row -> per-seed episodes to the threshold, censored at the budget
    where not reached) that reached soonest among those that reached (``reached``: row -> per-seed
    bool). Where none reached, the value is the largest budget of the rows (any reaching row
    would need more: the saving against it is a lower bound) and the row is None.

    Returns (episodes, reached, row names) per seed.
    """
    rows = list(e2x)
    if not rows:
        raise ValueError("best_reaching: no rows")
    E = np.array([np.asarray(e2x[r], dtype=np.float64) for r in rows])
    R = np.array([np.asarray(reached[r], dtype=bool) for r in rows])
    out, ok, names = np.empty(E.shape[1]), R.any(axis=0), []
    for i in range(E.shape[1]):
        if ok[i]:
            j = min((j for j in range(len(rows)) if R[j, i]), key=lambda j: E[j, i])
            out[i], name = E[j, i], rows[j]
        else:
            out[i], name = E[:, i].max(), None
        names.append(name)
    return out, ok, names
