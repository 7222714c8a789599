"""Run every verification check of one airframe and controller and write the report.

Outputs in ``out_dir``: ``report.md``, ``report.html`` (figures embedded as base64 PNG: pole map, Bode plots of
the broken loops, region of attraction) and ``verification.json`` (eigenvalues, ``stable``, margins, LQR,
Lyapunov, region of attraction, requirement rows, and the list of checks with pass/fail).

Checks (all must pass for ``passed``): the Drake linearisation is stable (every real part negative); its
eigenvalues equal the finite-difference linearisation of the project's own dynamics and law (1e-6 relative);
the sampled-data loop is stable (every |z| < 1); every break point meets 6 dB and 45 degrees; the Lyapunov
matrices (continuous and discrete) are positive definite; the region of attraction covers the attitude
command limit. The section 2 requirement rows are reported; they gate the verdict only with
``strict_requirements`` (the reference airframe is not built to the paper's requirements).
"""

from __future__ import annotations

import base64
import html
import io
import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm.agents import control as law
from swarm.io import write_bytes, write_json, write_text
from swarm.world.airframe import Airframe
from verification import linearise as lin
from verification import stability as stab

PARITY_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Check:
    name: str
    passed: bool
    detail: str

    def to_dict(self) -> dict:
        return {"name": self.name, "pass": bool(self.passed), "detail": self.detail}


def requirement_rows(airframe: Airframe) -> list[dict]:
    """The section 2 requirement rows of :mod:`swarm.world.requirements` as name/value/limit/unit/pass."""
    from swarm.world.requirements import requirement_rows as rows

    return [
        {
            "name": r.name,
            "value": r.value,
            "limit": r.limit,
            "unit": r.unit,
            "pass": r.passed,
            "detail": r.detail,
        }
        for r in rows(airframe)
    ]


