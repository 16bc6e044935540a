"""The maps stage: ``G, J, K, M, D, F`` of the grasp from the contact frames, in CasADi.

``G`` (twist × 2k or 6 × 3k) maps contact forces to the object wrench, ``J`` the joint
velocities to contact velocities [m/s per rad/s]; ``K_c`` the contact stiffness
[N/m] (sliding: the friction row tied to the normal one), in series with the servos'
``K_θ``: ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹``; ``H = G K Gᵀ``, its rank decided by a
1-norm condition bound without a division; ``M = H⁻¹ G K J`` (the object-motion map),
``D = J − Gᵀ M`` and ``F = K D`` (the force rate per joint velocity). DESIGN §3–§4;
:func:`spatial_maps_function` is the 3-D stage, :func:`contact_maps` both sizes.
"""

from __future__ import annotations

import casadi as ca

from wamqp.control.qp import INF
from wamqp.model.chain import SymbolicChain, point_jacobian, symbolic_chain
from wamqp.model.linalg import TINY, adjugate3, norm1, product, solve
from wamqp.model.robot import RobotModel
from wamqp.model.symbolic import (
    jacobian_rows,
    stiffness_block,
    wrench_column,
)
from wamqp.parameters import parameter_layout

#: Condition bound of ``H = G K Gᵀ`` above which the grasp counts as rank-deficient.
MAX_CONDITION = 1e8


#: ``contacts.sticking = "rigid"``: the sticking tangential stiffness is this times
#: ``k_n`` (1e6 N/m at the default scene), past the servo chain's own stiffness at the
#: contacts (5e4–7.5e4 N/m at the default grasp), so ``K``'s tangential rows are the
#: servo's, the contact's compliance small (doubling the factor changes them < 4 %) —
#: the rigid limit, with ``K`` finite and well scaled.
RIGID_TANGENTIAL_FACTOR = 100.0


def contact_maps(robot: RobotModel, chain: SymbolicChain, frames: list[list[ca.SX]],
                 link_points: list[ca.SX], levers: list[ca.SX], active: ca.SX,
                 stiffness_blocks: list[ca.SX], kth: ca.SX) -> tuple[ca.SX, ...]:
    """``G, J, K, H, M, D, F, full_rank, cond`` of masked contacts in any dimension.

    Contact *i* has the unit axes ``frames[i]`` (normal first; ``d = 2`` in the task
    plane, ``(n, t1, t2)`` in 3-D), the link witness point and object lever (d×1), the
    mask ``active[i]`` and its contact stiffness block ``K_c,i`` (d×d, already masked).
    The twist has ``w = 3`` (plane) or ``6`` rows: ``G_i`` columns ``(a, r × a)`` per
    axis ``a``, ``J_i`` rows ``aᵀ J_p``. ``K = K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹``,
    ``H = G K Gᵀ``, ``M = H⁻¹ G K J`` (0 when rank is lost), ``D = J − Gᵀ M``, ``F = K D``.
    Rank: with ``w = 3`` the 1-norm condition ``‖H‖₁ ‖adj H‖₁ / |det H|`` decided
    without a division (full rank iff ``‖H‖₁ ‖adj H‖₁ < c_max |det H|``); with ``w = 6``
    ``‖H‖₁ ‖(H + εI)⁻¹‖₁`` with ``ε = 1e−14 ‖H‖₁`` (finite for a singular ``H``, where it
    is ≈ 1e14 ≫ ``c_max``).
    """
    d = len(frames[0])
    w = 3 if d == 2 else 6
    G_cols, J_rows = [], []
    rows = d * len(frames)
    Kc = ca.SX.zeros(rows, rows)
    for i, axes in enumerate(frames):
        m_i = active[i]
        Jp = point_jacobian(robot, chain, i, link_points[i])
        G_cols += [m_i * wrench_column(a, levers[i]) for a in axes]
        J_rows.append(m_i * jacobian_rows(axes, Jp))
        Kc[d * i:d * i + d, d * i:d * i + d] = stiffness_blocks[i]
    G = ca.horzcat(*G_cols)
    J = ca.vertcat(*J_rows)
    # K_c (I + J K_θ⁻¹ Jᵀ K_c)⁻¹ = K_c − K_c J (K_θ + Jᵀ K_c J)⁻¹ Jᵀ K_c (Woodbury): a
    # system of n joints instead of one of d·k contact rows
    JtKc = product(J.T, Kc)
    K = Kc - product(product(Kc, J), solve(ca.diag(kth) + product(JtKc, J), JtKc))
    GK = product(G, K)
    H = product(GK, G.T)
    if w == 3:
        adj = adjugate3(H)
        det = H[0, 0] * adj[0, 0] + H[0, 1] * adj[1, 0] + H[0, 2] * adj[2, 0]
        norms = norm1(H) * norm1(adj)
        full_rank = norms < MAX_CONDITION * ca.fabs(det)
        # the 1-norm condition, reported (capped at INF; INF also when det H is exactly 0)
        nonzero = ca.fabs(det) > 0.0
        cond = ca.if_else(nonzero, ca.fmin(norms / ca.if_else(nonzero, ca.fabs(det), 1.0),
                                           INF), INF)
    else:
        h1 = norm1(H)
        eps = 1e-14 * ca.fmax(h1, TINY)
        estimate = h1 * norm1(solve(H + eps * ca.SX.eye(w), ca.SX.eye(w)))
        full_rank = estimate < MAX_CONDITION
        cond = ca.fmin(estimate, INF)
    H_safe = ca.if_else(full_rank, H, ca.SX.eye(w))
    M = full_rank * solve(H_safe, product(GK, J))
    D = J - product(G.T, M)
    F = product(K, D)
    # the structural zeros (another arm's joints, a block-diagonal K) carried to the
    # stages that read these maps, whose inputs take the patterns (stages.build_stages)
    G, J, K, D, F = (ca.sparsify(X) for X in (G, J, K, D, F))
    return G, J, K, H, M, D, F, full_rank, cond


