"""``escort-replay info``: the report on a recording (JSON-ready dict) and its text form.

Topics with types, counts and QoS, metadata, command counts, event counts, and every episode
re-checked from its recorded poses (:func:`escort_sim.episode_check.check_episode`).
"""

from __future__ import annotations

import json
from typing import Any

from escort_sim.episode_check import check_episode
from escort_sim.ros.mcap_layout import COMMAND_LOG_TOPIC, META_CONFIG, META_VERSIONS
from escort_sim.ros.mcap_qos import qos_from_yaml
from escort_sim.ros.mcap_reader import Recording, load_timeline, recording_config
from escort_sim.timeline import Timeline, split_episodes


def analyze(rec: Recording, timeline: Timeline | None = None) -> dict[str, Any]:
    """The ``info`` report (JSON-ready)."""
    cfg = recording_config(rec)
    tl = timeline if timeline is not None else load_timeline(rec)
    episodes = split_episodes(tl, cfg)
    rows = [check_episode(ep, cfg) for ep in episodes]
    topics = []
    for ch in sorted(rec.channels.values(), key=lambda c: c.topic):
        topics.append({"topic": ch.topic, "type": ch.type_name, "count": ch.count,
                       "qos": _qos_summary(ch.metadata)})
    checked = [r for r in rows if r["check"] != "SKIPPED"]
    n = len(checked)

    def mean(xs: list[float | None]) -> float | None:
        xs2 = [x for x in xs if x is not None]
        return sum(xs2) / len(xs2) if xs2 else None

    summary = {
        "episodes": len(rows), "episodes_checked": n,
        "success_rate": mean([1.0 if r["success"] is True else 0.0 for r in checked]) if n else None,
        "success_rate_recomputed": mean([None if r["success_recomputed"] is None else
                                         float(bool(r["success_recomputed"])) for r in checked]),
        "breach_time_mean": mean([r["breach_time"] for r in checked]),
        "breach_time_mean_recomputed": mean([r["breach_time_recomputed"] for r in checked]),
        "breach_time_mean_recomputed_max": mean([
            r.get("breach_time_recomputed_max", r["breach_time_recomputed"]) for r in checked]),
        "mismatches": sum(r["check"] == "MISMATCH" for r in rows),
    }
    events = {}
    for _t, ev in tl.events:
        k = str(ev.get("kind"))
        events[k] = events.get(k, 0) + 1
    report = {
        "path": rec.path, "profile": rec.profile, "library": rec.library,
        "message_count": rec.message_count, "start_ns": rec.start_ns, "end_ns": rec.end_ns,
        "duration_s": (rec.end_ns - rec.start_ns) / 1e9 if rec.message_count else 0.0,
        "topics": topics, "metadata": sorted(rec.metadata),
        "config_hash": rec.metadata.get(META_CONFIG, {}).get("config_hash"),
        "versions": rec.metadata.get(META_VERSIONS, {}),
        "escort_ids": tl.escort_ids, "states": len(tl.frames), "event_counts": events,
        "event_time_base": tl.time_base,
        "commands": _command_summary(rec), "episodes": rows, "summary": summary,
        "check": ("NO_EPISODES" if n == 0 else ("MISMATCH" if summary["mismatches"] else "OK")),
    }
    if summary["mismatches"] and report["check"] != "MISMATCH":
        report["check"] = "MISMATCH"
    return report


def _qos_summary(meta: dict[str, str]) -> str:
    try:
        profiles = qos_from_yaml(meta.get("offered_qos_profiles", ""))
    except Exception:
        return "unparseable"
    if not profiles:
        return "-"
    p = profiles[0]
    depth = f" {p.depth}" if p.history.short_key == "keep_last" else ""
    return f"{p.reliability.short_key}, {p.durability.short_key}, {p.history.short_key}{depth}"


