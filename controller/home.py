"""A home configuration that works: well-conditioned, inside the joint limits, gravity within rating.

:func:`automatic_home` is what :func:`controller.robots.load_urdf` uses when no home is given.
It maximises the smallest singular value σ_min of the task Jacobian over the joint limits, with
the gravity torque inside the actuator ratings::

    maximise   σ_min(J_task(q))                      J_task: the rows the chain can control
    subject to lo_i + m_i ≤ q_i ≤ hi_i − m_i         m_i = HOME_LIMIT_MARGIN of the range
               |g_i(q)| ≤ GRAVITY_FRACTION τ_max,i   g = ĝ(q) (rnea with v = a = 0)

``J_task`` is the 6-D ``LOCAL_WORLD_ALIGNED`` Jacobian, its angular rows scaled by the chain's
reach L (so that both halves are in m/rad), where the chain can reach rank 6 (nv ≥ 6); otherwise
its position rows, σ_r with r the largest rank they reach (a planar arm: 2). The search is
:data:`HOME_SAMPLES` seeded uniform samples (plus the neutral configuration and a ±0.4 rad
alternating bend), then a pattern search (coordinate steps of 0.2 rad halved to 0.025 rad)
from the best two (:data:`REFINED`); then, from the best, a second pattern search that keeps
σ_min ≥ :data:`SIGMA_KEEP` × that best and minimises the gravity load within it (the torque left
for the task). Deterministic for a seed, about 2·10³ evaluations (0.2–1 s on a loaded core). A revolute joint whose range exceeds a turn is searched over one turn
(centred on 0 where the limits allow).

A configuration that violates the gravity bound is never preferred to one that meets it; when
none does, the least loaded one is returned and :func:`gravity_load` says by how much it is
over ("gravity at home needs 103 % of shoulder_pitch's rating").
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING

import numpy as np
import pinocchio as pin

from controller.checks import chain_reach

if TYPE_CHECKING:
    from controller.robots import Robot

#: Seeded uniform samples of the automatic home search.
HOME_SAMPLES = 256
#: How many of the best samples the pattern search refines.
REFINED = 2
#: The home keeps this fraction of each joint's range from its limits.
HOME_LIMIT_MARGIN = 0.05
#: The automatic home keeps the gravity torque within this fraction of each rating (the rest is
#: for the control: the force step, the disturbances and the acceleration).
GRAVITY_FRACTION = 0.5
#: The automatic home keeps at least this fraction of the best σ_min found and, within it, takes
#: the configuration least loaded by gravity **[choice]**: the torque left over is what the
#: task, a payload and the disturbances get (a wrist at 50 % of its rating for the last few %
#: of σ_min saturated under 2–3 N at the endpoint: Talos's and Baxter's arms).
SIGMA_KEEP = 0.7
#: A singular value of a Jacobian counts for its rank above this fraction of the reach [m/rad].
RANK_TOL = 1e-3
#: Sampling range of a joint without position limits (continuous, unlimited prismatic).
_UNLIMITED_REVOLUTE = math.pi  # [rad]
_UNLIMITED_PRISMATIC = 0.1  # [m]
_BIG = 1e10  # Pinocchio stores a missing limit as ±DBL_MAX


#: A URDF joint without an effort limit gets this multiple of the largest gravity torque it can
#: carry (:func:`derived_torque_limit`) **[choice]**: the shoulders of the bundled arms are rated
#: 1.2–3.2 × that bound (UR5 1.9, Panda 1.2, xArm7 1.3, Kinova 1.6, Z1 1.4), their wrists far more.
DERIVED_LIMIT_FACTOR = 2.0
#: ... and at least this fraction of the arm's largest derived limit (a wrist that carries almost
#: no gravity still has to move the tool).
DERIVED_LIMIT_FLOOR = 0.25


def stretched_gravity_bound(model: pin.Model) -> np.ndarray:
    """An upper bound of |g_i(q)| over every configuration, per velocity index [N·m or N].

    A revolute joint i carries at most ``|g| Σ_b m_b r_ib``: every body b it supports, at the
    distance r_ib from its axis that the chain can reach at most (the joint placements' lengths
    from i to b, plus each prismatic joint's largest travel on the way, plus b's centre of mass
    lever). A prismatic joint carries at most the weight it supports. Joints with more than one
    DOF get 0. Computed from the model's placements and inertias; no sampling.
    """
    g = float(np.linalg.norm(model.gravity.linear))
    bound = np.zeros(model.nv)
    for i in range(1, model.njoints):
        if model.nvs[i] != 1:
            continue
        prismatic = "Prismatic" in model.joints[i].shortname()
        total = 0.0
        for b in model.subtrees[i]:
            mass = float(model.inertias[b].mass)
            if mass <= 0.0:
                continue
            if prismatic:
                total += mass
                continue
            support = list(model.supports[b])
            path = support[support.index(i) + 1:]
            reach = float(np.linalg.norm(model.inertias[b].lever))
            for k in path:
                reach += float(np.linalg.norm(model.jointPlacements[k].translation))
                if "Prismatic" in model.joints[k].shortname():
                    iq = model.idx_qs[k]
                    travel = max(abs(model.lowerPositionLimit[iq]), abs(model.upperPositionLimit[iq]))
                    reach += travel if travel < _BIG else _UNLIMITED_PRISMATIC
            total += mass * reach
        bound[model.idx_vs[i]] = g * total
    return bound


def derived_torque_limit(model: pin.Model) -> np.ndarray:
    """Torque limits for an arm whose URDF gives none [N·m or N], per velocity index.

    ``DERIVED_LIMIT_FACTOR`` × :func:`stretched_gravity_bound`, at least ``DERIVED_LIMIT_FLOOR``
    × the largest of them. An assumption for validation (``load_urdf(torque_limit="gravity")``),
    never a rating: a controller on a real arm takes its datasheet's.
    """
    derived = DERIVED_LIMIT_FACTOR * stretched_gravity_bound(model)
    top = float(np.max(derived)) if derived.size else 0.0
    if top <= 0.0:
        return derived
    return np.maximum(derived, DERIVED_LIMIT_FLOOR * top)


@dataclasses.dataclass(frozen=True)
class GravityLoad:
    """The gravity torque at a configuration against the actuator ratings.

    Attributes:
        torque: ĝ(q) [N·m], (nv,).
        limit: The ratings [N·m], (nv,).
        ratio: |ĝ_i| / τ_max,i per joint, (nv,).
        joint: Name of the most loaded joint.
        worst: Its ratio (1.03: 103 % of its rating).
        feasible: Whether every ratio is ≤ 1.
    """

    torque: np.ndarray
    limit: np.ndarray
    ratio: np.ndarray
    joint: str
    worst: float
    feasible: bool

    @property
    def message(self) -> str:
        """``gravity at home needs 103 % of shoulder_pitch's rating (51.5 of 50.0 N·m)``."""
        k = int(np.argmax(self.ratio))
        return (f"gravity at home needs {100 * self.worst:.0f} % of {self.joint}'s rating "
                f"({abs(self.torque[k]):.3g} of {self.limit[k]:.3g} N·m)")


