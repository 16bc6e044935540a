"""The field's stages in the tick graph: errors, Lyapunov function, metric, velocity.

:func:`lyapunov_function` gives ``e_q``, ``e_o``, ``V`` and ``a = W_q e_q + MᵀPe_o``;
:func:`metric_functions` the squeeze metric ``W = I + λ_f Fᵀ K_s⁻¹ F`` and the
squeeze ratio ``χ`` (``K_s`` the symmetric part of ``K``, regularised by
:data:`SQUEEZE_EPS`); :func:`field_velocity_function` the naive and perturbed fields'
joint velocity ``u`` [rad/s] and ``ρ``. :mod:`wamqp.field.fields` and
:mod:`wamqp.field.lyapunov` evaluate these same functions on numpy values.
"""

from __future__ import annotations

import casadi as ca

from wamqp.model.linalg import TINY, product, smoothstep, solve, symmetric_product
from wamqp.model.pose import pose_error_expression

#: κ of the perturbed field: the correction is capped at κ times the naive field's speed.
CORRECTION_CAP = 3.0


#: Relative Tikhonov weight of the squeeze form's ``K_s`` solve. A spatial sliding
#: contact has no stiffness along the tangent across its slip, so ``K_s`` is singular
#: there by construction; ``F`` has no row in that direction, so the form is the
#: pseudo-inverse's, and the regularisation only keeps the solve finite.
SQUEEZE_EPS = 1e-9


_LYAPUNOV: dict[tuple[int, int], ca.Function] = {}


def lyapunov_function(n: int, dimension: int = 2) -> ca.Function:
    """Goal errors, ``V`` and ``a`` of :mod:`wamqp.field.lyapunov` as one ``ca.Function``.

    ``(q, pose, q_goal, pose_goal, has_q, has_o, wq, p, M) → (e_q, e_o, V, a)`` with
    ``e_q = has_q (q − q_g)``, ``e_o = has_o (x − x_g)`` (angle wrapped to (−π, π]),
    ``V = ½ (e_qᵀ W_q e_q + e_oᵀ P e_o)``, ``a = W_q e_q + Mᵀ P e_o``; ``wq``, ``p`` the
    diagonals of ``W_q``, ``P``. The tick's ``field`` stage inlines it; the functions of
    :mod:`wamqp.field.lyapunov` evaluate it. ``dimension = 3``: poses
    ``(x, y, z, qx, qy, qz, qw)``, ``e_o`` (6) by :func:`pose_error_expression`, ``M`` 6×n.
    """
    cached = _LYAPUNOV.get((n, dimension))
    if cached is not None:
        return cached
    sym = ca.SX.sym
    size, w = (3, 3) if dimension == 2 else (7, 6)  # pose entries, twist rows
    q, pose, q_goal = sym("q", n), sym("pose", size), sym("q_goal", n)
    pose_goal = sym("pose_goal", size)
    has_q, has_o, wq, p, M = sym("has_q"), sym("has_o"), sym("wq", n), sym("p", w), sym("M", w, n)
    e_q = has_q * (q - q_goal)
    e_o = has_o * pose_error_expression(pose, pose_goal)
    V = 0.5 * (ca.dot(e_q, wq * e_q) + ca.dot(e_o, p * e_o))
    a = wq * e_q + M.T @ (p * e_o)
    f = ca.Function("wamqp_lyapunov", [q, pose, q_goal, pose_goal, has_q, has_o, wq, p, M],
                    [e_q, e_o, V, a],
                    ["q", "pose", "q_goal", "pose_goal", "has_q", "has_o", "wq", "p", "M"],
                    ["e_q", "e_o", "V", "a"])
    _LYAPUNOV[(n, dimension)] = f
    return f


_METRICS: dict[tuple, tuple[ca.Function, ca.Function]] = {}


