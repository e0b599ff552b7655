"""Trajectory tracker: turns planner poses into bus controls (nuPlan's two-stage LQR idea).

A planner returns ``(B, 80, 3)`` rear-axle poses ``[x, y, yaw]`` at ``t + dt * k``,
``k = 1..80``, without velocities. ``LQRTracker.track`` turns them into actions
``[accel (m/s²), steer_rate (rad/s)]`` for ``dtccl.sim.dynamics.KinematicBicycle``:

1. Reference (``trajectory_reference``): signed arc lengths between consecutive poses (the
   chord projected on the mid heading, divided by ``sinc(dyaw / 2)``; backward steps count as
   standing still), a least-squares quadratic fit of the first ``fit_steps`` stations giving
   the reference station, speed and acceleration *now* (robust to a noisy first pose), a
   virtual pose 0 at time ``t`` extrapolated backwards, per-segment speeds and curvatures
   (yaw change over arc length in a small window, so standing segments stay finite).
2. The ego is located on the reference: nearest pose, then a second-order local expansion
   (along-track ``xi``, lateral ``e_y``, heading error ``e_yaw``) and a fractional time index.
3. Longitudinal LQR (time-invariant, ``scipy.linalg.solve_discrete_are``): state
   [station error (m), speed error (m/s), accel error (m/s²)], input jerk (m/s³); the
   command is ``a + dt * jerk``. A stop mode holds the bus at exactly ``v = 0``.
4. Lateral finite-horizon LQR with preview (batched affine backward Riccati recursion over
   ``preview_steps``): state [lateral error (m), heading error (rad), steer (rad)], input
   steer rate (rad/s), the kinematic bicycle linearised about the previewed reference speed
   and curvature; the previewed reference steer enters as an affine term, so the bus starts
   steering into a curve before it reaches it.

Costs are per ``dt`` step; all of it is batched over ``B`` (the only Python loops run over the
preview steps and, in ``simulate_tracking``, over time).

``simulate_tracking`` closes the loop on a fixed trajectory for tests and benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import NamedTuple

import numpy as np
from scipy.linalg import solve_discrete_are

from dtccl import DT, TRAJECTORY_STEPS
from dtccl.geometry import FloatArray, wrap_angle
from dtccl.sim.dynamics import DynamicsModel
from dtccl.vehicle import BUS, VehicleParams
from dtccl.world.scenes.types import EGO_A, EGO_STATE_DIM, EGO_STEER, EGO_V, EGO_YAW


@dataclass(frozen=True)
class LQRTrackerConfig:
    """Weights and thresholds of ``LQRTracker`` (units in the comments).

    LQR costs are per 0.1 s step on the squared errors; only their ratios matter.
    """

    # Reference extraction.
    fit_steps: int = 10  # poses in the quadratic station fit (1 s at 10 Hz)
    curvature_half_window: int = 1  # segments on each side in the curvature ratio
    min_curvature_arc: float = 0.05  # m, arc-length floor of that ratio (standing poses)
    # Longitudinal LQR: state [station (m), speed (m/s), accel (m/s²)] error, input jerk.
    q_station: float = 0.5
    q_speed: float = 2.0
    q_accel: float = 0.5
    r_jerk: float = 0.2
    max_station_error: float = 3.0  # m, clip so a badly timed trajectory cannot yank the bus
    # Lateral LQR: state [lateral (m), heading (rad), steer (rad)] error, input steer rate.
    q_lateral: float = 1.0
    q_heading: float = 4.0
    q_steer: float = 0.2
    r_steer_rate: float = 1.0
    terminal_factor: float = 5.0  # terminal cost = terminal_factor * Q
    preview_steps: int = 20  # steps (2 s at 10 Hz)
    # Stopping: when the reference's mean speed over the next stop_window_steps and the ego's
    # speed are both below stop_speed, brake to v = 0 and hold.
    stop_speed: float = 0.2  # m/s
    stop_window_steps: int = 10  # steps (1 s)
    stop_gain: float = 2.0  # 1/s, accel = -stop_gain * v ...
    stop_min_decel: float = 0.5  # m/s², ... but at least this (or v / dt) so v reaches 0

    def __post_init__(self) -> None:
        for name in ("fit_steps", "preview_steps", "stop_window_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"LQRTrackerConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.fit_steps < 3:
            raise ValueError(f"LQRTrackerConfig.fit_steps must be >= 3, got {self.fit_steps}")
        if self.curvature_half_window < 0:
            raise ValueError("LQRTrackerConfig.curvature_half_window must be >= 0")
        for name in (
            "min_curvature_arc",
            "r_jerk",
            "r_steer_rate",
            "max_station_error",
            "terminal_factor",
        ):
            if getattr(self, name) <= 0:
                raise ValueError(f"LQRTrackerConfig.{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "q_station",
            "q_speed",
            "q_accel",
            "q_lateral",
            "q_heading",
            "q_steer",
            "stop_speed",
            "stop_gain",
            "stop_min_decel",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"LQRTrackerConfig.{name} must be >= 0, got {getattr(self, name)}")


class TrajectoryReference(NamedTuple):
    """Reference derived from poses ``(B, K, 3)``; index 0 is a virtual pose at time ``t``.

    - ``poses (B, K + 1, 3)``: [x, y, yaw] at ``t + dt * k``, ``k = 0..K``
    - ``station (B, K + 1)``: arc length from pose 0 (m), non-decreasing
    - ``seg_speed (B, K)``: speed over segment ``k -> k + 1`` (m/s, >= 0)
    - ``seg_curvature (B, K)``: curvature over segment ``k -> k + 1`` (1/m)
    - ``speed (B,)``, ``accel (B,)``: fitted reference speed (m/s) and accel (m/s²) at ``t``
    """

    poses: FloatArray
    station: FloatArray
    seg_speed: FloatArray
    seg_curvature: FloatArray
    speed: FloatArray
    accel: FloatArray


def _arc_lengths(poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Signed arc length ``(B, K - 1)`` and yaw change ``(B, K - 1)`` between poses."""
    dyaw = wrap_angle(np.diff(poses[..., 2], axis=-1))
    heading = poses[..., :-1, 2] + 0.5 * dyaw
    d = np.diff(poses[..., :2], axis=-2)
    along = d[..., 0] * np.cos(heading) + d[..., 1] * np.sin(heading)
    return along / np.sinc(dyaw / (2.0 * np.pi)), dyaw