def gravity_load(robot: Robot, q: np.ndarray | None = None) -> GravityLoad:
    """Gravity torque at ``q`` (default: the robot's home) against its torque limits.

    Report it before any run: an arm whose gravity exceeds a rating cannot even hold its home
    (``gravity_load(robot).feasible`` is False, ``.message`` names the joint and the percentage).
    """
    model = robot.model
    q = robot.q_home if q is None else np.asarray(q, dtype=float)
    g = np.array(pin.computeGeneralizedGravity(model, model.createData(), q))
    limit = np.array(robot.torque_limit, dtype=float)
    ratio = np.abs(g) / limit
    k = int(np.argmax(ratio))
    return GravityLoad(torque=g, limit=limit, ratio=ratio, joint=_dof_names(model)[k], worst=float(ratio[k]),
                       feasible=bool(ratio[k] <= 1.0))


@dataclasses.dataclass(frozen=True)
class Home:
    """Result of :func:`automatic_home`.

    Attributes:
        q: The configuration (nq,).
        sigma_min: σ_min of the task Jacobian there [m/rad] (6-D: angular rows × ``length``).
        rows: ``"pose"`` (6-D) or ``"position"``, the rows maximised.
        rank: How many singular values were maximised over (6, or the position rank).
        length: The chain's reach L used to scale the angular rows [m].
        gravity: The worst |ĝ_i| / τ_max,i there.
        gravity_joint: Its joint.
        evaluations: Configurations evaluated.
    """

    q: np.ndarray
    sigma_min: float
    rows: str
    rank: int
    length: float
    gravity: float
    gravity_joint: str
    evaluations: int

    @property
    def note(self) -> str:
        what = ("the 6-D Jacobian (angular rows × the reach "
                f"{self.length:.2f} m)" if self.rows == "pose" else
                f"the position Jacobian (rank {self.rank})")
        return (f"automatic home: σ_min {self.sigma_min:.3g} m/rad of {what}, gravity at most "
                f"{100 * self.gravity:.0f} % of {self.gravity_joint}'s rating "
                f"({self.evaluations} configurations searched)")


