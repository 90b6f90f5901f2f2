"""Aggregating rollouts into the paper's tables and figures (JSON, markdown, PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from g1runtime.eval import metrics as m
from g1runtime.eval.protocols import AXES
from g1runtime.eval.rollout import RolloutResult
from g1runtime.runtime.settle import SettleConfig


def _pooled_rmse(results: list[RolloutResult], warmup_s: float = 0.0, *, against: str = "command") -> np.ndarray:
    sq, n = np.zeros(3), 0
    for r in results:
        s = r.series.window(warmup_s)
        if len(s):
            sq += np.sum((s.measured - getattr(s, against)) ** 2, axis=0)
            n += len(s)
    return np.sqrt(sq / n) if n else np.full(3, np.nan)


def _rollout_mean_rmse(results: list[RolloutResult]) -> np.ndarray:
    """The mean over rollouts of each rollout's RMSE against the request. The paper's Table V does
    not say whether it pools its 1,000 rollouts or averages their RMSEs; the mean is the smaller
    (Jensen), so both are reported, and the ship rules are judged on the pooled one."""
    per = [m.tracking_rmse(r.series, against="requested") for r in results if len(r.series)]
    return np.mean(per, axis=0) if per else np.full(3, np.nan)


def _clamped_pct(results: list[RolloutResult]) -> float:
    """Share of ticks whose sent command differs from the requested one (the contract clamped it)."""
    clamped = sum(int(np.any(np.abs(r.series.command - r.series.requested) > 1e-9, axis=1).sum()) for r in results)
    total = sum(len(r.series) for r in results)
    return round(100.0 * clamped / total, 2) if total else 0.0


def _mean(values) -> float:
    values = [v for v in values if np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")


AFTER_CHANGE_WINDOWS_S = ((0.0, 1.0), (1.0, 3.0), (3.0, float("inf")))
"""Time since the command changed: the response, its tail, and tracking once there."""


def _rmse_after_change(results: list[RolloutResult]) -> list[dict]:
    """The requested-command error split by time since the command changed: each window's RMSE, its
    share of the ticks and of the squared error (where the random protocol's score comes from); a
    window no tick reaches is left out."""
    errors = [r.series.measured - r.series.requested for r in results if len(r.series)]
    ages = [m.time_since_change(r.series) for r in results if len(r.series)]
    if not errors:
        return []
    err, age = np.concatenate(errors), np.concatenate(ages)
    total_sq = np.maximum(np.sum(err**2, axis=0), 1e-12)
    out = []
    for lo, hi in AFTER_CHANGE_WINDOWS_S:
        inside = (age >= lo - 1e-9) & (age < hi - 1e-9)
        if not inside.any():
            continue  # rollouts shorter than the window's start
        sq = np.sum(err[inside] ** 2, axis=0)
        rmse = np.sqrt(sq / inside.sum())
        out.append(
            {
                "from_s": lo,
                "to_s": hi if np.isfinite(hi) else None,
                "ticks_pct": round(100.0 * float(inside.mean()), 2),
                "rmse": {a: round(float(v), 4) for a, v in zip(AXES, rmse)},
                "mse_share_pct": {a: round(100.0 * float(v), 1) for a, v in zip(AXES, sq / total_sq)},
            }
        )
    return out


def random_command(results: list[RolloutResult]) -> dict:
    """Scored against the requested commands (the paper's): a policy whose contract clamps part of
    the ranges pays for it. `tracking_rmse_sent` scores against what the loop sent instead."""
    rmse = _pooled_rmse(results, against="requested")
    sent = _pooled_rmse(results, against="command")
    return {
        "rollouts": len(results),
        "tracking_rmse": {a: round(float(v), 4) for a, v in zip(AXES, rmse)},
        "tracking_rmse_sent": {a: round(float(v), 4) for a, v in zip(AXES, sent)},
        "tracking_rmse_rollout_mean": {a: round(float(v), 4) for a, v in zip(AXES, _rollout_mean_rmse(results))},
        "clamped_pct": _clamped_pct(results),
        "timeout_success_pct": round(100.0 * np.mean([r.success for r in results]), 2),
        "terminations": {k: sum(r.terminated == k for r in results) for k in {r.terminated for r in results} if k},
        "seat_relative_rms_m": round(_mean(m.seat_relative_rms(r.series) for r in results), 4),
        "torso_tilt_rms_rad": round(_mean(m.tilt_rms(r.series) for r in results), 4),
        "after_change": _rmse_after_change(results),
    }


def grid(
    results: list[RolloutResult], *, plane: str, values_x: np.ndarray, values_y: np.ndarray, warmup_s: float = 2.0
) -> dict:
    """Summed axis-wise RMSE per cell (mean over repeats), in the plane's two axes."""
    axes = (0, 1) if plane == "vx-vy" else (0, 2)
    err = np.full((len(values_x), len(values_y)), np.nan)
    cells: dict[tuple[int, int], list[float]] = {}
    for r in results:
        _, _, row, col, _ = r.spec.label.split("/")
        rmse = m.tracking_rmse(r.series.window(warmup_s))
        cells.setdefault((int(row), int(col)), []).append(float(rmse[axes[0]] + rmse[axes[1]]))
    for (i, j), v in cells.items():
        err[i, j] = np.mean(v)
    step_x = float(np.diff(values_x).mean()) if len(values_x) > 1 else 1.0
    step_y = float(np.diff(values_y).mean()) if len(values_y) > 1 else 1.0
    thresholds = np.round(np.linspace(0.05, 1.0, 20), 3)
    area = m.command_area(err, step_x * step_y, thresholds)
    return {
        "plane": plane,
        "values_x": [float(v) for v in values_x],
        "values_y": [float(v) for v in values_y],
        "summed_rmse": [[None if not np.isfinite(v) else round(float(v), 4) for v in row] for row in err],
        "command_area": {"thresholds": thresholds.tolist(), "area": [round(float(a), 4) for a in area]},
    }


def direction_speed(results: list[RolloutResult], *, warmup_s: float = 5.0) -> dict:
    table: dict[str, dict] = {}
    groups: dict[tuple[str, str], list[RolloutResult]] = {}
    for r in results:
        _, name, speed, _ = r.spec.label.split("/")
        groups.setdefault((name, speed), []).append(r)
    for (name, speed), rs in sorted(groups.items()):
        windows = [r.series.window(warmup_s) for r in rs]
        planar = [
            np.sqrt(np.mean(np.sum((w.measured[:, :2] - w.command[:, :2]) ** 2, axis=1))) for w in windows if len(w)
        ]
        fractions = [m.contact_fractions(w) for w in windows]
        forces = [m.mean_foot_forces(w) for w in windows]
        table[f"{name}@{speed}"] = {
            "tracking_rmse_mps": round(_mean(planar), 4),
            "cot": round(_mean(m.cost_of_transport(w, r.robot_mass_kg) for w, r in zip(windows, rs)), 4),
            "single_pct": round(100 * _mean(f["single"] for f in fractions), 2),
            "flight_pct": round(100 * _mean(f["flight"] for f in fractions), 2),
            "tangential_n": round(_mean(f["tangential_n"] for f in forces), 2),
            "normal_n": round(_mean(f["normal_n"] for f in forces), 2),
            "success_pct": round(100.0 * np.mean([r.success for r in rs]), 1),
        }
    return table


STILL_RMS = 0.05
"""Zero-command hold: every axis's RMS (m/s, rad/s) must stay under this to count as keeping still."""
REST_JOINT_VEL_RADPS = SettleConfig().rest_joint_vel_radps
"""The zero hold's joints are judged by the soft stop's own at-rest limit: a policy that keeps its
legs moving at a zero command never lets a stop settle, however still the chair stands."""


def _zero_check(r: RolloutResult, w) -> dict:
    rms = m.tracking_rmse(w)  # the command is zero: the RMS of the motion itself
    worst = int(np.nanargmax(rms)) if len(w) else 0
    return {
        "requested": 0.0,
        "command": 0.0,
        "axis": AXES[worst],
        "rmse_axis": round(float(rms[worst]), 4),
        "rmse_all": [round(float(v), 4) for v in rms],
        "mean_response": round(float(np.mean(w.measured[:, worst])) if len(w) else float("nan"), 4),
        "right_direction": bool(len(w) and np.all(rms <= STILL_RMS)),
        "joints_at_rest_pct": round(100.0 * m.joints_at_rest_fraction(w, REST_JOINT_VEL_RADPS), 1),
        "success": r.success,
    }


def checks(results: list[RolloutResult], *, score_from_s: float = 2.0) -> dict:
    """Per ±axis command: RMSE on that axis over the last part, mean response, right direction. The
    zero hold ("zero"): the worst axis's RMS, and `right_direction` means it kept still (every axis
    under STILL_RMS)."""
    out = {}
    for r in results:
        name = r.spec.label.split("/")[1]
        w = r.series.window(score_from_s)
        if name == "zero":
            out[name] = _zero_check(r, w)
            continue
        axis = AXES.index(name[1:])
        requested = r.spec.segments[0][1][axis]
        rmse = m.tracking_rmse(w)  # against the command the loop sent (after the contract's clamp)
        mean_v = float(np.mean(w.measured[:, axis])) if len(w) else float("nan")
        commanded = float(np.mean(w.command[:, axis])) if len(w) else requested
        out[r.spec.label.split("/")[1]] = {
            "requested": requested,
            "command": round(commanded, 4),
            "rmse_axis": round(float(rmse[axis]), 4),
            "rmse_all": [round(float(v), 4) for v in rmse],
            "mean_response": round(mean_v, 4),
            "right_direction": bool(np.sign(mean_v) == np.sign(commanded) and abs(mean_v) >= 0.25 * abs(commanded)),
            "success": r.success,
        }
    return out


STOP_TILT_LIMIT_DEG = 20.0
"""A stop from motion passes when the pelvis stays within this of upright until the run ends (issue #25)."""


def stops(results: list[RolloutResult]) -> dict:
    """Per stop: the worst pelvis and torso tilt from the stop request to the end, how fast the chair
    went when the stop came, how far it rolled after, and how the loop's settle ended."""
    rows = []
    for r in results:
        _, path, direction = r.spec.label.split("/")
        stop = r.extra.get("stop", {})
        loop = stop.get("loop") or {}
        tilt = stop.get("max_pelvis_tilt_deg", float("nan"))
        ok = not r.faults and r.terminated is None and loop.get("outcome") == "at rest" and tilt <= STOP_TILT_LIMIT_DEG
        rows.append(
            {
                "direction": direction,
                "path": path,
                "command": list(r.spec.segments[-1][1]),
                "speed_at_stop_mps": stop.get("speed_at_stop_mps"),
                "yaw_rate_at_stop_radps": stop.get("yaw_rate_at_stop_radps"),
                "max_pelvis_tilt_deg": tilt,
                "max_torso_tilt_deg": stop.get("max_torso_tilt_deg"),
                "rolled_m": stop.get("rolled_m"),
                "outcome": loop.get("outcome"),
                "settle_s": loop.get("settle_s"),
                "faults": list(r.faults),
                "terminated": r.terminated,
                "ok": ok,
            }
        )
    return {
        "tilt_limit_deg": STOP_TILT_LIMIT_DEG,
        "all_ok": all(row["ok"] for row in rows),
        "worst_pelvis_tilt_deg": max((row["max_pelvis_tilt_deg"] for row in rows), default=float("nan")),
        "rows": rows,
    }


def markdown(summary: dict) -> str:
    """The results as markdown tables."""
    lines = [
        f"# g1eval: {summary['policy']}",
        "",
        f"Conditions: {summary.get('conditions', 'nominal')}"
        f"{', randomized chair' if summary.get('randomize_chair') else ''}"
        f"{f', joint friction {friction:g} N·m' if (friction := summary.get('joint_friction_nm')) else ''}.",
        "",
    ]
    if "random_command" in summary:
        rc = summary["random_command"]
        lines += [
            f"## Random command ({rc['rollouts']} rollouts, ranges {summary.get('ranges')})",
            "",
            "| RMSE vx [m/s] | RMSE vy [m/s] | RMSE wz [rad/s] | timeout success [%] | seat-relative RMS [m] "
            "| torso-tilt RMS [rad] |",
            "|---|---|---|---|---|---|",
            f"| {rc['tracking_rmse']['vx']:.4f} | {rc['tracking_rmse']['vy']:.4f} | {rc['tracking_rmse']['wz']:.4f} | "
            f"{rc['timeout_success_pct']:.2f} | {rc['seat_relative_rms_m']:.4f} | {rc['torso_tilt_rms_rad']:.4f} |",
            "",
            "RMSE against the requested commands; the policy's contract clamped "
            f"{rc['clamped_pct']:.2f} % of the ticks (against what was sent: vx {rc['tracking_rmse_sent']['vx']:.4f}, "
            f"vy {rc['tracking_rmse_sent']['vy']:.4f}, wz {rc['tracking_rmse_sent']['wz']:.4f}).",
            "",
        ]
        if "tracking_rmse_rollout_mean" in rc:
            mean = rc["tracking_rmse_rollout_mean"]
            lines += [
                "The RMSEs above pool every tick of every rollout; the mean of the rollouts' own RMSEs "
                f"(the paper does not say which it reports) is vx {mean['vx']:.4f}, vy {mean['vy']:.4f}, "
                f"wz {mean['wz']:.4f}.",
                "",
            ]
        if rc.get("after_change"):
            lines += [
                "By time since the command changed (the response to a new command, then tracking):",
                "",
                "| since the change | ticks [%] | RMSE vx / vy / wz | share of the squared error vx / vy / wz [%] |",
                "|---|---|---|---|",
            ]
            for w in rc["after_change"]:
                span = f"{w['from_s']:g}–{w['to_s']:g} s" if w["to_s"] is not None else f"from {w['from_s']:g} s"
                r, share = w["rmse"], w["mse_share_pct"]
                lines.append(
                    f"| {span} | {w['ticks_pct']:.1f} | {r['vx']:.3f} / {r['vy']:.3f} / {r['wz']:.3f} | "
                    f"{share['vx']:.0f} / {share['vy']:.0f} / {share['wz']:.0f} |"
                )
            lines.append("")
    if "checks" in summary:
        lines += [
            "## Directional checks (RMSE over the last 8 s)",
            "",
            "| command | RMSE on axis | mean response | right direction (zero: kept still) | seated |",
            "|---|---|---|---|---|",
        ]
        for name, c in summary["checks"].items():
            label = f"zero (worst axis {c['axis']})" if name == "zero" else f"{name} = {c['command']:+.2f}"
            lines.append(
                f"| {label} | {c['rmse_axis']:.3f} | {c['mean_response']:+.3f} | "
                f"{'yes' if c['right_direction'] else 'NO'} | {'yes' if c['success'] else 'NO'} |"
            )
        zero = summary["checks"].get("zero")
        if zero and "joints_at_rest_pct" in zero:
            lines += [
                "",
                f"Zero hold, joints: every |q̇| ≤ {REST_JOINT_VEL_RADPS:g} rad/s (the soft stop's at-rest test) in "
                f"{zero['joints_at_rest_pct']:.1f} % of the scored ticks.",
            ]
        lines.append("")
    if "direction_speed" in summary:
        lines += [
            "## Direction and speed (after 5 s warm-up)",
            "",
            "| command | RMSE [m/s] | CoT | single [%] | flight [%] | T [N] | N [N] |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, d in summary["direction_speed"].items():
            lines.append(
                f"| {name} | {d['tracking_rmse_mps']:.3f} | {d['cot']:.3f} | {d['single_pct']:.1f} | "
                f"{d['flight_pct']:.1f} | {d['tangential_n']:.1f} | {d['normal_n']:.1f} |"
            )
        lines.append("")
    if "stops" in summary:
        st = summary["stops"]
        lines += [
            f"## Stops from motion (pass: settled at rest, no fault, pelvis tilt <= {st['tilt_limit_deg']:g}°)",
            "",
            "| direction | stop | speed at stop | settle | outcome | rolled after [m] | max pelvis tilt [°] | "
            "max torso tilt [°] | pass |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for row in st["rows"]:
            speed = (
                (
                    f"{row['yaw_rate_at_stop_radps']:+.2f} rad/s"
                    if row["direction"].endswith("wz")
                    else f"{row['speed_at_stop_mps']:.2f} m/s"
                )
                if row["speed_at_stop_mps"] is not None
                else "-"
            )
            settle = "-" if row["settle_s"] is None else f"{row['settle_s']:.2f} s"
            lines.append(
                f"| {row['direction']} | {row['path']} | {speed} | {settle} | {row['outcome'] or '-'} | "
                f"{row['rolled_m'] if row['rolled_m'] is not None else '-'} | {row['max_pelvis_tilt_deg']} | "
                f"{row['max_torso_tilt_deg']} | {'yes' if row['ok'] else 'NO'} |"
            )
        lines.append("")
    for key in ("grid_vx-vy", "grid_vx-wz"):
        if key in summary:
            g = summary[key]
            area = dict(zip(g["command_area"]["thresholds"], g["command_area"]["area"]))
            lines += [
                f"## Fixed-command grid {g['plane']}: command area at error < 0.3: {area.get(0.3, float('nan'))}",
                "",
            ]
    if "speed" in summary:
        s = summary["speed"]
        workers = "every CPU Ray has" if s["workers"] is None else f"{s['workers']} workers"
        lines += [
            f"Lockstep speed: {s['realtime_factor_per_worker']:.1f}× real time per worker, "
            f"{workers} ({s.get('backend', 'pool')}), {s['wall_s']:.1f} s wall.",
            "",
        ]
    return "\n".join(lines)


def plot_grid(g: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    err = np.array([[np.nan if v is None else v for v in row] for row in g["summed_rmse"]])
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    x, y = g["values_x"], g["values_y"]
    hx = (x[1] - x[0]) / 2 if len(x) > 1 else 0.5  # cells centred on the commanded values
    hy = (y[1] - y[0]) / 2 if len(y) > 1 else 0.5
    im = ax.imshow(
        err.T, origin="lower", cmap="viridis", extent=(x[0] - hx, x[-1] + hx, y[0] - hy, y[-1] + hy), aspect="auto"
    )
    ax.set_xlabel("vx command [m/s]")
    ax.set_ylabel("vy command [m/s]" if g["plane"] == "vx-vy" else "wz command [rad/s]")
    ax.set_title(f"summed tracking RMSE, {g['plane']}")
    fig.colorbar(im, ax=ax)
    ax2.plot(g["command_area"]["thresholds"], g["command_area"]["area"], marker="o")
    ax2.set_xlabel("error threshold")
    ax2.set_ylabel("command area")
    ax2.set_title("command area")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
