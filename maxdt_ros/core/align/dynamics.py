"""Dynamics-consistent alignment from (s, a, s′): χ_S from linear models fitted to each domain's traces.

Each domain's traces give ``ds/dt ≈ F s + G a + b`` by least squares (:func:`._linear.fit_dynamics`).
Two criteria for χ (m_T × m_S), both quadratic in vec χ, in coordinates whitened by each
domain's trace-state standard deviations (so that no unit dominates):

``intertwine`` (same domain)
    χ F_S = F_T χ and χ G_S = G_T C for some action map C: the source's open-loop dynamics seen
    through χ are the target's. C is eliminated in closed form (C = G_T⁺ χ G_S), leaving
    ``‖χ F_S − F_T χ‖² + ‖(I − Π_T) χ G_S‖²`` with Π_T the projector on range G_T; χ is its
    smallest eigenvector under ‖χ‖_F = 1 (which excludes χ = 0; C is reported in the metadata).
    Needs the source and the target to share eigen-structure: a stable oscillator has no
    intertwiner with an unstable pole, so across domains it fails. A system with symmetries has
    many intertwiners (the quadrotor's three decoupled attitude axes: any invertible mixing of the
    axes, about nine near-null eigenvalues), and the smallest eigenvector is then an arbitrary,
    often near-singular mixture of them (measured: χ with singular values from 36 to 0.3) whose
    χ⁺ sends the target's starts far outside the source's region. ``select="isometry"`` (the
    default here) picks among them the one closest to an isometry in the tasks' own units: χ in
    start-spread units and the action map C in action-limit units (:func:`_nearest_isometry`);
    ``select="residual"`` is the smallest eigenvector. Range G_T and G_T⁺ leave out input directions
    the fitted G_T maps with under :data:`G_RCOND` of its largest gain (``g_rcond``): the quadrotor's
    four rotors torque three axes, and the fitted fourth (collective) direction is noise, which
    would otherwise let χ send the source's rates into target directions no rotor moves. The metadata
    hands π*_S over: ``action_map`` C = G_T⁺ χ G_S of the returned χ (a_T = C a_S), the fitted
    ``target_model`` and ``source_model`` (F, G, b, raw units); see :func:`_maps_of`.

``feasible`` (across domains)
    The reflected trajectories y = χ x(t) of π*_S's closed loop ẋ = F_S^cl x must be ones the
    target can follow: ẏ − F_T y = (χ F_S^cl − F_T χ) x must lie in range G_T. The residual
    outside it, ``‖(I − Π_T)(χ F_S^cl − F_T χ)‖²`` weighted by the source traces' second moments,
    is what no target action can produce. Its null space is k_T·m_S-dimensional (more χ than
    constraints: any flat output of the target can carry the source's motion), so a rule picks
    one with target data only (``select``). The metadata's ``reflection_gain`` K_T is the gain with
    which the fitted target model follows the reflection (:func:`_maps_of`):

    - ``lqr_ratio`` (default): minimise (J_T(reflection) + ρ·infeasibility) / V_T(reflected start),
      the target cost of following the reflected trajectories (state cost Q_T and the input the
      fitted target model needs, R_T) over the optimal cost from their start points under the
      fitted target model (V_T = yᵀ P_T y, P_T from the continuous Riccati equation of (F_T, G_T,
      Q_T, R_T)). The ratio is ≥ 1 for a feasible reflection and 1 only when it is the target's
      own optimal motion; it is scale-free, so it compares directions of χ. Source knowledge
      enters through the closed-loop motion (π*_S's poles and modes); the target only chooses
      how to embed it.
    - ``residual``: the smallest eigenvector of the infeasibility alone.

``mode="auto"`` (default) uses ``intertwine`` when the two tasks are of the same system (by the
context's system names, else equal state and action dimensions) and ``feasible`` otherwise.

χ's scale: a linear reflection χ e^{F t} χ⁺ y₀ is invariant to it, but π*_S runs on a nonlinear
source from χ⁺ y₀, so the scale is fixed by :func:`._linear.fix_scale` (χ⁺ maps the target start
spread into the source's). Sign: :func:`._linear.flip_sign`.
"""