def automatic_home(model: pin.Model, frame_id: int, torque_limit: np.ndarray, *,
                   seed: int = 0, samples: int = HOME_SAMPLES,
                   gravity_fraction: float = GRAVITY_FRACTION) -> Home:
    """The best-conditioned configuration within the limits and the gravity bound (module doc).

    Args:
        model: The arm (locked joints already removed); one-DOF joints are searched, any other
            joint stays at its neutral value.
        frame_id: The control frame.
        torque_limit: Actuator ratings [N·m], (nv,).
        seed: Seed of the samples (the result is a function of it).
        samples: How many uniform samples before the local search.
        gravity_fraction: Bound on |g_i| / τ_max,i.
    """
    data = model.createData()
    limit = np.asarray(torque_limit, dtype=float)
    lo, hi = _tangent_bounds(model)
    q0 = pin.neutral(model)
    _, reach = chain_reach(model, frame_id)
    length = reach if math.isfinite(reach) and reach > 0 else 1.0
    rng = np.random.default_rng(seed)
    thetas = [np.clip(np.zeros(model.nv), lo, hi),
              np.clip(np.where(np.arange(model.nv) % 2 == 0, -0.4, 0.4), lo, hi)]
    thetas += list(lo + (hi - lo) * rng.random((samples, model.nv)))

    def jacobian(theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        q = pin.integrate(model, q0, theta)
        J = pin.computeFrameJacobian(model, data, q, frame_id, pin.LOCAL_WORLD_ALIGNED)
        return q, J.reshape(6, model.nv)  # a 6-vector from the bindings when nv == 1

    # Which rows: 6-D where some sample reaches rank 6, else the position rank reached.
    tol = RANK_TOL * length
    rank6 = rankp = 0
    cached = []
    for theta in thetas:
        cached.append(jacobian(theta))
        J = cached[-1][1]
        J6 = np.vstack([J[:3], length * J[3:]])
        rank6 = max(rank6, int(np.sum(np.linalg.svd(J6, compute_uv=False) > tol)))
        rankp = max(rankp, int(np.sum(np.linalg.svd(J[:3], compute_uv=False) > tol)))
    pose = model.nv >= 6 and rank6 == 6
    rank = 6 if pose else max(rankp, 1)

    evaluations = 0

    sigma_cap = math.inf  # the first pass maximises σ; the second, σ capped, least gravity

    def score(theta: np.ndarray, qj: tuple[np.ndarray, np.ndarray] | None = None,
              ) -> tuple[float, float, float]:
        """(feasible, min(σ, cap), −gravity): compared lexicographically, larger is better."""
        nonlocal evaluations
        evaluations += 1
        q, J = jacobian(theta) if qj is None else qj
        rows = np.vstack([J[:3], length * J[3:]]) if pose else J[:3]
        sv = np.linalg.svd(rows, compute_uv=False)
        sigma = float(sv[rank - 1]) if sv.size >= rank else 0.0
        g = pin.computeGeneralizedGravity(model, data, q)
        load = float(np.max(np.abs(g) / limit))
        feasible = load <= gravity_fraction
        return (1.0 if feasible else 0.0, min(sigma, sigma_cap) if feasible else -load, -load)

    def refine(starts: list[np.ndarray]) -> tuple[np.ndarray, tuple[float, float, float]]:
        """Pattern search (coordinate steps 0.2 halved to 0.025) from each start; the best."""
        best_theta, best = starts[0], score(starts[0])
        for theta in starts:
            theta, s = theta.copy(), score(theta)
            step = 0.2  # [rad or m]
            while step >= 0.02:
                improved = False
                for k in range(model.nv):
                    for sign in (1.0, -1.0):
                        trial = theta.copy()
                        trial[k] = min(max(trial[k] + sign * step, lo[k]), hi[k])
                        if trial[k] == theta[k]:
                            continue
                        st = score(trial)
                        if st > s:
                            theta, s, improved = trial, st, True
                if not improved:
                    step /= 2
            if s > best:
                best_theta, best = theta, s
        return best_theta, best

    scored = sorted(((score(t, qj), i) for i, (t, qj) in enumerate(zip(thetas, cached))),
                    reverse=True)
    best_theta, best = refine([thetas[i] for _, i in scored[:REFINED]])
    if best[0] > 0.0:  # feasible: keep SIGMA_KEEP of its σ, then unload
        sigma_cap = SIGMA_KEEP * best[1]
        best_theta, _ = refine([best_theta])
    q = pin.integrate(model, q0, best_theta)
    _, J = jacobian(best_theta)
    rows = np.vstack([J[:3], length * J[3:]]) if pose else J[:3]
    sigma = float(np.linalg.svd(rows, compute_uv=False)[rank - 1])
    g = np.abs(pin.computeGeneralizedGravity(model, data, q)) / limit
    k = int(np.argmax(g))
    return Home(q=q, sigma_min=sigma, rows="pose" if pose else "position", rank=rank,
                length=length, gravity=float(g[k]), gravity_joint=_dof_names(model)[k],
                evaluations=evaluations)


def _tangent_bounds(model: pin.Model) -> tuple[np.ndarray, np.ndarray]:
    """Bounds of the search in tangent coordinates from the neutral configuration (nv,)."""
    lo, hi = np.zeros(model.nv), np.zeros(model.nv)
    for j in range(1, model.njoints):
        joint = model.joints[j]
        if joint.nv != 1:
            continue  # multi-DOF joints stay neutral
        iv, iq = joint.idx_v, joint.idx_q
        kind = joint.shortname()
        prismatic = kind.startswith("JointModelP")
        if joint.nq == 1:
            low, up = float(model.lowerPositionLimit[iq]), float(model.upperPositionLimit[iq])
            if abs(low) < _BIG and abs(up) < _BIG and up > low:
                margin = HOME_LIMIT_MARGIN * (up - low)
                low, up = low + margin, up - margin
                if not prismatic and up - low > 2 * math.pi:  # one turn is every posture
                    mid = min(max(0.0, low + math.pi), up - math.pi)
                    low, up = mid - math.pi, mid + math.pi
                lo[iv], hi[iv] = low, up
                continue
        span = _UNLIMITED_PRISMATIC if prismatic else _UNLIMITED_REVOLUTE
        lo[iv], hi[iv] = -span, span
    return lo, hi


def _dof_names(model: pin.Model) -> list[str]:
    """The joint name of each velocity coordinate (nv,)."""
    names = [""] * model.nv
    for j in range(1, model.njoints):
        for k in range(model.idx_vs[j], model.idx_vs[j] + model.nvs[j]):
            names[k] = model.names[j]
    return names