def analyse(
    airframe: Airframe,
    gains: law.ControlGains,
    *,
    seed: int = 0,
    roa: bool = True,
    strict_requirements: bool = False,
) -> dict:
    """All the numbers of the report (no files written)."""
    result: dict = {"airframe": airframe.name, "gains": gains.name, "gains_notes": gains.notes}
    result["gains_table"] = {
        "loops": {
            k: {"kp": g.kp, "ki": g.ki, "kd": g.kd, "integrator_limit": float(lim)}
            for k, g, lim in zip(law.LOOPS, gains.loops(), gains.integrator_limits())
        },
        "command_rate_weight": gains.command_rate_weight,
        "feedforward": vars(gains.feedforward),
        "position_kp": gains.position_kp,
        "position_kd": gains.position_kd,
        "max_tilt_deg": math.degrees(gains.max_tilt_rad),
        "integrator_limit": gains.integrator_limit,
        "derivative_filter_s": gains.derivative_filter_s,
        "rate_hz": gains.rate_hz,
    }
    checks: list[Check] = []
    a_drake = lin.drake_closed_loop(airframe, gains)
    a_fd = lin.finite_difference_closed_loop(airframe, gains)
    ev = np.linalg.eigvals(a_drake)
    ev_fd = np.linalg.eigvals(a_fd)
    mismatch = lin.eigenvalue_mismatch(ev, ev_fd)
    max_re = float(ev.real.max())
    result["continuous"] = {"eigenvalues": ev, "max_real": max_re, "modes": stab.modal_table(ev)}
    result["parity"] = {"max_relative_mismatch": mismatch, "tolerance": PARITY_TOLERANCE}
    checks.append(Check("continuous-time closed loop stable", max_re < 0, f"max real part {max_re:.4g} 1/s"))
    checks.append(
        Check(
            "Drake linearisation = finite differences",
            mismatch < PARITY_TOLERANCE,
            f"relative mismatch {mismatch:.2e}",
        )
    )
    plant = lin.drake_plant(airframe)
    dloop = lin.sampled_data_closed_loop(plant, airframe, gains)
    evd = np.linalg.eigvals(dloop.A)
    max_abs = float(np.abs(evd).max())
    result["discrete"] = {
        "period_s": gains.period_s,
        "eigenvalues": evd,
        "max_magnitude": max_abs,
        "modes": stab.modal_table(evd, gains.period_s),
    }
    checks.append(
        Check(
            "sampled-data closed loop stable", max_abs < 1, f"max |z| {max_abs:.6f} at {gains.rate_hz:g} Hz"
        )
    )
    result["stable"] = bool(max_re < 0 and max_abs < 1)
    # margins: inner loops with the outer loop open (attitude-altitude mode), outer loops in position mode
    margins = []
    if result["stable"]:
        inner = lin.close_loop(
            lin.sample_plant(plant, gains.period_s),
            lin.controller_model(airframe, gains, discrete=True, mode=law.Mode.ATTITUDE_ALTITUDE),
        )
        m_outer = stab.loop_margins(dloop)[:2]
        m_inner = stab.loop_margins(inner)[2:]
        margins = m_outer + m_inner
        for m in margins:
            checks.append(
                Check(
                    f"margins {m.loop}",
                    m.passed,
                    f"gain margin {m.gain_margin_db:.1f} dB, phase margin {m.phase_margin_deg:.1f} deg "
                    f"(targets {stab.GAIN_MARGIN_TARGET_DB:g} dB, {stab.PHASE_MARGIN_TARGET_DEG:g} deg), "
                    f"delay margin {m.delay_margin_s * 1000:.0f} ms",
                )
            )
        result["_bode"] = {"inner": inner, "outer": dloop}
    else:
        checks.append(Check("margins", False, "not computed: the closed loop is unstable"))
    result["margins"] = [m.to_dict() for m in margins]
    ly_c = stab.lyapunov(a_drake)
    ly_d = stab.lyapunov(dloop.A, gains.period_s)
    result["lyapunov"] = {
        "continuous": {k: v for k, v in ly_c.items() if k != "P"},
        "discrete": {k: v for k, v in ly_d.items() if k != "P"},
    }
    for label, ly in (("continuous", ly_c), ("discrete", ly_d)):
        checks.append(
            Check(
                f"Lyapunov function ({label}) positive definite",
                ly["positive_definite"],
                f"{ly['equation']}: eigenvalues of P in [{ly['min_eigenvalue_P']:.3g}, {ly['max_eigenvalue_P']:.3g}]",
            )
        )
    if result["stable"]:
        result["lqr"] = stab.lqr_comparison(airframe, plant, lin.continuous_loop(plant, airframe, gains))
    if roa:
        r = stab.region_of_attraction(airframe, gains, seed=seed)
        result["region_of_attraction"] = r.to_dict()
        result["_roa"] = r
        need = math.degrees(gains.max_tilt_rad)
        checks.append(
            Check(
                "region of attraction covers the attitude command limit",
                r.estimate_deg >= need,
                f"returns to hover from tilts up to {r.estimate_deg:g} deg (limit {need:g} deg)",
            )
        )
    rows = requirement_rows(airframe)
    result["requirements"] = rows
    if strict_requirements:
        for row in rows:
            if row["pass"] is None:  # no limit in the paper, or not modelled: nothing to pass or fail
                continue
            checks.append(
                Check(
                    f"requirement: {row['name']}",
                    row["pass"],
                    f"{row['value']:.4g} {row['unit']}, limit {row['limit']}",
                )
            )
    result["checks"] = [c.to_dict() for c in checks]
    result["passed"] = all(c.passed for c in checks)
    return result


# ------------------------------------------------------------------------------------------------------
# figures
# ------------------------------------------------------------------------------------------------------
def _png(fig) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    return buf.getvalue()


