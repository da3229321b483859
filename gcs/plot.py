"""PNG plots: a race from above (gates, fence, obstacles, the path coloured by speed) and a
flight log (estimate vs ground truth, setpoint vs response). matplotlib on the Agg backend.

Axes are the course's NED frame drawn as a map: east to the right, north up.
"""
from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np


class PlotError(RuntimeError):
    pass


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def read_truth_csv(path: Path) -> np.ndarray:
    """(N, 5) array of time_s, north_m, east_m, down_m, speed_mps from a SITL truth.csv."""
    cols = _read_columns(path, ("time_s", "north_m", "east_m", "down_m", "vn_mps", "ve_mps",
                                "vd_mps"))
    speed = np.sqrt(cols[:, 4] ** 2 + cols[:, 5] ** 2 + cols[:, 6] ** 2)
    return np.column_stack([cols[:, :4], speed])


def _read_columns(path: Path, names) -> np.ndarray:
    try:
        with open(path, newline="") as fh:
            r = csv.DictReader(fh)
            missing = [n for n in names if n not in (r.fieldnames or ())]
            if missing:
                raise PlotError(f"{path}: missing column(s) {', '.join(missing)}")
            rows = [[_f(row[n]) for n in names] for row in r]
    except OSError as e:
        raise PlotError(f"{path}: cannot be read ({e.strerror})") from None
    if not rows:
        raise PlotError(f"{path}: no data rows")
    return np.array(rows, dtype=float)


def _f(x: str) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


# --------------------------------------------------------------------------- race
def race_plot(path: Path, course, trajectory: np.ndarray, title: str, source: str,
              events: list[dict] = ()) -> None:
    """Top view of ``course`` with ``trajectory`` (N, 5: t, n, e, d, speed) coloured by speed;
    collisions (x) and missed gates (red) from the referee ``events``."""
    plt = _plt()
    from matplotlib.collections import LineCollection
    fig, ax = plt.subplots(figsize=(8, 7), dpi=110)
    if course.fence is not None:
        poly = np.array(course.fence.polygon_ne_m + (course.fence.polygon_ne_m[0],))
        ax.plot(poly[:, 1], poly[:, 0], "--", color="0.55", lw=1, label="geofence")
    for ob in course.obstacles:
        _draw_obstacle(ax, ob)
    missed = {int(e.get("gate_index", -1)) for e in events if e.get("event") == "gate_missed"}
    for i, g in enumerate(course.gates):
        yaw = math.radians(g.yaw_deg)
        right = np.array([-math.sin(yaw), math.cos(yaw)])  # (north, east) of the gate's right
        c = np.array([g.north_m, g.east_m])
        a, b = c - right * g.width_m / 2, c + right * g.width_m / 2
        colour = "tab:red" if i in missed else "black"
        ax.plot([a[1], b[1]], [a[0], b[0]], color=colour, lw=4, solid_capstyle="butt")
        tip = c + max(1.0, g.width_m) * np.array([math.cos(yaw), math.sin(yaw)])
        ax.annotate("", xy=(tip[1], tip[0]), xytext=(c[1], c[0]),
                    arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 1.2})
        ax.text(c[1] + right[1] * (g.width_m / 2 + 0.6), c[0] + right[0] * (g.width_m / 2 + 0.6),
                str(i), fontsize=9, ha="center", va="center", color=colour)
    traj = np.asarray(trajectory, dtype=float)
    if len(traj) >= 2:
        pts = traj[:, [2, 1]].reshape(-1, 1, 2)  # (east, north)
        segs = np.concatenate([pts[:-1], pts[1:]], axis=1)
        lc = LineCollection(segs, cmap="viridis", linewidths=2)
        lc.set_array(0.5 * (traj[:-1, 4] + traj[1:, 4]))
        ax.add_collection(lc)
        fig.colorbar(lc, ax=ax, label="speed (m/s)", shrink=0.8)
    hits = [e for e in events if e.get("event") == "collision" and e.get("position_ned_m")]
    if hits:
        p = np.array([h["position_ned_m"] for h in hits])
        ax.plot(p[:, 1], p[:, 0], "x", color="tab:red", ms=10, mew=2, label="collision")
    s = course.start
    ax.plot([s.east_m], [s.north_m], "s", color="tab:blue", ms=7, label="start")
    ax.set_aspect("equal")
    ax.autoscale_view()
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title(title, fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=4, fontsize=8,
              title=f"path: {source}", title_fontsize=8)
    _save(fig, path)


def _draw_obstacle(ax, ob) -> None:
    """An obstacle's footprint: a circle for cylinders and spheres, the yawed rectangle of a
    box (``size_m`` = length along yaw, width)."""
    from matplotlib.patches import Circle, Polygon
    n, e = ob.center_ned_m[0], ob.center_ned_m[1]
    if ob.kind in ("cylinder", "sphere"):
        ax.add_patch(Circle((e, n), ob.radius_m, color="0.8"))
    elif ob.kind == "box":
        hl, hw = ob.size_m[0] / 2, ob.size_m[1] / 2
        yaw = math.radians(ob.yaw_deg)
        corners = []
        for dl, dw in ((-hl, -hw), (hl, -hw), (hl, hw), (-hl, hw)):
            corners.append((e + dl * math.sin(yaw) + dw * math.cos(yaw),
                            n + dl * math.cos(yaw) - dw * math.sin(yaw)))
        ax.add_patch(Polygon(corners, closed=True, color="0.8"))