@lru_cache(maxsize=16)
def _fit_matrix(steps: int, dt: float) -> FloatArray:
    """``(3, steps)`` least-squares map from stations at ``dt * (1..steps)`` to (s0, v0, a0)."""
    t = dt * np.arange(1, steps + 1)
    design = np.stack([np.ones_like(t), t, 0.5 * t**2], axis=1)
    return np.linalg.pinv(design)


def trajectory_reference(
    trajectories: FloatArray,
    dt: float = DT,
    params: VehicleParams = BUS,
    config: LQRTrackerConfig | None = None,
) -> TrajectoryReference:
    """Speeds, curvatures and stations of pose trajectories ``(B, K, 3)``, ``K >= 3``.

    Steps that move backwards along the pose heading count as standing still (the bus does
    not reverse). The reference speed and acceleration at time ``t`` come from a quadratic
    least-squares fit ``s(t') = s0 + v0 t' + a0 t'^2 / 2`` of the first ``fit_steps``
    stations; pose 0 is placed ``-s0`` metres behind pose 1 along a constant-curvature arc.
    """
    cfg = config or LQRTrackerConfig()
    traj = np.asarray(trajectories, dtype=np.float64)
    b, k = traj.shape[:2]
    if k < 3:
        raise ValueError(f"trajectories need at least 3 poses, got {k}")
    ds, dyaw = _arc_lengths(traj)  # (B, K-1) signed
    # Monotone station: the running maximum of the signed arc length, so backward steps
    # count as standing still and jitter around a standstill does not add up to motion.
    signed = np.concatenate([np.zeros((b, 1)), np.cumsum(ds, axis=1)], axis=1)  # (B, K)
    station = np.maximum.accumulate(signed, axis=1)
    ds = np.diff(station, axis=1)
    m = min(cfg.fit_steps, k)
    s0, v0, a0 = (station[:, :m] @ _fit_matrix(m, dt).T).T
    back = np.clip(-s0, 0.0, None)  # m from pose 0 to pose 1
    v0 = np.maximum(v0, 0.0)
    # Pose 0: continue the first segment's curvature backwards over `back` metres.
    k1 = dyaw[:, 0] / np.maximum(ds[:, 0], cfg.min_curvature_arc)
    dyaw0 = k1 * back
    heading0 = traj[:, 0, 2] - 0.5 * dyaw0
    chord0 = back * np.sinc(dyaw0 / (2.0 * np.pi))
    pose0 = np.stack(
        [
            traj[:, 0, 0] - chord0 * np.cos(heading0),
            traj[:, 0, 1] - chord0 * np.sin(heading0),
            wrap_angle(traj[:, 0, 2] - dyaw0),
        ],
        axis=1,
    )
    poses = np.concatenate([pose0[:, None], traj], axis=1)  # (B, K+1, 3)
    seg_ds = np.concatenate([back[:, None], ds], axis=1)  # (B, K)
    seg_dyaw = np.concatenate([dyaw0[:, None], dyaw], axis=1)
    station = np.concatenate([np.zeros((b, 1)), np.cumsum(seg_ds, axis=1)], axis=1)
    # Curvature: yaw change over arc length in a window of 2w + 1 segments (ratio of sums).
    w = cfg.curvature_half_window
    cs_ds = np.concatenate([np.zeros((b, 1)), np.cumsum(seg_ds, axis=1)], axis=1)
    cs_dy = np.concatenate([np.zeros((b, 1)), np.cumsum(seg_dyaw, axis=1)], axis=1)
    idx = np.arange(k)
    lo, hi = np.clip(idx - w, 0, k), np.clip(idx + w + 1, 0, k)
    arc = np.maximum(cs_ds[:, hi] - cs_ds[:, lo], cfg.min_curvature_arc)
    kappa_max = np.tan(params.max_steer) / params.wheelbase
    curvature = np.clip((cs_dy[:, hi] - cs_dy[:, lo]) / arc, -kappa_max, kappa_max)
    return TrajectoryReference(poses, station, seg_ds / dt, curvature, v0, a0)