def figures(result: dict) -> dict[str, bytes]:
    """PNG bytes: pole map, Bode plots (when stable), region of attraction (when computed)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = {}
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.5))
    ev = np.asarray(result["continuous"]["eigenvalues"])
    ax1.scatter(ev.real, ev.imag, marker="x", color="tab:blue")
    ax1.axvline(0, color="k", lw=0.8)
    ax1.set(xlabel="real (1/s)", ylabel="imaginary (rad/s)", title="continuous-time closed-loop poles")
    ax1.grid(alpha=0.3)
    evd = np.asarray(result["discrete"]["eigenvalues"])
    th = np.linspace(0, 2 * np.pi, 400)
    ax2.plot(np.cos(th), np.sin(th), "k", lw=0.8)
    ax2.scatter(evd.real, evd.imag, marker="x", color="tab:red")
    ax2.set(
        xlabel="real",
        ylabel="imaginary",
        title=f"sampled-data poles ({result['gains_table']['rate_hz']:g} Hz)",
    )
    ax2.set_aspect("equal")
    ax2.grid(alpha=0.3)
    out["pole_map"] = _png(fig)
    plt.close(fig)
    if "_bode" in result:
        fig, axes = plt.subplots(2, 1, figsize=(10, 7), sharex=True)
        bode = result["_bode"]
        om = stab.frequency_grid(result["discrete"]["period_s"], 1500)
        lw_outer = stab.loop_transfers(bode["outer"], om)
        lw_inner = stab.loop_transfers(bode["inner"], om)
        for i, name in enumerate(lin.BREAK_POINTS):
            lw = lw_outer[:, i] if i < 2 else lw_inner[:, i]
            axes[0].semilogx(om, 20 * np.log10(np.abs(lw)), label=name)
            axes[1].semilogx(om, np.degrees(np.unwrap(np.angle(lw))), label=name)
        axes[0].axhline(0, color="k", lw=0.8)
        axes[1].axhline(-180, color="k", lw=0.8)
        axes[0].set(ylabel="|L| (dB)", title="broken-loop transfers (sampled-data loop, loop at a time)")
        axes[1].set(ylabel="phase (deg)", xlabel="frequency (rad/s)")
        axes[0].legend(fontsize=8, ncol=3)
        for ax in axes:
            ax.grid(alpha=0.3, which="both")
        out["bode"] = _png(fig)
        plt.close(fig)
    if "_roa" in result:
        r = result["_roa"]
        fig, ax = plt.subplots(figsize=(6, 6))
        deg = np.degrees(r.initial_rpy)
        ax.scatter(deg[r.success, 0], deg[r.success, 1], s=12, color="tab:green", label="returned to hover")
        ax.scatter(
            deg[~r.success, 0], deg[~r.success, 1], s=12, color="tab:red", marker="x", label="did not return"
        )
        if r.estimate_deg > 0:
            ax.plot(
                r.estimate_deg * np.cos(th),
                r.estimate_deg * np.sin(th),
                "k--",
                label=f"estimate {r.estimate_deg:g} deg",
            )
        ax.set(
            xlabel="initial roll (deg)",
            ylabel="initial pitch (deg)",
            title="region of attraction (nonlinear simulation)",
        )
        ax.set_aspect("equal")
        ax.legend(fontsize=8)
        ax.grid(alpha=0.3)
        out["region_of_attraction"] = _png(fig)
        plt.close(fig)
    return out


# ------------------------------------------------------------------------------------------------------
# writing
# ------------------------------------------------------------------------------------------------------
def _fmt_complex(z: complex) -> str:
    return f"{z.real:.4g} {'+' if z.imag >= 0 else '-'} {abs(z.imag):.4g}j"


def markdown(result: dict, figure_names: list[str]) -> str:
    lines = [f"# Stability verification: airframe `{result['airframe']}`, gains `{result['gains']}`", ""]
    lines += [f"**Verdict: {'PASS' if result['passed'] else 'FAIL'}**", ""]
    lines += ["| check | result | detail |", "|---|---|---|"]
    lines += [
        f"| {c['name']} | {'pass' if c['pass'] else 'FAIL'} | {c['detail']} |" for c in result["checks"]
    ]
    lines += ["", "## Gains", "", result["gains_notes"], ""]
    gt = result["gains_table"]
    lines += ["| loop | Kp | Ki | Kd | integrator clamp |", "|---|---|---|---|---|"]
    lines += [
        f"| {k} | {v['kp']:.4g} | {v['ki']:.4g} | {v['kd']:.4g} | +-{v['integrator_limit']:g} |"
        for k, v in gt["loops"].items()
    ]
    lines += [
        "",
        f"Outer position PD {gt['position_kp']:g} rad/m, {gt['position_kd']:g} rad/(m/s); attitude command limit "
        f"+-{gt['max_tilt_deg']:g} deg; attitude derivative on the command's rate x{gt['command_rate_weight']:g}; "
        f"derivative filter {gt['derivative_filter_s']:g} s; rate {gt['rate_hz']:g} Hz.",
        "",
    ]
    ff = gt["feedforward"]
    if ff["enabled"]:
        lines += [
            "Shaped reference and feed-forward (outside the feedback loop, so not part of the linearisation): "
            f"approach gain {ff['gain_1_s']:g} 1/s, velocity lag {ff['time_constant_s']:g} s, acceleration lag "
            f"{ff['accel_time_constant_s']:g} s, limits {ff['max_speed_m_s']:g} m/s, {ff['max_climb_m_s']:g} m/s climb, "
            f"{ff['max_accel_m_s2']:g} m/s^2, {ff['max_vertical_accel_m_s2']:g} m/s^2 vertical; velocity-mode leash "
            f"{ff['leash_m']:g} m.",
            "",
        ]
    lines += [
        "## Closed-loop eigenvalues (continuous time, Drake `Linearize` of the closed loop about hover)",
        "",
        "The controller enters as its continuous-time equivalent (integrators and derivative filters as ODEs). "
        f"Finite-difference linearisation of the project's own dynamics and law agrees to "
        f"{result['parity']['max_relative_mismatch']:.1e} (relative).",
        "",
        "| eigenvalue | natural frequency (rad/s) | damping ratio |",
        "|---|---|---|",
    ]
    for m in result["continuous"]["modes"]:
        lines.append(
            f"| {_fmt_complex(complex(m['real'], m['imag']))} | {m['natural_frequency_rad_s']:.4g} | {m['damping_ratio']:.3f} |"
        )
    lines += ["", f"Stability margin: max real part {result['continuous']['max_real']:.4g} 1/s.", ""]
    d = result["discrete"]
    lines += [
        f"## Sampled-data loop ({1 / d['period_s']:g} Hz)",
        "",
        "Plant (with motors) sampled with a zero-order hold at the controller period, closed with the discrete "
        f"controller. Largest |z| = {d['max_magnitude']:.6f} (margin {1 - d['max_magnitude']:.2e} to the unit circle).",
        "",
        "| eigenvalue z | abs(z) | equivalent natural frequency (rad/s) | damping ratio |",
        "|---|---|---|---|",
    ]
    for m in d["modes"]:
        lines.append(
            f"| {_fmt_complex(complex(m['real'], m['imag']))} | {m['magnitude']:.6f} | {m['natural_frequency_rad_s']:.4g} | {m['damping_ratio']:.3f} |"
        )
    if result["margins"]:
        lines += [
            "",
            "## Loop-at-a-time margins (sampled-data loop)",
            "",
            "Each loop broken at its break point with every other loop closed; the inner loops (altitude, roll, "
            "pitch, yaw) with the outer position loop open (reference [7]'s attitude-control configuration), the "
            "outer loops at the attitude commands with everything else closed.",
            "",
            "| loop | gain margin (dB) | at (rad/s) | gain reduction margin (dB) | phase margin (deg) | crossover (rad/s) | delay margin (ms) | pass |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for m in result["margins"]:
            lines.append(
                f"| {m['loop']} | {m['gain_margin_db']:.1f} | {m['gain_margin_freq_rad_s']:.3g} | {m['gain_reduction_margin_db']:.1f} "
                f"| {m['phase_margin_deg']:.1f} | {m['crossover_rad_s']:.3g} | {m['delay_margin_s'] * 1000:.0f} | {'yes' if m['pass'] else 'no'} |"
            )
    if "lqr" in result:
        lq = result["lqr"]
        lines += [
            "",
            "## LQR comparison (same plant linearisation)",
            "",
            f"Weights: {lq['weights']}. Slowest pole: LQR {lq['lqr_max_real']:.3g} 1/s, PID {lq['pid_max_real']:.3g} 1/s.",
            "",
            "| response | controller | settling time (2 %) | overshoot | steady-state error |",
            "|---|---|---|---|---|",
        ]
        for label, res in lq["steps"].items():
            for name, m in res.items():
                ts = "not settled" if math.isnan(m["settling_time_s"]) else f"{m['settling_time_s']:.2f} s"
                lines.append(
                    f"| {label} | {name.upper()} | {ts} | {m['overshoot_pct']:.1f} % | {m['steady_state_error']:.2g} |"
                )
        lines += [
            "",
            "LQR poles: "
            + ", ".join(
                _fmt_complex(complex(z)) for z in sorted(lq["lqr_eigenvalues"], key=lambda z: z.real)
            ),
        ]
    ly = result["lyapunov"]
    lines += ["", "## Lyapunov function", ""]
    for label in ("continuous", "discrete"):
        x = ly[label]
        lines.append(
            f"- {label}: V = x^T P x with {x['equation']}; eigenvalues of P in [{x['min_eigenvalue_P']:.4g}, "
            f"{x['max_eigenvalue_P']:.4g}], residual {x['residual']:.1e}: "
            f"{'positive definite' if x['positive_definite'] else 'NOT positive definite'}."
        )
    if "region_of_attraction" in result:
        r = result["region_of_attraction"]
        lines += [
            "",
            "## Region of attraction (roll/pitch)",
            "",
            f"Estimate: **{r['estimate_deg']:g} deg** of initial tilt ({r['returned']}/{r['samples']} samples returned).",
            "",
            f"Method: {r['method']}.",
        ]
    lines += [
        "",
        "## Section 2 requirements",
        "",
        "| requirement | value | limit | pass |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {r['name']} | {r['value']:.4g} {r['unit']} | {r['limit']} | {'-' if r['pass'] is None else 'yes' if r['pass'] else 'no'} |"
        for r in result["requirements"]
    ]
    lines += ["", "## Figures", ""] + [f"![{n}]({n}.png)" for n in figure_names]
    return "\n".join(lines) + "\n"


def html_page(md_text: str, figs: dict[str, bytes], title: str) -> str:
    """A self-contained HTML page: the Markdown as preformatted text plus the embedded figures."""
    imgs = "\n".join(
        f'<figure><img alt="{n}" src="data:image/png;base64,{base64.b64encode(b).decode()}"><figcaption>{n.replace("_", " ")}</figcaption></figure>'
        for n, b in figs.items()
    )
    body = md_text.split("## Figures")[0]
    return (
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto}pre{white-space:pre-wrap}"
        "img{max-width:100%}</style></head><body>"
        f"<pre>{html.escape(body)}</pre><h2>Figures</h2>{imgs}</body></html>\n"
    )


def _jsonable(result: dict) -> dict:
    def conv(obj):
        if isinstance(obj, dict):
            return {k: conv(v) for k, v in obj.items() if not k.startswith("_")}
        if isinstance(obj, list | tuple):
            return [conv(v) for v in obj]
        if isinstance(obj, np.ndarray):
            if np.iscomplexobj(obj):
                return [{"real": float(z.real), "imag": float(z.imag)} for z in obj.reshape(-1)]
            return obj.tolist()
        if isinstance(obj, complex | np.complexfloating):
            return {"real": float(obj.real), "imag": float(obj.imag)}
        if isinstance(obj, float | np.floating):
            f = float(obj)
            return f if math.isfinite(f) else str(f)
        return obj

    return conv(result)


def write_report(result: dict, out_dir: Path) -> list[Path]:
    """Write report.md, report.html, verification.json and the PNGs into ``out_dir``."""
    out_dir = Path(out_dir)
    figs = figures(result)
    written = [write_bytes(out_dir / f"{n}.png", b) for n, b in figs.items()]
    md_text = markdown(result, list(figs))
    written.append(write_text(out_dir / "report.md", md_text))
    written.append(
        write_text(out_dir / "report.html", html_page(md_text, figs, f"verification {result['airframe']}"))
    )
    written.append(write_json(out_dir / "verification.json", _jsonable(result)))
    json.loads((out_dir / "verification.json").read_text())  # fail loudly on a malformed document
    return written