def metric_functions(rows: int, n: int, patterns: tuple[ca.Sparsity, ca.Sparsity] | None = None
                     ) -> tuple[ca.Function, ca.Function]:
    """``(squeeze_form, incompatibility)`` for ``rows`` stacked contact pairs, ``n`` joints.

    ``squeeze_form(F, K, mask) → Fᵀ (K_s + εI)⁻¹ F`` with ``K_s`` the symmetric part of
    ``K`` and the rows where ``mask = 0`` left out (identity on that diagonal: their ``F``
    rows are zero); ``ε = SQUEEZE_EPS · tr|K_s| / rows`` keeps the solve finite where
    ``K_s`` is singular (a spatial sliding contact: its null direction carries no ``F``);
    ``incompatibility(u, J, K, Q) → χ = √(uᵀQu / (Ju)ᵀ K_s (Ju))`` clipped to
    [0, 1], with ``Q`` the squeeze form. The tick's ``field`` and ``post`` stages inline
    them; :func:`wamqp.model.grasp.squeeze_metric` and
    :func:`~wamqp.model.grasp.incompatibility` evaluate them. ``patterns``: the
    structural patterns of ``F`` and ``K`` (the maps stage's outputs; dense when
    ``None``), so that a block-diagonal ``K`` (two arms) is solved by blocks.
    """
    key = (rows, n) if patterns is None else (
        rows, n, *((sp.shape, tuple(sp.colind()), tuple(sp.row())) for sp in patterns))
    cached = _METRICS.get(key)
    if cached is not None:
        return cached
    sym = ca.SX.sym
    F_sp, K_sp = patterns or (ca.Sparsity.dense(rows, n), ca.Sparsity.dense(rows, rows))
    F, K, mask = sym("F", F_sp), sym("K", K_sp), sym("mask", rows)
    Ks = 0.5 * (K + K.T)
    eps = SQUEEZE_EPS * ca.fmax(ca.sum1(ca.fabs(ca.diag(Ks))) / rows, TINY)
    Q = product(F.T, solve(Ks + ca.diag(1.0 - mask) + eps * ca.SX.eye(rows), F))
    form = ca.Function("wamqp_squeeze_form", [F, K, mask], [0.5 * (Q + Q.T)],
                       ["F", "K", "mask"], ["Q"])
    u, J, Qin = sym("u", n), sym("J", rows, n), sym("Q", n, n)
    ju = J @ u
    den = ca.dot(ju, Ks @ ju)
    num = ca.dot(u, Qin @ u)  # ḟᵀ K_s⁻¹ ḟ with ḟ = F u
    chi = ca.if_else(den <= 1e-300, 0.0,
                     ca.sqrt(ca.fmin(ca.fmax(num / ca.fmax(den, 1e-300), 0.0), 1.0)))
    incompat = ca.Function("wamqp_incompatibility", [u, J, K, Qin], [chi],
                           ["u", "J", "K", "Q"], ["chi"])
    _METRICS[key] = (form, incompat)
    return form, incompat


_SQUEEZE_SWITCH: dict[tuple, ca.Function] = {}


def squeeze_switch(rows: int, n: int, patterns: tuple[ca.Sparsity, ca.Sparsity] | None = None
                   ) -> ca.Function:
    """``(which, F, K, mask, D) → Q``: the squeeze form as a switch of two.

    ``which = 0`` (no active contact slides): every contact block of ``K_c`` is
    symmetric, so ``K`` is (``K = K_c − K_c J (K_θ + Jᵀ K_c J)⁻¹ Jᵀ K_c``) and
    ``K_s = K``; with ``F = K D`` (the maps stage's) ``Fᵀ K_s⁻¹ F = Dᵀ K D = Fᵀ D``, one
    symmetric product (its upper triangle, :func:`~wamqp.model.linalg.symmetric_product`)
    and no solve. It differs from the form's regularised solve by
    ``ε Dᵀ K (K + εI)⁻¹ D``, relative ``ε/λ_min(K)`` (≈ 1e-9 at the default grasps).
    ``which = 1``: the general form of :func:`metric_functions` (a sliding contact's
    block is not symmetric). A switch, so a tick runs — and loads into its
    instruction cache — only the branch it takes (docs/performance.md).
    """
    key = (rows, n) if patterns is None else (
        rows, n, *((sp.shape, tuple(sp.colind()), tuple(sp.row())) for sp in patterns))
    cached = _SQUEEZE_SWITCH.get(key)
    if cached is not None:
        return cached
    form, _ = metric_functions(rows, n, patterns)
    sym = ca.SX.sym
    F, K, mask = (sym(name, form.sparsity_in(i)) for i, name in enumerate(form.name_in()))
    D = sym("D", rows, n)
    sticking = ca.Function("wamqp_squeeze_sticking", [F, K, mask, D],
                           [symmetric_product(F, D)],
                           ["F", "K", "mask", "D"], ["Q"])
    general = ca.Function("wamqp_squeeze_general", [F, K, mask, D], [form(F, K, mask)],
                          ["F", "K", "mask", "D"], ["Q"])
    f = ca.Function.conditional("wamqp_squeeze_switch", [sticking], general)
    _SQUEEZE_SWITCH[key] = f
    return f


