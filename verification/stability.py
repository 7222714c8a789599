"""Stability analysis of the linearised and the nonlinear closed loop.

* :func:`modal_table` — eigenvalues with damping ratio and natural frequency (continuous; discrete ones are
  mapped through ``s = ln(z) / T``).
* :func:`loop_margins` — loop-at-a-time margins at the six break points of
  :data:`verification.linearise.BREAK_POINTS`: with every other loop closed, the loop transfer
  ``L_i = -T_i / (1 + T_i)`` where ``T_i`` is the closed-loop transfer from an injection at the break point
  to the signal before it; gain margin at the phase crossovers, phase margin at the gain crossovers, delay
  margin ``PM / w_c``.
* :func:`lqr_comparison` — an LQR (Bryson weights) on the same open-loop linearisation.
* :func:`lyapunov` — ``A^T P + P A = -I`` (and the discrete ``A^T P A - P = -I``), with the check that ``P``
  is positive definite.
* :func:`region_of_attraction` — sampled initial roll/pitch (and body rates) simulated through the full
  nonlinear closed loop (the project's rigid-body model, motors with saturation, the discrete controller).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla

from swarm.agents import control as law
from swarm.agents.step_metrics import step_metrics
from swarm.world import rigid_body as rb_mod
from swarm.world.airframe import Airframe
from verification.linearise import BREAK_POINTS, LinearModel, LoopModel

GAIN_MARGIN_TARGET_DB = 6.0
PHASE_MARGIN_TARGET_DEG = 45.0


def modal_table(eigenvalues: np.ndarray, dt: float | None = None) -> list[dict]:
    """One row per eigenvalue: value, |z| (discrete), equivalent s, natural frequency, damping ratio."""
    rows = []
    for lam in sorted(np.asarray(eigenvalues, dtype=complex), key=lambda z: (-z.real, abs(z.imag))):
        s = lam if dt is None else (np.log(lam) / dt if abs(lam) > 0 else complex(-np.inf))
        wn = abs(s)
        zeta = -s.real / wn if wn > 0 and np.isfinite(wn) else 1.0
        row = {"real": lam.real, "imag": lam.imag, "natural_frequency_rad_s": wn, "damping_ratio": zeta}
        if dt is not None:
            row["magnitude"] = abs(lam)
        rows.append(row)
    return rows


def frequency_response(loop: LoopModel, omega: np.ndarray) -> np.ndarray:
    """(len(omega), n_out, n_in) frequency response of ``d -> s``."""
    n = loop.A.shape[0]
    eye = np.eye(n)
    out = np.empty((len(omega), loop.C.shape[0], loop.B.shape[1]), dtype=complex)
    for k, w in enumerate(omega):
        z = np.exp(1j * w * loop.dt) if loop.dt else 1j * w
        out[k] = loop.C @ np.linalg.solve(z * eye - loop.A, loop.B) + loop.D
    return out


@dataclass(frozen=True)
class Margins:
    """Loop-at-a-time margins of one break point (inf: no crossing)."""

    loop: str
    gain_margin_db: float
    gain_margin_freq_rad_s: float
    phase_margin_deg: float
    crossover_rad_s: float
    delay_margin_s: float
    gain_reduction_db: float = -math.inf

    @property
    def passed(self) -> bool:
        return (
            self.gain_margin_db >= GAIN_MARGIN_TARGET_DB and self.phase_margin_deg >= PHASE_MARGIN_TARGET_DEG
        )

    def to_dict(self) -> dict:
        return {
            "loop": self.loop,
            "gain_margin_db": self.gain_margin_db,
            "gain_margin_freq_rad_s": self.gain_margin_freq_rad_s,
            "phase_margin_deg": self.phase_margin_deg,
            "crossover_rad_s": self.crossover_rad_s,
            "delay_margin_s": self.delay_margin_s,
            "gain_reduction_margin_db": self.gain_reduction_db,
            "pass": self.passed,
        }


def frequency_grid(dt: float | None, n: int = 3000) -> np.ndarray:
    top = 0.999 * math.pi / dt if dt else 1e3
    return np.logspace(-3, math.log10(top), n)


def loop_transfers(loop: LoopModel, omega: np.ndarray) -> np.ndarray:
    """(len(omega), 6) broken-loop transfers ``L_i(jw)`` (negative-feedback convention)."""
    resp = frequency_response(loop, omega)
    t = np.stack([resp[:, i, i] for i in range(resp.shape[1])], axis=1)
    return -t / (1.0 + t)


def _interp_crossings(x: np.ndarray, level: float) -> list[int]:
    s = np.sign(x - level)
    return [int(i) for i in np.nonzero(s[:-1] * s[1:] < 0)[0]]


def margins_of(name: str, omega: np.ndarray, lw: np.ndarray) -> Margins:
    """Margins of one broken-loop response ``L(jw)`` on a frequency grid.

    Phase margin: at each gain crossover the angular distance of ``L`` from -180 degrees (modulo 360; the
    closed loop's stability itself comes from the eigenvalues), the smallest over crossovers. Gain margin: the
    smallest ``-20 log10 |L|`` over the phase crossovers where ``|L| < 1`` (how much the gain may grow);
    :attr:`Margins.gain_reduction_db` keeps the crossings where ``|L| > 1`` (how much it may shrink, <= 0).
    """
    mag_db = 20 * np.log10(np.maximum(np.abs(lw), 1e-300))
    phase = np.degrees(np.unwrap(np.angle(lw)))
    pm, wc = math.inf, math.nan
    for i in _interp_crossings(mag_db, 0.0):
        f = mag_db[i] / (mag_db[i] - mag_db[i + 1])
        ph = phase[i] + f * (phase[i + 1] - phase[i])
        w = omega[i] * (omega[i + 1] / omega[i]) ** f
        margin = abs(((ph + 180.0) + 180.0) % 360.0 - 180.0)
        if margin < pm:
            pm, wc = margin, w
    gm, wg, gr = math.inf, math.nan, -math.inf
    kmin, kmax = math.floor((phase.min() + 180) / 360) - 1, math.ceil((phase.max() + 180) / 360) + 1
    for k in range(kmin, kmax + 1):
        level = -180.0 + 360.0 * k
        for i in _interp_crossings(phase, level):
            f = (level - phase[i]) / (phase[i + 1] - phase[i])
            g = -(mag_db[i] + f * (mag_db[i + 1] - mag_db[i]))
            if 0 <= g < gm:
                gm, wg = g, omega[i] * (omega[i + 1] / omega[i]) ** f
            elif g < 0:
                gr = max(gr, g)
    delay = math.radians(pm) / wc if math.isfinite(pm) and wc > 0 else math.inf
    return Margins(name, float(gm), float(wg), float(pm), float(wc), float(delay), float(gr))


def loop_margins(loop: LoopModel, omega: np.ndarray | None = None) -> list[Margins]:
    """Margins at the six break points of a closed loop (continuous or discrete)."""
    omega = frequency_grid(loop.dt) if omega is None else omega
    lw = loop_transfers(loop, omega)
    return [margins_of(BREAK_POINTS[i], omega, lw[:, i]) for i in range(lw.shape[1])]


# ------------------------------------------------------------------------------------------------------
# Lyapunov
# ------------------------------------------------------------------------------------------------------
def lyapunov(a: np.ndarray, dt: float | None = None) -> dict:
    """Solve the Lyapunov equation with ``Q = I`` and check that ``P`` is positive definite."""
    q = np.eye(a.shape[0])
    p = sla.solve_discrete_lyapunov(a.T, q) if dt else sla.solve_continuous_lyapunov(a.T, -q)
    p = 0.5 * (p + p.T)
    eig = np.linalg.eigvalsh(p)
    if dt:
        residual = np.abs(a.T @ p @ a - p + q).max()
    else:
        residual = np.abs(a.T @ p + p @ a + q).max()
    return {
        "equation": "A^T P A - P = -I" if dt else "A^T P + P A = -I",
        "min_eigenvalue_P": float(eig.min()),
        "max_eigenvalue_P": float(eig.max()),
        "residual": float(residual),
        "positive_definite": bool(eig.min() > 0 and np.all(np.isfinite(eig))),
        "P": p,
    }


# ------------------------------------------------------------------------------------------------------
# LQR comparison
# ------------------------------------------------------------------------------------------------------
def bryson_weights(airframe: Airframe) -> tuple[np.ndarray, np.ndarray]:
    """Q, R by Bryson's rule: 1 / (acceptable deviation)^2 per state and input.

    Deviations: position 0.5 m, angles 0.1 rad, velocity 1 m/s, rates 1 rad/s, rotor speeds 10 % of the
    maximum; inputs 10 % of the maximum rotor speed.
    """
    wmax = airframe.propulsion.max_rotor_speed_rad_s
    dev = np.array([0.5] * 3 + [0.1] * 3 + [1.0] * 3 + [1.0] * 3 + [0.1 * wmax] * 4)
    return np.diag(1.0 / dev**2), np.eye(4) / (0.1 * wmax) ** 2


def lqr_comparison(airframe: Airframe, plant: LinearModel, pid_loop: LoopModel) -> dict:
    """LQR on the plant linearisation versus the PID loop: poles and linear step metrics.

    ``plant`` maps rotor commands to the 12 measured states (its extra states are the motors);
    ``pid_loop`` is the assembled continuous PID closed loop (plant states first, then integrators and
    filters). Responses: a 1 m x-position step and recovery from a 0.2 rad roll.
    """
    q, r = bryson_weights(airframe)
    c = plant.C
    n = plant.A.shape[0]
    motor_idx = [i for i in range(n) if np.abs(c[:, i]).max() == 0]
    t_map = np.vstack([c, np.eye(n)[motor_idx]])
    p = sla.solve_continuous_are(plant.A, plant.B, t_map.T @ q @ t_map, r)
    k = np.linalg.solve(r, plant.B.T @ p)
    a_lqr = plant.A - plant.B @ k
    t = np.linspace(0.0, 30.0, 1501)
    phi_dt = t[1] - t[0]
    c_pinv = np.linalg.pinv(c)

    def response(a, x0, idx):
        phi = sla.expm(a * phi_dt)
        xs = np.empty((len(t), len(x0)))
        xs[0] = x0
        for i in range(1, len(t)):
            xs[i] = phi @ xs[i - 1]
        return xs[:, :n] @ c[idx]

    steps = {}
    for label, idx, unit in (("x position, 1 m step", 0, "m"), ("roll, 0.2 rad initial error", 3, "rad")):
        y0 = np.zeros(12)
        y0[idx] = -1.0 if idx == 0 else 0.2
        xp0 = c_pinv @ y0
        xc0 = np.zeros(pid_loop.A.shape[0] - n)
        if idx == 3:
            xc0[4 + 1] = 0.2  # the roll derivative filter starts at the measurement
        res = {}
        for name, a, x0 in (("lqr", a_lqr, xp0), ("pid", pid_loop.A, np.concatenate([xp0, xc0]))):
            y = response(a, x0, idx)
            res[name] = step_metrics(t, y, 0.0, signal=label, unit=unit).to_dict()
        steps[label] = res
    return {
        "weights": "Bryson's rule: position 0.5 m, angles 0.1 rad, velocity 1 m/s, rates 1 rad/s, rotor speeds and "
        "commands 10 % of the maximum",
        "gain": k,
        "lqr_eigenvalues": np.linalg.eigvals(a_lqr),
        "lqr_max_real": float(np.linalg.eigvals(a_lqr).real.max()),
        "pid_max_real": float(np.linalg.eigvals(pid_loop.A).real.max()),
        "steps": steps,
    }


# ------------------------------------------------------------------------------------------------------
# region of attraction
# ------------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RoaResult:
    radii_deg: np.ndarray
    initial_rpy: np.ndarray
    initial_rates: np.ndarray
    success: np.ndarray
    estimate_deg: float
    horizon_s: float
    method: str

    def to_dict(self) -> dict:
        return {
            "estimate_deg": self.estimate_deg,
            "radii_deg": self.radii_deg,
            "samples": int(self.success.size),
            "returned": int(self.success.sum()),
            "horizon_s": self.horizon_s,
            "method": self.method,
        }


def simulate_nonlinear(
    airframe: Airframe,
    gains: law.ControlGains,
    states: np.ndarray,
    setpoint: law.Setpoint,
    horizon_s: float,
    substeps: int = 4,
    record: bool = False,
):
    """Vectorised nonlinear closed loop: RK4 plant + motors, discrete controller at its rate, N drones at once.

    Returns the final states and rotor speeds (and per-period records when ``record``).
    """
    rb = rb_mod.RigidBodyParams.from_airframe(airframe)
    params = law.ControlParams.from_airframe(airframe)
    n = states.shape[0]
    x = np.array(states, dtype=float)
    w = np.tile(params.trim_rotor_speed_rad_s, (n, 1))
    cs = law.ControllerState.zeros(n)
    dt = gains.period_s
    steps = int(round(horizon_s / dt))
    log = []
    for _ in range(steps):
        cs, cmd = law.step(gains, params, cs, x, setpoint)
        if record:
            log.append((x.copy(), w.copy(), cmd.copy()))
        for _ in range(substeps):
            x, w = rb_mod.rk4_step(rb, x, w, cmd, dt / substeps)
        bad = ~np.all(np.isfinite(x), axis=1) | (np.abs(x[:, 3:5]).max(axis=1) > 1.4)
        x[bad] = np.nan  # diverged or near the Euler singularity: mark and stop evolving
        x[bad] = np.where(np.isnan(x[bad]), 1e3, x[bad])
    return (x, w, log) if record else (x, w)


def region_of_attraction(
    airframe: Airframe,
    gains: law.ControlGains,
    *,
    seed: int = 0,
    radii_deg: np.ndarray | None = None,
    directions: int = 12,
    max_rate_rad_s: float = 1.0,
    horizon_s: float = 10.0,
) -> RoaResult:
    """Estimate the region of attraction of hover in roll/pitch.

    Method: for each radius ``r`` (degrees of tilt), ``directions`` initial attitudes evenly spaced on the
    circle ``roll^2 + pitch^2 = r^2`` (random phase), random yaw in +-r, and body rates uniform in the ball of
    radius ``max_rate_rad_s`` (seeded). Each is flown through the full nonlinear closed loop (rigid body,
    motor lag and saturation, discrete controller in position-hold mode) for ``horizon_s``. A sample
    *returns to hover* if at the end roll and pitch are within 2 degrees, body rates within 0.2 rad/s and
    position within 3 m of the hold point. The estimate is the largest ``r`` up to which every sample returns.
    """
    rng = np.random.default_rng(seed)
    radii = np.arange(5.0, 91.0, 5.0) if radii_deg is None else np.asarray(radii_deg, dtype=float)
    rpy, rates = [], []
    for r in radii:
        phase = rng.uniform(0, 2 * np.pi)
        ang = phase + 2 * np.pi * np.arange(directions) / directions
        rr = np.radians(r)
        yaw = rng.uniform(-rr, rr, directions)
        rpy.append(np.stack([rr * np.cos(ang), rr * np.sin(ang), yaw], axis=1))
        d = rng.normal(size=(directions, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        rates.append(d * max_rate_rad_s * rng.uniform(0, 1, (directions, 1)) ** (1 / 3))
    rpy, rates = np.concatenate(rpy), np.concatenate(rates)
    n = rpy.shape[0]
    hold = np.array([0.0, 0.0, 20.0])
    states = rb_mod.hover_state(n, hold)
    states[:, 3:6] = rpy
    states[:, 9:12] = rates
    sp = law.Setpoint.position(np.tile(hold, (n, 1)))
    final, _ = simulate_nonlinear(airframe, gains, states, sp, horizon_s)
    ok = (
        np.all(np.isfinite(final), axis=1)
        & (np.abs(final[:, 3:5]).max(axis=1) < np.radians(2.0))
        & (np.abs(final[:, 9:12]).max(axis=1) < 0.2)
        & (np.linalg.norm(final[:, 0:3] - hold, axis=1) < 3.0)
    )
    per_radius = ok.reshape(len(radii), directions).all(axis=1)
    estimate = 0.0
    for r, good in zip(radii, per_radius):
        if not good:
            break
        estimate = float(r)
    method = (
        f"{directions} initial tilts per radius on roll^2 + pitch^2 = r^2 (r = {radii[0]:g}-{radii[-1]:g} deg, "
        f"step {radii[1] - radii[0]:g}), random yaw within +-r, body rates uniform in a {max_rate_rad_s:g} rad/s ball "
        f"(seed {seed}); full nonlinear closed loop (rigid body, motor lag and saturation, discrete controller, "
        f"position hold) for {horizon_s:g} s; returned = roll, pitch within 2 deg, rates within 0.2 rad/s, position "
        "within 3 m; estimate = largest r up to which every sample returned"
    )
    return RoaResult(radii, rpy, rates, ok, estimate, horizon_s, method)