from __future__ import annotations

import numpy as np
import scipy.linalg

from . import AlignContext, Traces, _checks, register, with_defaults
from ._linear import (PINV_RCOND, LinearModel, fit_dynamics, fix_scale, flip_sign, mapping_from_chi, scaled_pinv,
                      start_std, state_std, unvec, vec)

#: G_T⁺ ignores input directions the fitted G_T maps with under this fraction of its largest gain: the
#: quadrotor's collective thrust (held at hover) is fitted as a column of noise (1e-5 of the others),
#: and a plain pseudo-inverse turns it into collective commands of hundreds of newtons
G_RCOND = 1e-3

DEFAULTS = {"mode": "auto", "select": "auto", "closed_loop": "traces", "rho": 100.0, "bias": True,
            "ridge": 1e-8, "scale": "start", "region": 2.0, "mu": 1e-4, "g_rcond": "intertwine"}


def _quad(fn, rows: int, cols: int) -> np.ndarray:
    """Gram matrix MᵀM of the linear map vec χ ↦ vec fn(χ) (built column by column)."""
    cols_ = []
    for j in range(cols):
        for i in range(rows):
            E = np.zeros((rows, cols))
            E[i, j] = 1.0
            cols_.append(np.asarray(fn(E)).ravel())
    M = np.stack(cols_, axis=1)
    return M.T @ M


