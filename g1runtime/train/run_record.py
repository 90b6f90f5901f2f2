"""The run directory's record: metrics.jsonl and checks.jsonl read back, learning_curve.png and
training_record.json written from them (`python -m g1runtime.train.train --run-dir R --report`)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import numpy as np

from g1runtime.train.checkpoint import CONFIG_FILE

METRICS_FILE = "metrics.jsonl"
METRICS_ARCHIVE = METRICS_FILE + ".gz"
"""How a snapshot in the tree keeps the metrics (a fifth of the size; the trainer unpacks it on resume)."""
CHECKS_FILE = "checks.jsonl"


def read_metrics(run_dir: Path) -> list[dict]:
    path, archive = Path(run_dir) / METRICS_FILE, Path(run_dir) / METRICS_ARCHIVE
    if path.is_file():
        text = path.read_text()
    elif archive.is_file():
        text = gzip.decompress(archive.read_bytes()).decode()
    else:
        return []
    records = [json.loads(line) for line in text.splitlines() if line.strip()]
    # A resume re-runs the iterations after the last checkpoint: keep the latest line per iteration.
    latest = {r["iteration"]: r for r in records}
    return [latest[k] for k in sorted(latest)]


def unpack_metrics(run_dir: Path) -> None:
    """A run copied from a snapshot has only metrics.jsonl.gz: unpack it, so a resume appends to the
    whole record (and the stale archive cannot shadow what comes after)."""
    path, archive = Path(run_dir) / METRICS_FILE, Path(run_dir) / METRICS_ARCHIVE
    if archive.is_file() and not path.is_file():
        tmp = path.with_suffix(".tmp")
        tmp.write_bytes(gzip.decompress(archive.read_bytes()))
        tmp.replace(path)
        archive.unlink()


def read_checks(run_dir: Path) -> list[dict]:
    path = Path(run_dir) / CHECKS_FILE
    if not path.is_file():
        return []
    latest = {}
    for line in path.read_text().splitlines():
        if line.strip():
            c = json.loads(line)
            latest[c["iteration"]] = c
    return [latest[k] for k in sorted(latest)]


def _smooth(values: list, window: int = 20) -> np.ndarray:
    x = np.array([np.nan if v is None else v for v in values], dtype=float)
    if x.size < window:
        return x
    out = np.full_like(x, np.nan)
    for i in range(x.size):
        chunk = x[max(0, i - window + 1) : i + 1]
        out[i] = np.nanmean(chunk) if np.isfinite(chunk).any() else np.nan
    return out


def write_report(run_dir: Path) -> dict:
    """learning_curve.png and training_record.json from metrics.jsonl; returns the record."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    records = read_metrics(run_dir)
    if not records:
        raise ValueError(f"no metrics in {run_dir / METRICS_FILE}; nothing to report")
    steps = np.array([r["total_steps"] for r in records]) / 1e6
    fig, axes = plt.subplots(2, 4, figsize=(20, 8))
    ax = axes[0, 0]
    ax.plot(steps, _smooth([r["mean_step_reward"] for r in records]))
    ax.set_title("mean reward per step")
    ax = axes[0, 1]
    ax.plot(steps, _smooth([r["timeout_fraction"] for r in records]), label="timeout fraction")
    ax.plot(
        steps, _smooth([(r["mean_episode_length_s"] or np.nan) / 20.0 for r in records]), label="episode length / 20 s"
    )
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.set_title("episodes")
    ax = axes[0, 2]
    for axis, color in zip(("vx", "vy", "wz"), ("C0", "C1", "C2")):
        ax.plot(steps, _smooth([r["tracking_rmse"][axis] for r in records]), color=color, label=f"{axis} policy")
        ax.plot(
            steps,
            _smooth([r["still_baseline_rmse"][axis] for r in records]),
            color=color,
            ls=":",
            label=f"{axis} if still",
        )
        first_s = [r.get("tracking_rmse_transient", {}).get(axis, np.nan) for r in records]  # older records lack it
        ax.plot(steps, _smooth(first_s), color=color, ls="--", label=f"{axis} first 1 s after a change")
    ax.set_title("tracking RMSE, settled (dashed: first 1 s)")
    ax.legend(fontsize=7)
    ax = axes[1, 0]
    for d in records[-1]["direction_rel_error"]:
        ax.plot(steps, _smooth([r["direction_rel_error"][d] for r in records]), label=d)
    ax.axhline(1.0, color="k", lw=0.5)
    ax.set_title("single-axis relative error |v − u|/|u|")
    ax.legend(fontsize=7)
    ax = axes[1, 1]
    ax.semilogy(steps, [r["learning_rate"] for r in records], label="learning rate")
    ax.semilogy(steps, [r["action_std"] for r in records], label="action std")
    ax.legend()
    ax.set_title("optimizer")
    ax = axes[1, 2]
    ax.plot(steps, _smooth([r["seat_offset_rms_m"] for r in records]))
    ax.set_title("pelvis offset on seat, RMS (m)")
    checks = read_checks(run_dir)
    ax = axes[0, 3]
    if checks:
        check_steps = np.array([c["total_steps"] for c in checks]) / 1e6
        for name in checks[-1]["checks"]:
            ax.plot(check_steps, [c["checks"][name]["rmse"] for c in checks], marker=".", label=name)
        ax.axhline(0.15, color="k", lw=0.8, ls="--", label="target")
        ax.legend(fontsize=7)
    ax.set_title("deterministic ±0.3 checks: RMSE, last 8 s")
    ax = axes[1, 3]
    if checks:
        for name in checks[-1]["checks"]:
            if name != "zero":
                ax.plot(check_steps, [c["checks"][name]["mean"] for c in checks], marker=".", label=name)
        ax.axhline(0.3, color="k", lw=0.5)
        ax.axhline(-0.3, color="k", lw=0.5)
        ax.legend(fontsize=7)
    ax.set_title("deterministic checks: mean response on the axis")
    for a in axes.flat:
        a.set_xlabel("control steps (M)")
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(run_dir / "learning_curve.png", dpi=90)
    plt.close(fig)

    tail = records[-20:]

    def mean_of(get):
        vals = [get(r) for r in tail]
        vals = [v for v in vals if v is not None]
        return round(float(np.mean(vals)), 4) if vals else None

    config = json.loads((run_dir / CONFIG_FILE).read_text()) if (run_dir / CONFIG_FILE).is_file() else None
    last = records[-1]
    record = {
        "config": config,
        "iterations": last["iteration"],
        "total_steps": last["total_steps"],
        "wall_time_s": last["wall_time_s"],
        "mean_steps_per_s": round(last["total_steps"] / max(last["wall_time_s"], 1e-9), 1),
        "final_metrics_last_20_iterations": {
            "mean_step_reward": mean_of(lambda r: r["mean_step_reward"]),
            "timeout_fraction": mean_of(lambda r: r["timeout_fraction"]),
            "mean_episode_length_s": mean_of(lambda r: r["mean_episode_length_s"]),
            "tracking_rmse": {a: mean_of(lambda r, a=a: r["tracking_rmse"][a]) for a in ("vx", "vy", "wz")},
            "still_baseline_rmse": {a: mean_of(lambda r, a=a: r["still_baseline_rmse"][a]) for a in ("vx", "vy", "wz")},
            "direction_rel_error": {
                d: mean_of(lambda r, d=d: r["direction_rel_error"][d]) for d in last["direction_rel_error"]
            },
            "seat_offset_rms_m": mean_of(lambda r: r["seat_offset_rms_m"]),
        },
        "latest_deterministic_checks": checks[-1] if checks else None,
    }
    (run_dir / "training_record.json").write_text(json.dumps(record, indent=2))
    return record