def _command_summary(rec: Recording) -> dict[str, Any]:
    if COMMAND_LOG_TOPIC not in rec.topics:
        return {}
    by_status: dict[str, int] = {}
    by_escort: dict[str, int] = {}
    for _t, msg, _l, _p in rec.iter_decoded([COMMAND_LOG_TOPIC]):
        try:
            c = json.loads(msg.data)
        except ValueError:
            continue
        s = str(c.get("status"))
        by_status[s] = by_status.get(s, 0) + 1
        e = str(c.get("escort"))
        by_escort[e] = by_escort.get(e, 0) + 1
    return {"total": sum(by_status.values()), "by_status": by_status, "by_escort": by_escort}


def format_report(rep: dict[str, Any]) -> str:
    def f(x: Any, fmt: str = "{:.2f}") -> str:
        return "-" if x is None else fmt.format(x)

    lines = [f"file:       {rep['path']}",
             f"profile:    {rep['profile']}   library: {rep['library']}",
             f"messages:   {rep['message_count']}   duration: {rep['duration_s']:.3f} s   "
             f"states: {rep['states']}   escorts seen: {rep['escort_ids'] or '-'}",
             f"metadata:   {', '.join(rep['metadata']) or '-'}"
             + (f"   config hash {rep['config_hash']}" if rep.get("config_hash") else ""),
             "", "topics:"]
    w = max([len(t["topic"]) for t in rep["topics"]] + [5])
    wt = max([len(t["type"]) for t in rep["topics"]] + [4])
    for t in rep["topics"]:
        lines.append(f"  {t['topic']:<{w}}  {t['type']:<{wt}}  {t['count']:>8}  {t['qos']}")
    if rep["commands"]:
        c = rep["commands"]
        lines.append("")
        lines.append(f"commands:   {c['total']} received  "
                     + ", ".join(f"{k} {v}" for k, v in sorted(c["by_status"].items())))
    if rep["event_counts"]:
        lines.append("events:     " + ", ".join(f"{k} {v}" for k, v in sorted(rep["event_counts"].items())))
    lines.append("")
    if rep["episodes"]:
        lines.append("episodes:")
        lines.append(f"  {'ep':>4} {'outcome':<17} {'recomputed':<17} {'len':>5} "
                     f"{'breach%':>8} {'recomputed%':>14}  check")
        for r in rep["episodes"]:
            recomp = f(r["breach_time_recomputed"])
            if r.get("breach_time_recomputed_max") is not None:  # last step's state not recorded
                recomp += f"..{r['breach_time_recomputed_max']:.2f}"
            lines.append(f"  {r['episode']:>4} {str(r['outcome']):<17} "
                         f"{str(r['outcome_recomputed'] or '-'):<17} {str(r['length']):>5} "
                         f"{f(r['breach_time']):>8} {recomp:>14}  {r['check']}")
            for p in r["problems"]:
                lines.append(f"         {'!' if r['check'] == 'MISMATCH' else '-'} {p}")
        s = rep["summary"]
        lines.append("")
        lines.append(f"success rate:  recorded {f(s['success_rate'], '{:.1%}')}   "
                     f"recomputed {f(s['success_rate_recomputed'], '{:.1%}')}   "
                     f"({s['episodes_checked']} of {s['episodes']} episodes checked)")
        hi = s.get("breach_time_mean_recomputed_max")
        lines.append(f"breach time:   recorded {f(s['breach_time_mean'])}%   "
                     f"recomputed {f(s['breach_time_mean_recomputed'])}"
                     + (f"..{hi:.2f}" if hi is not None and hi != s['breach_time_mean_recomputed']
                        else "") + "%")
        if any(r.get("breach_time_recomputed_max") is not None for r in rep["episodes"]):
            lines.append("               (a..b: the state after an episode's last step is not "
                         "recorded, so that step's breach is unknown)")
    else:
        lines.append("episodes:   none (no episode_start/episode_end events)")
    lines.append(f"check:         {rep['check']}")
    return "\n".join(lines)