def poses_to_states(
    trajectories: FloatArray, dt: float = DT, params: VehicleParams = BUS
) -> FloatArray:
    """Estimate full ego states ``(B, K, 6)`` (``EGO_*`` channels) from poses ``(B, K, 3)``.

    ``v`` (m/s) at pose ``k`` is the mean of the adjacent segment speeds, ``a`` (m/s²) its
    central difference (one-sided at the ends), ``steer = atan(L * curvature)`` (rad) with the
    curvature of the adjacent segments averaged; see ``trajectory_reference``.
    """
    ref = trajectory_reference(trajectories, dt, params)
    traj = np.asarray(trajectories, dtype=np.float64)
    seg_v, seg_k = ref.seg_speed, ref.seg_curvature  # (B, K); segment j ends at pose j
    nxt_v = np.concatenate([seg_v[:, 1:], seg_v[:, -1:]], axis=1)
    nxt_k = np.concatenate([seg_k[:, 1:], seg_k[:, -1:]], axis=1)
    out = np.empty(traj.shape[:2] + (EGO_STATE_DIM,))
    out[..., :3] = traj
    out[..., EGO_V] = 0.5 * (seg_v + nxt_v)
    out[..., EGO_A] = np.gradient(out[..., EGO_V], dt, axis=1)
    out[..., EGO_STEER] = np.arctan(params.wheelbase * 0.5 * (seg_k + nxt_k))
    return out


def _interp_index(values: FloatArray, index: FloatArray) -> FloatArray:
    """Linear interpolation of ``values (B, K)``, ``K >= 2``, at fractional ``index (B, N)``.

    ``index`` is clamped to ``[0, K - 1]``.
    """
    k = values.shape[1]
    index = np.clip(index, 0.0, k - 1.0)
    i0 = np.minimum(index.astype(np.intp), k - 2)  # floor, index >= 0
    frac = index - i0
    rows = np.arange(values.shape[0])[:, None]
    v0 = values[rows, i0]
    return v0 + frac * (values[rows, i0 + 1] - v0)