def _smallest(H: np.ndarray, B: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues (ascending) and the eigenvector of the smallest of H v = λ B v."""
    H = 0.5 * (H + H.T)
    if B is None:
        w, V = np.linalg.eigh(H)
    else:
        w, V = scipy.linalg.eigh(H, 0.5 * (B + B.T))
    return w, V[:, 0]


def _polar(X: np.ndarray, rank: int | None = None) -> np.ndarray:
    """The nearest (partial) isometry: U Vᵀ of the thin SVD, cut to ``rank`` singular directions if given."""
    U, _, Vt = np.linalg.svd(X, full_matrices=False)
    if rank is not None:
        U, Vt = U[:, :rank], Vt[:rank]
    return U @ Vt


def _nearest_isometry(H: np.ndarray, v0: np.ndarray, mu: float, maps: list[tuple[np.ndarray, int, int]],
                      iters: int = 300, tol: float = 1e-10) -> tuple[np.ndarray, int]:
    """The v = vec χ̃ that minimises vᵀ H v + μ λ_max Σ_k ‖M_k v − vec P_k‖² over v and (partial) isometries P_k.

    Each of ``maps`` is (M_k, rows, cols[, rank]): a linear image of χ̃ that should be an isometry (χ in
    start-spread units; the action map C in action-limit units). Alternating minimisation from the
    smallest eigenvector ``v0``, each step lowering the objective: P_k is the polar factor of
    unvec(M_k v) (cut to ``rank`` directions: an action map through a rank-deficient input matrix), then v = (H + μλ Σ M_kᵀM_k)⁻¹ μλ Σ M_kᵀ vec P_k. Directions of χ̃ whose residual
    is well under μ λ_max (λ_max: H's largest eigenvalue) are free and follow the P_k: among
    near-null solutions the isometry wins; directions with a larger residual are suppressed.
    Returns (v, iterations).
    """
    H = 0.5 * (H + H.T)
    lam = mu * float(np.linalg.eigvalsh(H)[-1])
    maps = [tuple(mp) + (None,) * (4 - len(mp)) for mp in maps]
    cho = scipy.linalg.cho_factor(H + lam * sum(M.T @ M for M, *_ in maps))
    M0, r0, c0, _ = maps[0]
    v = v0 * np.sqrt(min(r0, c0)) / max(float(np.linalg.norm(M0 @ v0)), 1e-300)
    it = 0
    for it in range(1, iters + 1):
        rhs = sum(M.T @ vec(_polar(unvec(M @ v, r, k), rank)) for M, r, k, rank in maps)
        new = scipy.linalg.cho_solve(cho, lam * rhs)
        done = np.linalg.norm(new - v) <= tol * max(np.linalg.norm(v), 1e-300)
        v = new
        if done:
            break
    return v, it


def _projector_out(G: np.ndarray, rcond: float | None = None) -> np.ndarray:
    """I − Π with Π the orthogonal projector on range G (rank by SVD, directions under ``rcond`` cut)."""
    U, s, _ = np.linalg.svd(G, full_matrices=False)
    tol = max(G.shape) * np.finfo(float).eps if rcond is None else rcond
    r = int((s > tol * (s[0] if s.size else 0)).sum())
    U = U[:, :r]
    return np.eye(G.shape[0]) - U @ U.T


def _same_domain(source: Traces, target: Traces, ctx: AlignContext) -> bool:
    ss, ts = ctx.source_system, ctx.target_system
    if ss is not None and ts is not None:
        return getattr(ss, "name", None) == getattr(ts, "name", None)
    ka = None if source.actions is None else source.actions.shape[2]
    kb = None if target.actions is None else target.actions.shape[2]
    return source.states.shape[2] == target.states.shape[2] and ka == kb


def _closed_loop(source: Traces, ctx: AlignContext, model: LinearModel, how: str, bias: bool, ridge: float,
                 region: float | None):
    """F_S^cl: fitted from the source states alone (``traces``) or F_S + G_S K from π*_S (``policy``)."""
    if how == "traces":
        return fit_dynamics(source, ctx.source_system, use_actions=False, bias=bias, ridge=ridge,
                            region=region).F
    if how == "policy":
        pol = ctx.source_policy
        if pol is None:
            raise ValueError("aligner dynamics: closed_loop='policy' needs the source policy in the context")
        m = source.states.shape[2]
        if pol.features not in ("state", "state_bias") or pol.theta.shape[0] < m:
            raise ValueError(f"aligner dynamics: cannot read a linear gain from features {pol.features!r}")
        return model.F + model.G @ pol.theta[:m].T
    raise ValueError(f"aligner dynamics: closed_loop must be 'traces' or 'policy', got {how!r}")


def _weights(system, m: int, k: int):
    Q = getattr(system, "Q", None)
    R = getattr(system, "R", None)
    return (np.eye(m) if Q is None else np.asarray(Q, float)), (np.eye(k) if R is None else np.asarray(R, float))


def _sqrt_psd(S: np.ndarray) -> np.ndarray:
    w, V = np.linalg.eigh(0.5 * (S + S.T))
    return V * np.sqrt(np.maximum(w, 0.0))


def dynamics_objective(source: Traces, target: Traces, params: dict, context: AlignContext) -> dict:
    """The criterion as quadratic forms over vec χ̃ (χ̃ = D_T⁻¹ χ D_S, whitened coordinates).

    Returns ``H`` (to minimise), ``B`` (the normalising form of ``lqr_ratio``, else None: ‖χ̃‖ = 1),
    ``ds`` / ``dt`` (the whitening scales), ``mode``, ``select`` and ``meta``.
    """
    p = with_defaults("dynamics", DEFAULTS, params)
    if p["mode"] not in ("auto", "intertwine", "feasible"):
        raise ValueError(f"aligner dynamics: mode must be auto, intertwine or feasible, got {p['mode']!r}")
    if p["select"] not in ("auto", "lqr_ratio", "residual", "isometry"):
        raise ValueError(f"aligner dynamics: select must be auto, lqr_ratio, residual or isometry, got {p['select']!r}")
    if not (np.isfinite(float(p["mu"])) and float(p["mu"]) > 0):
        raise ValueError(f"aligner dynamics: mu must be a positive number, got {p['mu']!r}")
    if p["g_rcond"] not in ("intertwine", "all", "none"):
        raise ValueError(f"aligner dynamics: g_rcond must be intertwine, all or none, got {p['g_rcond']!r}")
    if p["scale"] not in ("start", "none"):
        raise ValueError(f"aligner dynamics: scale must be 'start' or 'none', got {p['scale']!r}")
    if source.actions is None or target.actions is None:
        raise ValueError("aligner dynamics: needs the traces' actions (s, a, s′); got states only")
    ss, ts = context.source_system, context.target_system
    m_s, m_t = source.states.shape[2], target.states.shape[2]
    k_s, k_t = source.actions.shape[2], target.actions.shape[2]
    mode = p["mode"]
    if mode == "auto":
        mode = "intertwine" if _same_domain(source, target, context) else "feasible"
    select = p["select"]
    if select == "auto":  # measured on dev seeds 1000-1004 (benchmarks/bench_aligners.py, docs/method.md "Aligners")
        select = "isometry" if mode == "intertwine" else "lqr_ratio"
    bias, ridge = bool(p["bias"]), float(p["ridge"])
    region = None if p["region"] is None else float(p["region"])
    warnings = _check_inputs(source, target, ss, ts)
    ms = fit_dynamics(source, ss, bias=bias, ridge=ridge, region=region)
    mt = fit_dynamics(target, ts, bias=bias, ridge=ridge, region=region)
    for model, sys_, side, m_, k_ in ((ms, ss, "source", m_s, k_s), (mt, ts, "target", m_t, k_t)):
        if any(w.startswith(f"{side} action") and "never excited" in w for w in warnings):
            continue  # the fit is ill-conditioned for that reason, already said
        labels = ([_checks.state_label(sys_, i, side) for i in range(m_)]
                  + [_checks.action_label(sys_, i, side) for i in range(k_)] + ["the bias (a constant input)"])
        warnings += _checks.check_fit("dynamics", model, labels, side)
    g_s, g_t = _checks.goal(ss, m_s), _checks.goal(ts, m_t)

    # whitened coordinates: x̃ = x / σ_S, ỹ = y / σ_T, actions by their standard deviations
    ds, dt_ = state_std(source), state_std(target)
    da_s = np.maximum(source.step_pairs()[1].std(axis=0), 1e-9)
    da_t = np.maximum(target.step_pairs()[1].std(axis=0), 1e-9)
    Fs = ms.F * ds[None, :] / ds[:, None]
    Gs = ms.G * da_s[None, :] / ds[:, None]
    Ft = mt.F * dt_[None, :] / dt_[:, None]
    Gt = mt.G * da_t[None, :] / dt_[:, None]
    # range G_T without the input directions under G_RCOND (the quadrotor's collective thrust): measured on
    # dev seeds 1000-1004 for intertwine (qr_to_qr: the mapped π*_S succeeds on 5/5 instead of 3/5); the
    # feasible criterion keeps the full numerical rank (cp_to_qr: cutting was worse on 2 of 5 seeds)
    cut = p["g_rcond"] == "all" or (p["g_rcond"] == "intertwine" and mode == "intertwine")
    out_t = _projector_out(Gt, G_RCOND if cut else None)
    meta: dict = {"mode": mode, "source_fit_rms": ms.rms.tolist(), "target_fit_rms": mt.rms.tolist()}
    B = None
    Fcl = _closed_loop(source, context, ms, p["closed_loop"], bias, ridge, region) if mode == "feasible" or \
        select == "lqr_ratio" else None
    if mode == "intertwine":
        H = _quad(lambda X: np.concatenate([(X @ Fs - Ft @ X).ravel(), (out_t @ X @ Gs).ravel()]), m_t, m_s)
        # the whitened pieces of the action map C̃ = G̃_T⁺ χ̃ G̃_S (select="isometry" asks it to be one);
        # the reported action map is C = G_T⁺ χ G_S of the returned χ, in raw units (align_dynamics)
        action_pieces = (np.linalg.pinv(Gt, rcond=G_RCOND), Gs, da_s, da_t)
    else:
        action_pieces = None
    xs = (source.states - g_s) / ds  # about the goal: the reflection's motion relative to where it ends
    if source.lengths is not None:  # traces of any length: the padding adds nothing to ∫ x xᵀ dt
        xs = np.where(source.state_mask()[:, :, None], xs, 0.0)
    step = float(getattr(ss, "dt", 1.0) or 1.0)
    L = _sqrt_psd(step * np.einsum("nti,ntj->ij", xs[:, :-1], xs[:, :-1]) / xs.shape[0])  # ∫ x xᵀ dt
    L0 = _sqrt_psd(np.einsum("ni,nj->ij", xs[:, 0], xs[:, 0]) / xs.shape[0])  # E x₀ x₀ᵀ
    Fcl_raw = Fcl
    if Fcl is not None:
        Fcl = Fcl * ds[None, :] / ds[:, None]
        meta["closed_loop"] = p["closed_loop"]
    if mode == "feasible":
        H = _quad(lambda X: out_t @ (X @ Fcl - Ft @ X) @ L, m_t, m_s)
    if select == "lqr_ratio":
        Q, R = _weights(ts, m_t, k_t)
        Qw = Q * dt_[None, :] * dt_[:, None]
        Rw = R * da_t[None, :] * da_t[:, None]
        try:
            P = scipy.linalg.solve_continuous_are(Ft, Gt, Qw, Rw)
        except (np.linalg.LinAlgError, ValueError) as exc:
            meta["select_fallback"] = f"no Riccati solution for the fitted target model ({exc})"
            select = "residual"
        else:
            Gp = np.linalg.pinv(Gt)
            sq, sr, sp = _sqrt_psd(Qw), _sqrt_psd(Rw), _sqrt_psd(P)
            cost = _quad(lambda X: np.concatenate([(sq.T @ X @ L).ravel(),
                                                   (sr.T @ Gp @ (X @ Fcl - Ft @ X) @ L).ravel()]), m_t, m_s)
            B = _quad(lambda X: sp.T @ X @ L0, m_t, m_s)
            rho = float(p["rho"]) * np.trace(cost) / max(np.trace(H), 1e-300)
            H = cost + rho * H
    meta["select"] = select
    # the tasks' own scales (start spreads, action limits): the pseudo-inverses that hand π*_S over are
    # taken in them (_linear.scaled_pinv), so what they cut does not depend on the units a robot reports in
    lim_s, lim_t = getattr(ss, "action_limit", None), getattr(ts, "action_limit", None)
    scales = {"source": start_std(source, ss), "target": start_std(target, ts),
              "source_action": da_s if lim_s is None else np.asarray(lim_s, float),
              "target_action": da_t if lim_t is None else np.asarray(lim_t, float)}
    return {"H": H, "scales": scales, "B": B, "ds": ds, "dt": dt_, "mode": mode, "select": select, "meta": meta, "params": p,
            "source_model": ms, "target_model": mt, "closed_loop": Fcl_raw, "action_pieces": action_pieces,
            "warnings": warnings, "goals": (g_s, g_t)}


def _check_inputs(source: Traces, target: Traces, ss, ts) -> list[str]:
    """Both domains' actions excited (an error naming the one that is not) and enough distinct (s, a) samples."""
    out: list[str] = []
    for tr, sys_, side in ((source, ss, "source"), (target, ts, "target")):
        key = "G_S" if side == "source" else "G_T"
        s_steps, a_steps, _ = tr.step_pairs()
        out += _checks.check_actions(
            "dynamics", a_steps, sys_, side,
            f"the fitted input matrix {key} would be 0, and the criterion (χ G_S = G_T C) push χ away from the "
            f"correspondence with an action map of 0",
            f"its column of {key} is not identified (confounded with the fit's bias); the action map's "
            f"{'column' if side == 'source' else 'row'} for it is a guess")
        m, k = tr.states.shape[2], tr.actions.shape[2]
        sa = np.concatenate([s_steps, a_steps], axis=1)
        need = m + k + 1
        out += _checks.check_distinct("dynamics", sa, side, need, f"(s, a) samples (for {need} coefficients per state)",
                                      want=4 * need)
    return out


def _isometry_maps(source: Traces, target: Traces, ctx: AlignContext, obj: dict) -> list:
    """The images of vec χ̃ that ``select="isometry"`` asks to be isometries (see :func:`_nearest_isometry`).

    χ in start-spread units, χ̂ = S_T⁻¹ χ S_S = S_T⁻¹ D_T χ̃ D_S⁻¹ S_S (the task's own scales,
    so a correspondence of equally wide start boxes is an isometry), and, where the criterion has
    an action map (intertwine), C = G_T⁺ χ G_S in action-limit units: two rotors of the same kind
    correspond, a strong actuator does not stand in for a weak one.
    """
    ss, ts = ctx.source_system, ctx.target_system
    m_s, m_t = source.states.shape[2], target.states.shape[2]
    ds, dt_ = obj["ds"], obj["dt"]
    maps = [(np.diag(vec(np.outer(dt_ / start_std(target, ts), start_std(source, ss) / ds))), m_t, m_s)]
    am = obj.get("action_pieces")
    if am is not None:
        Gp, Gs, da_s, da_t = am
        lim_s = getattr(ss, "action_limit", None)
        lim_t = getattr(ts, "action_limit", None)
        lim_s = da_s if lim_s is None else np.asarray(lim_s, float)
        lim_t = da_t if lim_t is None else np.asarray(lim_t, float)
        # χ G_S = G_T C in raw units is χ̃ G̃_S = G̃_T C̃ with C = D_a,T C̃ D_a,S⁻¹ (G̃ = D⁻¹ G D_a), so
        # Ĉ = L_T⁻¹ C L_S = (L_T⁻¹ D_a,T G̃_T⁺) χ̃ (G̃_S D_a,S⁻¹ L_S)
        A = Gp * (da_t / lim_t)[:, None]
        Bm = Gs * (lim_s / da_s)[None, :]
        rank = min(_rank(Gp), _rank(Gs, G_RCOND))  # the quadrotor's rotors torque three axes: rank 3
        maps.append((np.kron(Bm.T, A), A.shape[0], Bm.shape[1], rank))
    return maps


def _rank(X: np.ndarray, rcond: float | None = None) -> int:
    s = np.linalg.svd(X, compute_uv=False)
    tol = max(X.shape) * np.finfo(float).eps if rcond is None else rcond
    return int((s > tol * (s[0] if s.size else 0)).sum())


def _model_dict(model: LinearModel) -> dict:
    return {"F": model.F.tolist(), "G": None if model.G is None else model.G.tolist(), "b": model.b.tolist()}


def _maps_of(chi: np.ndarray, obj: dict) -> dict:
    """The metadata that hands π*_S over through the returned χ (raw units, the aligner's own fitted models).

    ``target_model`` / ``source_model``: ``ds/dt ≈ F s + G a + b`` fitted to each domain's traces.
    ``action_map`` (intertwine): C = G_T⁺ χ G_S (k_T × k_S), so that χ G_S ≈ G_T C: a_T = C a_S
    (G_T⁺ cut at :data:`G_RCOND` in the target's start-spread and action-limit units, as for
    ``reflection_gain``);
    ``action_map_residual`` is ‖χ G_S − G_T C‖_F / ‖χ G_S‖_F.
    ``reflection_gain`` (feasible): K_T = G_T⁺ (χ F_S^cl − F_T χ) χ⁺ (k_T × m_T), the gain with which
    the fitted target model follows y = χ x of π*_S's closed loop ẋ = F_S^cl x, applied to target
    states relative to the mapping's target offset (the goal); ``reflection_residual`` the part of
    χ F_S^cl − F_T χ no action produces, relative to ‖χ F_S^cl‖_F.
    """
    ms, mt = obj["source_model"], obj["target_model"]
    out: dict = {"target_model": _model_dict(mt), "source_model": _model_dict(ms)}
    sc = obj["scales"]
    Gp = scaled_pinv(mt.G, sc["target"], sc["target_action"], G_RCOND)
    if obj["mode"] == "intertwine":
        cg = chi @ ms.G
        C = Gp @ cg
        out["action_map"] = C.tolist()
        out["action_map_residual"] = float(np.linalg.norm(cg - mt.G @ C) / max(np.linalg.norm(cg), 1e-300))
    Fcl = obj.get("closed_loop")
    if obj["mode"] == "feasible" and Fcl is not None:
        D = chi @ Fcl - mt.F @ chi
        out["reflection_gain"] = (Gp @ D @ scaled_pinv(chi, sc["target"], sc["source"], PINV_RCOND)).tolist()
        out["reflection_residual"] = float(np.linalg.norm(D - mt.G @ (Gp @ D))
                                           / max(np.linalg.norm(chi @ Fcl), 1e-300))
    return out


@register("dynamics")
def align_dynamics(source: Traces, target: Traces, params: dict, context: AlignContext):
    ss, ts = context.source_system, context.target_system
    m_s, m_t = source.states.shape[2], target.states.shape[2]
    obj = dynamics_objective(source, target, params, context)
    meta, ds, dt_ = obj["meta"], obj["ds"], obj["dt"]
    w, v = _smallest(obj["H"], obj["B"])
    if obj["select"] == "isometry":
        v, meta["isometry_iterations"] = _nearest_isometry(obj["H"], v, float(obj["params"]["mu"]),
                                                           _isometry_maps(source, target, context, obj))
    chi_w = unvec(v, m_t, m_s)
    meta["eigenvalues"] = [float(x) for x in w[: min(6, len(w))]]
    chi = flip_sign(chi_w * dt_[:, None] / ds[None, :])  # back to raw units: χ = D_T χ̃ D_S⁻¹
    factor = 1.0
    if obj["params"]["scale"] == "start":
        chi, factor = fix_scale(chi, start_std(source, ss), start_std(target, ts))
    meta["scale_factor"] = float(factor)
    meta.update(_maps_of(chi, obj))
    warnings = list(obj["warnings"])
    if meta.get("action_map_residual", 0.0) > 0.05:
        warnings.append(f"the target's inputs do not reproduce the source's through χ_S: ‖χ G_S − G_T C‖/‖χ G_S‖ = "
                        f"{meta['action_map_residual']:.3g} (action_map is a least-squares guess)")
    if meta.get("reflection_residual", 0.0) > 0.1:
        warnings.append(f"the fitted target model cannot follow the reflection: {meta['reflection_residual']:.3g} "
                        f"of χ F_S^cl − F_T χ is outside the range of G_T (reflection_gain is a least-squares guess)")
    meta["warnings"] = warnings
    meta.update({"source_domain": getattr(ss, "name", "source"), "target_domain": getattr(ts, "name", "target"),
                 "n_source": int(source.state_points().shape[0]),
                 "n_target": int(target.state_points().shape[0]),
                 "feature_map": "state", "procrustes": float("nan")})
    g_s, g_t = obj["goals"]
    return mapping_from_chi(chi, meta, source_offset=g_s, target_offset=g_t,
                            source_scale=obj["scales"]["source"], target_scale=obj["scales"]["target"])