_FIELD_VELOCITY: dict[tuple[int, int], ca.Function] = {}


def field_velocity_function(n: int, twist: int = 3) -> ca.Function:
    """The fields of :mod:`wamqp.field.fields` for ``n`` joints, as one ``ca.Function``.

    ``(a, V, M, W, gain, decay, rho_low, rho_high, pinv_damping, correction_cap) →
    (u, u0, rho, lam, correction, progress_possible)``: ``u0 = −k a`` is the naive
    field, ``u`` the perturbed one (see that module's docstring for the formulas). The
    tick's ``field`` stage inlines it; :func:`wamqp.field.fields.perturbed_field`
    evaluates it. ``twist``: rows of ``M`` (3 in the plane, 6 in 3-D).
    """
    cached = _FIELD_VELOCITY.get((n, twist))
    if cached is not None:
        return cached
    sym = ca.SX.sym
    a, V, M, W = sym("a", n), sym("V"), sym("M", twist, n), sym("W", n, n)
    gain, decay, rho_low, rho_high = sym("gain"), sym("decay"), sym("rho_low"), sym("rho_high")
    damping, cap = sym("pinv_damping"), sym("correction_cap")
    u0 = -gain * a
    # one factorisation of W for both; W = I + λ Q with Q ⪰ 0 (also with a contact
    # sliding: tests/test_squeeze_form.py), so LDLᵀ
    Winv_Mt_a = solve(W, ca.horzcat(M.T, a), spd=True)
    WinvMt, Winv_a = Winv_Mt_a[:, :twist], Winv_Mt_a[:, twist]
    P_m = product(solve(M @ WinvMt + damping * ca.SX.eye(twist), WinvMt.T).T, M)  # M_W⁺ M
    u0m = P_m @ u0
    u0r = u0 - u0m
    den = ca.dot(u0, W @ u0)
    rho = ca.if_else(den <= 0.0, 0.0,
                     ca.sqrt(ca.fmax(ca.dot(u0r, W @ u0r), 0.0) / ca.fmax(den, 1e-300)))
    u_ref = u0m + (1.0 - smoothstep(rho, rho_low, rho_high)) * u0r
    d = P_m @ Winv_a
    ad = ca.dot(a, d)
    need = ca.dot(a, u_ref) + decay * V
    scale = ca.fmax(ca.dot(a, a), 1e-300)
    d_norm = ca.norm_2(d)
    ok = ca.logic_and(ad > 1e-12 * scale, d_norm > 0.0)
    lam = ca.fmax(0.0, need / ca.if_else(ok, ad, 1.0))
    lam_max = cap * gain * ca.sqrt(scale) / ca.fmax(d_norm, 1e-300)
    # beyond λ_max, λ → λ_max²/λ: continuous at the cap, and vanishing for a hopeless demand
    lam_faded = ca.if_else(lam <= lam_max, lam, lam_max * lam_max / ca.fmax(lam, 1e-300))
    lam_out = ca.if_else(ok, lam_faded, 0.0)
    correction = -lam_out * d
    possible = ca.if_else(ok, lam <= lam_max, need <= 0.0)
    f = ca.Function(
        "wamqp_field_velocity",
        [a, V, M, W, gain, decay, rho_low, rho_high, damping, cap],
        [u_ref + correction, u0, rho, lam_out, correction, possible],
        ["a", "V", "M", "W", "gain", "decay", "rho_low", "rho_high", "pinv_damping",
         "correction_cap"],
        ["u", "u0", "rho", "lam", "correction", "progress_possible"])
    _FIELD_VELOCITY[(n, twist)] = f
    return f
