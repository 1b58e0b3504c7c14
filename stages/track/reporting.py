"""The track stage's part of the reports: its headline figures (summary.json, index.html, the log
line) and its badge and metrics on report.html, from its ``tracking`` report."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from mocap.pipeline.report_html import escape, fmt
from mocap.pipeline.reporting import Column, Headline, ReportPart

__all__ = ["COLUMNS", "headline", "report_part"]

COLUMNS = (
    Column(key="fall", label="fall", numeric=False),
    Column(key="mpjpe_m", label="MPJPE (cm)", scale=100.0, digits=2),
    Column(key="mpjpe_upper_m", label="upper (cm)", scale=100.0, digits=2),
    Column(key="foot_skate_cm_s", label="skate (cm/s)"),
    Column(key="realtime_factor", label="real-time"),
)


def headline(reports: Mapping[str, Any]) -> Headline:
    tracking = reports.get("tracking") or {}
    mpjpe = tracking.get("mpjpe_m") or {}
    fall = tracking.get("fall")
    direction = fall.get("direction") if isinstance(fall, Mapping) else None
    values = {
        "fall": direction,
        "mpjpe_m": mpjpe.get("all"),
        "mpjpe_upper_m": mpjpe.get("upper_body"),
        "mpjpe_lower_m": mpjpe.get("lower_body"),
        "foot_skate_cm_s": tracking.get("foot_skate_cm_s"),
        "realtime_factor": tracking.get("realtime_factor"),
    }
    words = []
    if values["mpjpe_m"] is not None:
        words.append(f"MPJPE {100.0 * values['mpjpe_m']:.1f} cm")
    if values["mpjpe_m"] is not None or direction:
        words.append(f"fall {direction}" if direction else "no fall")
    return Headline(values=values, text="  ".join(words))


def report_part(reports: Mapping[str, Any]) -> ReportPart:
    tracking = reports.get("tracking") or {}
    if not tracking:
        return ReportPart()
    fall = tracking.get("fall")
    badge = f'<span class="badge warn">fall: {escape(fall["direction"])} at {fall["t"]:.2f} s</span>' if fall else '<span class="badge none">no fall</span>'
    mpjpe = tracking.get("mpjpe_m") or {}
    assist = tracking.get("root_assist") or {}
    facts = (
        ("MPJPE all / lower / upper", " / ".join(fmt(mpjpe.get(k), 100.0, 2) for k in ("all", "lower_body", "upper_body")) + " cm"),
        ("stance foot skate", fmt(tracking.get("foot_skate_cm_s"), digits=2, unit=" cm/s")),
        ("max penetration", fmt(tracking.get("max_penetration_m"), 1000.0, 1, " mm")),
        ("lowest hip / reference", fmt(tracking.get("hip_height_ratio_min"), digits=2)),
        ("head impact speed", fmt(tracking.get("head_impact_speed"), digits=2, unit=" m/s")),
        ("root assist", f'{fmt(assist.get("impulse_Ns"), digits=1)} N s, {fmt(assist.get("mean_fraction_of_weight"), 100.0, 1)} % of body weight on the mean, '
                        f'{fmt(assist.get("peak_fraction_of_weight"), 100.0, 0)} % at its peak, acting on {fmt(assist.get("acting_fraction_of_ticks"), 100.0, 0)} % of the ticks'),
        ("reference's balance", _balance(tracking.get("reference_balance") or {})),
        ("first ground contacts", ", ".join(f"{escape(b)} {s:.2f} s" for b, s in (tracking.get("first_ground_contact") or {}).items()) or "-"),
        ("engine", f'MuJoCo {escape(tracking.get("mujoco_version", ""))}, {fmt(tracking.get("timestep"), 1000.0, 1)} ms step, {fmt(tracking.get("control_rate"), digits=0)} Hz control'),
    )
    return ReportPart(badges=badge, facts=facts)


def _balance(balance: Mapping[str, Any]) -> str:
    """What the reference asks of the soles, in words."""
    if not balance:
        return "-"
    return (f'its zero-moment point outside the soles on {fmt(balance.get("zmp_outside_fraction_of_standing"), 100.0, 0)} % of the ticks it stands, '
            f'{fmt(balance.get("zmp_outside_median_m"), 100.0, 1)} cm on the median; followed exactly it needs at least '
            f'{fmt(balance.get("implied_force_mean_fraction_of_weight"), 100.0, 1)} % of body weight at the pelvis on the mean')