def _save(fig, path: Path) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fig.tight_layout()
        fig.savefig(path)
    except OSError as e:
        raise PlotError(f"{path}: cannot be written ({e.strerror})") from None
    finally:
        _plt().close(fig)


# --------------------------------------------------------------------------- flight log
LOG_COLUMNS = ("time_s", "est_north_m", "est_east_m", "est_down_m", "true_north_m",
               "true_east_m", "true_down_m", "est_vn_mps", "est_ve_mps", "est_vd_mps",
               "true_vn_mps", "true_ve_mps", "true_vd_mps", "est_roll_deg", "est_pitch_deg",
               "est_yaw_deg", "true_roll_deg", "true_pitch_deg", "true_yaw_deg", "sp_north_m",
               "sp_east_m", "sp_down_m", "sp_roll_deg", "sp_pitch_deg", "sp_p_radps",
               "sp_q_radps", "sp_r_radps", "p_radps", "q_radps", "r_radps")


def log_plot(path: Path, flight_csv: Path, title: str) -> dict:
    """Six panels from an autopilot flight.csv; returns the RMS errors it shows."""
    d = dict(zip(LOG_COLUMNS, _read_columns(flight_csv, LOG_COLUMNS).T))
    t = d["time_s"]
    plt = _plt()
    fig, axs = plt.subplots(3, 2, figsize=(12, 11), dpi=100)
    ax = axs[0, 0]
    ax.plot(d["true_east_m"], d["true_north_m"], color="black", lw=1.5, label="ground truth")
    ax.plot(d["est_east_m"], d["est_north_m"], color="tab:orange", lw=1, label="estimate")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set(xlabel="east (m)", ylabel="north (m)", title="position from above")
    ax.legend(fontsize=8)
    err = np.sqrt((d["est_north_m"] - d["true_north_m"]) ** 2
                  + (d["est_east_m"] - d["true_east_m"]) ** 2)
    err_d = d["est_down_m"] - d["true_down_m"]
    ax = axs[0, 1]
    ax.plot(t, err, label="horizontal |error|")
    ax.plot(t, err_d, label="down error")
    ax.set(xlabel="sim time (s)", ylabel="m", title="estimate - ground truth, position")
    ax.legend(fontsize=8)
    ax = axs[1, 0]
    for k, c in (("vn", "tab:blue"), ("ve", "tab:green"), ("vd", "tab:red")):
        ax.plot(t, d[f"true_{k}_mps"], color=c, lw=1.5, alpha=0.5, label=f"{k} truth")
        ax.plot(t, d[f"est_{k}_mps"], color=c, lw=0.8, ls="--", label=f"{k} estimate")
    ax.set(xlabel="sim time (s)", ylabel="m/s", title="velocity: estimate vs ground truth")
    ax.legend(fontsize=7, ncol=3)
    ax = axs[1, 1]
    for k, c in (("roll", "tab:blue"), ("pitch", "tab:green")):
        ax.plot(t, d[f"true_{k}_deg"], color=c, lw=1.5, alpha=0.5, label=f"{k} truth")
        ax.plot(t, d[f"est_{k}_deg"], color=c, lw=0.8, ls="--", label=f"{k} estimate")
        ax.plot(t, d[f"sp_{k}_deg"], color="0.3", lw=0.6, ls=":",
                label=f"{k} setpoint" if k == "roll" else None)
    ax.set(xlabel="sim time (s)", ylabel="deg", title="attitude: estimate, truth, setpoint")
    ax.legend(fontsize=7, ncol=3)
    ax = axs[2, 0]
    for k, c in (("north", "tab:blue"), ("east", "tab:green"), ("down", "tab:red")):
        ax.plot(t, d[f"sp_{k}_m"], color=c, lw=1.5, alpha=0.5, label=f"{k} setpoint")
        ax.plot(t, d[f"est_{k}_m"], color=c, lw=0.8, label=f"{k} estimate")
    ax.set(xlabel="sim time (s)", ylabel="m", title="position: setpoint vs response")
    ax.legend(fontsize=7, ncol=3)
    ax = axs[2, 1]
    for k, c in (("p", "tab:blue"), ("q", "tab:green"), ("r", "tab:red")):
        ax.plot(t, d[f"sp_{k}_radps"], color=c, lw=1.5, alpha=0.5, label=f"{k} setpoint")
        ax.plot(t, d[f"{k}_radps"], color=c, lw=0.6, label=f"{k} measured")
    ax.set(xlabel="sim time (s)", ylabel="rad/s", title="body rates: setpoint vs response")
    ax.legend(fontsize=7, ncol=3)
    for a in axs.flat:
        a.grid(True, alpha=0.3)
    fig.suptitle(title, fontsize=11)
    _save(fig, path)
    ok = np.isfinite(err)
    return {"rows": int(len(t)),
            "horizontal_rmse_m": float(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else None,
            "down_rmse_m": float(np.sqrt(np.nanmean(err_d ** 2))) if ok.any() else None}