def spatial_maps_function(robot: RobotModel) -> ca.Function:
    """The maps stage of a spatial robot (``dimension = 3``) as one ``ca.Function``.

    ``(q, frame, link_point, lever, active, sliding, slip, params) → (G, J, K, H, M, F,
    D, full_rank, cond)``: ``frame`` (k×9, rows ``n, t1, t2`` of each contact, numpy
    order), ``link_point`` and ``lever`` (k×3), ``slip`` (k×2) the sliding friction
    ``μ̃ d`` in ``(t1, t2)``; ``stiffness_log``, ``tangential_log`` (k) the identified
    ``ln(k̂_n/k_n)``, ``ln(k̂_t/k_t)``; sticking ``K_c,i = diag(k_n, k_t, k_t)``, sliding
    ``[[k_n,0,0], [μ̃ d₁ k_n,0,0], [μ̃ d₂ k_n,0,0]]``. The same :func:`contact_maps` as
    the planar maps stage, configured with 3-D frames (docs/method.md, "Spatial").
    """
    n, k = robot.n_joints, robot.n_capsules
    sym = ca.SX.sym
    playout = parameter_layout(n, robot.dimension)
    P = sym("params", playout.size)
    kn, kt = P[playout.slices["kn"]], P[playout.slices["kt"]]
    kth = P[playout.slices["kth"]]
    q = sym("q", n)
    frame, link, lever = sym("frame", 9 * k), sym("link_point", 3 * k), sym("lever", 3 * k)
    act, slide, slip = sym("active", k), sym("sliding", k), sym("slip", 2 * k)
    stiff_log = sym("stiffness_log", k)  # per-contact k_n = k₀ exp(ρ)
    tang_log = sym("tangential_log", k)  # per-contact sticking k_t = k_t0 exp(ρ_t)
    chain = symbolic_chain(robot, q)
    frames, links, levers, blocks = [], [], [], []
    for i in range(k):
        m_i, sl = act[i], slide[i]
        frames.append([frame[9 * i + 3 * j:9 * i + 3 * j + 3] for j in range(3)])
        links.append(link[3 * i:3 * i + 3])
        levers.append(lever[3 * i:3 * i + 3])
        blocks.append(m_i * stiffness_block(kn * ca.exp(stiff_log[i]),
                                            kt * ca.exp(tang_log[i]), sl,
                                            [slip[2 * i], slip[2 * i + 1]]))
    out = contact_maps(robot, chain, frames, links, levers, act, blocks, kth)
    return ca.Function(
        "wamqp_spatial_maps", [q, frame, link, lever, act, slide, slip, stiff_log, tang_log,
                               P],
        list(out),
        ["q", "frame", "link_point", "lever", "active", "sliding", "slip", "stiffness_log",
         "tangential_log", "params"],
        ["G", "J", "K", "H", "M", "D", "F", "full_rank", "cond"])