@lru_cache(maxsize=16)
def _longitudinal_gain(dt: float, q: tuple[float, float, float], r: float) -> FloatArray:
    """Infinite-horizon LQR gain ``(3,)`` for [station, speed, accel] errors, jerk input.

    Matches the semi-implicit bicycle: ``a' = a + dt j``, ``v' = v + dt a'``,
    ``s' = s + dt v'``.
    """
    a = np.array([[1.0, dt, dt * dt], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    b = np.array([[dt**3], [dt * dt], [dt]])
    qm, rm = np.diag(q), np.array([[r]])
    p = solve_discrete_are(a, b, qm, rm)
    return np.linalg.solve(rm + b.T @ p @ b, b.T @ p @ a)[0]


class LQRTracker:
    """Two-stage (longitudinal + lateral) LQR tracker for the kinematic bicycle; stateless.

    ``track(states (B, 6), trajectories (B, K, 3), dt) -> actions (B, 2)`` with ``K >= 3``
    (80 from a planner); see the module docstring for the method and ``LQRTrackerConfig``
    for the weights.
    """

    def __init__(self, params: VehicleParams = BUS, config: LQRTrackerConfig | None = None) -> None:
        self.params = params
        self.config = config or LQRTrackerConfig()

    def track(self, states: FloatArray, trajectories: FloatArray, dt: float = DT) -> FloatArray:
        """Actions ``(B, 2)`` [accel (m/s²), steer_rate (rad/s)], clipped to the limits."""
        states = np.asarray(states, dtype=np.float64)
        traj = np.asarray(trajectories, dtype=np.float64)
        if states.ndim != 2 or states.shape[1] != EGO_STATE_DIM:
            raise ValueError(f"states has shape {states.shape}, want (B, {EGO_STATE_DIM})")
        if traj.ndim != 3 or traj.shape[0] != states.shape[0] or traj.shape[2] != 3:
            raise ValueError(f"trajectories has shape {traj.shape}, want ({states.shape[0]}, K, 3)")
        if not (np.all(np.isfinite(states)) and np.all(np.isfinite(traj))):
            raise ValueError("states or trajectories hold non-finite values")
        if not dt > 0:
            raise ValueError(f"dt must be > 0, got {dt}")
        cfg, p = self.config, self.params
        ref = trajectory_reference(traj, dt, p, cfg)
        b, k1 = ref.poses.shape[:2]  # k1 = K + 1 poses, K segments
        rows = np.arange(b)

        # Locate the ego: nearest reference pose, then a local second-order expansion.
        rel = states[:, None, :2] - ref.poses[..., :2]  # (B, K+1, 2)
        near = np.argmin(np.einsum("bki,bki->bk", rel, rel), axis=1)  # (B,)
        pose = ref.poses[rows, near]
        c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
        dx, dy = rel[rows, near, 0], rel[rows, near, 1]
        xi = c * dx + s * dy  # along-track (m), + = ahead of the nearest pose
        eta = -s * dx + c * dy  # lateral (m), + = left
        seg = np.clip(np.where(xi >= 0, near, near - 1), 0, k1 - 2)  # segment holding the ego
        kappa = ref.seg_curvature[rows, seg]
        seg_len = ref.seg_speed[rows, seg] * dt
        e_y = eta - 0.5 * kappa * xi**2
        e_yaw = wrap_angle(states[:, EGO_YAW] - (pose[:, 2] + kappa * xi))
        index = np.clip(near + xi / np.maximum(seg_len, 1e-6), near - 1.0, near + 1.0)
        index = np.clip(np.where(seg_len > 1e-6, index, near), 0.0, k1 - 1.0)  # (B,) time index

        accel, stop = self._longitudinal(states, ref, ref.station[rows, near] + xi, dt)
        steer_rate = self._lateral(states, ref, index, e_y, e_yaw, dt)
        steer_rate = np.where(stop, 0.0, steer_rate)
        # Keep the commanded steer inside its limit (the model would clip it anyway).
        steer = states[:, EGO_STEER]
        steer_rate = np.clip(steer_rate, (-p.max_steer - steer) / dt, (p.max_steer - steer) / dt)
        actions = np.stack([accel, steer_rate], axis=1)
        low = np.array([-p.max_decel, -p.max_steer_rate])
        high = np.array([p.max_accel, p.max_steer_rate])
        return np.clip(actions, low, high)

    def _longitudinal(
        self, states: FloatArray, ref: TrajectoryReference, ego_station: FloatArray, dt: float
    ) -> tuple[FloatArray, np.ndarray]:
        """Accel command ``(B,)`` (m/s²) and the stop-mode mask ``(B,)``."""
        cfg = self.config
        v, a = states[:, EGO_V], states[:, EGO_A]
        gain = _longitudinal_gain(
            float(dt), (cfg.q_station, cfg.q_speed, cfg.q_accel), cfg.r_jerk
        )  # (3,)
        e_s = np.clip(
            ego_station - ref.station[:, 0], -cfg.max_station_error, cfg.max_station_error
        )
        err = np.stack([e_s, v - ref.speed, a - ref.accel], axis=1)  # (B, 3)
        accel = a - dt * (err @ gain)
        # Stop mode: the reference stands still for the next stop_window_steps and so (almost)
        # does the bus: brake to exactly v = 0 and hold there (accel 0 once stopped).
        w = min(cfg.stop_window_steps, ref.station.shape[1] - 1)
        progress = ref.station[:, w] - ref.station[:, 0]  # m over the next w steps
        stop = (progress < cfg.stop_speed * w * dt) & (v < cfg.stop_speed)
        stop_accel = -np.maximum(cfg.stop_gain * v, np.minimum(v / dt, cfg.stop_min_decel))
        return np.where(stop, stop_accel, accel), stop

    def _lateral(
        self,
        states: FloatArray,
        ref: TrajectoryReference,
        index: FloatArray,
        e_y: FloatArray,
        e_yaw: FloatArray,
        dt: float,
    ) -> FloatArray:
        """Steer-rate command ``(B,)`` (rad/s) from a finite-horizon preview LQR.

        Step ``j`` of the preview (``j = 0..N-1``) moves the ego over reference segment
        ``index + j`` at its speed ``v_j`` (m/s) and curvature ``k_j`` (1/m), reference steer
        ``d_j = atan(L k_j)``. The bicycle linearised about ``d_j`` (``g = dt v_j / (L cos^2
        d_j)``), state ``z = [e_y (m), e_yaw (rad), steer (rad)]``, input ``u`` (rad/s)::

            steer' = steer + dt u
            e_yaw' = e_yaw + g (steer' - d_j) - dt v_j k_j^2 e_y
            e_y'   = e_y + dt v_j (e_yaw + e_yaw') / 2

        i.e. ``z' = A_j z + B_j u + w_j``. Cost ``sum_j (z_j - r_j)' Q (z_j - r_j) + r u_j^2``
        with ``r_j = [0, 0, d_{j-1}]`` and ``terminal_factor * Q`` at ``j = N``. The affine LQ
        recursion (``V_j(z) = z' P_j z + 2 p_j' z``)::

            K = B'PA / (r + B'PB),  k = B'(P w + p) / (r + B'PB),  u = -K z - k
            P <- Q + A'PA - (r + B'PB) K'K,  p <- (A - B K)'(P w + p) - Q r_j

        The whole previewed steer profile enters through ``w`` and ``p``, so noise in the
        reference curvature is filtered by the recursion instead of differentiated.
        """
        cfg, p = self.config, self.params
        n = cfg.preview_steps
        b = states.shape[0]
        q = np.diag([cfg.q_lateral, cfg.q_heading, cfg.q_steer])
        steps = index[:, None] + np.arange(n)[None, :]  # (B, N): segment positions
        kappa = _interp_index(ref.seg_curvature, steps)  # (B, N)
        speed = _interp_index(ref.seg_speed, steps)  # (B, N)
        d_ref = np.arctan(p.wheelbase * kappa)  # (B, N)
        hv = dt * speed
        g = hv / (p.wheelbase * np.cos(d_ref) ** 2)
        k2 = kappa**2
        a_mat = np.zeros((b, n, 3, 3))
        a_mat[..., 0, 0] = 1.0 - 0.5 * (hv**2) * k2
        a_mat[..., 0, 1] = hv
        a_mat[..., 0, 2] = 0.5 * hv * g
        a_mat[..., 1, 0] = -hv * k2
        a_mat[..., 1, 1] = 1.0
        a_mat[..., 1, 2] = g
        a_mat[..., 2, 2] = 1.0
        b_vec = np.empty((b, n, 1, 3))  # rows B'
        b_vec[..., 0, 0] = 0.5 * hv * g * dt
        b_vec[..., 0, 1] = g * dt
        b_vec[..., 0, 2] = dt
        w_vec = np.zeros((b, n, 3, 1))
        w_vec[..., 0, 0] = -0.5 * hv * g * d_ref
        w_vec[..., 1, 0] = -g * d_ref
        q_ref = np.zeros((b, n, 3, 1))  # Q r_{j+1}: the steer target after step j is d_j
        q_ref[..., 2, 0] = cfg.q_steer * d_ref
        a_t = np.swapaxes(a_mat, -1, -2)  # (B, N, 3, 3)
        b_col = np.swapaxes(b_vec, -1, -2)  # (B, N, 3, 1)
        pm = np.broadcast_to(cfg.terminal_factor * q, (b, 3, 3))
        pv = -cfg.terminal_factor * q_ref[:, n - 1]  # (B, 3, 1)
        for j in range(n - 1, -1, -1):
            bj = b_vec[:, j]
            pa = pm @ a_mat[:, j]  # (B, 3, 3)
            pw = pm @ w_vec[:, j] + pv  # (B, 3, 1)
            den = cfg.r_steer_rate + bj @ pm @ b_col[:, j]  # (B, 1, 1)
            gain = (bj @ pa) / den  # (B, 1, 3)
            offset = (bj @ pw) / den  # (B, 1, 1)
            if j > 0:
                gain_t = np.swapaxes(gain, 1, 2)
                pm = q + a_t[:, j] @ pa - den * (gain_t @ gain)
                pv = a_t[:, j] @ pw - gain_t * (bj @ pw) - q_ref[:, j - 1]
        z0 = np.stack([e_y, e_yaw, states[:, EGO_STEER]], axis=1)
        return -np.einsum("bi,bi->b", gain[:, 0], z0) - offset[:, 0, 0]


def simulate_tracking(
    states: FloatArray,
    trajectories: FloatArray,
    steps: int,
    model: DynamicsModel,
    tracker: LQRTracker,
    dt: float = DT,
    horizon: int = TRAJECTORY_STEPS,
) -> tuple[FloatArray, FloatArray]:
    """Track one fixed trajectory in closed loop; for tests and benchmarks.

    ``trajectories (B, T, 3)`` holds poses at ``t0 + dt * k``, ``k = 1..T`` (``T`` may exceed
    ``horizon``). At step ``n`` the tracker sees the ``horizon`` poses after ``t0 + dt * n``,
    padded by repeating the last pose (so the reference stops at the end).

    Returns states ``(B, steps + 1, 6)`` (index 0 = ``states``) and actions ``(B, steps, 2)``.
    """
    states = np.asarray(states, dtype=np.float64)
    traj = np.asarray(trajectories, dtype=np.float64)
    b, t = traj.shape[:2]
    idx = np.minimum(np.arange(steps)[:, None] + np.arange(horizon)[None, :], t - 1)
    out = np.empty((b, steps + 1, EGO_STATE_DIM))
    actions = np.empty((b, steps, 2))
    out[:, 0] = states
    for n in range(steps):
        actions[:, n] = tracker.track(out[:, n], traj[:, idx[n]], dt)
        out[:, n + 1] = model.forward(out[:, n], actions[:, n], dt)
    return out, actions


__all__ = [
    "LQRTracker",
    "LQRTrackerConfig",
    "TrajectoryReference",
    "poses_to_states",
    "simulate_tracking",
    "trajectory_reference",
]
