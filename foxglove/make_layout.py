#!/usr/bin/env python3
"""Write foxglove/escort_layout.json, the Foxglove layout for escort-teams recordings and live runs.

    .venv/bin/python foxglove/make_layout.py            # rewrite foxglove/escort_layout.json
    .venv/bin/python foxglove/make_layout.py --check    # exit 1 if the committed file is stale

Edit this file, not the JSON: topic names come from escort_msgs_py (topics, tf), the world size
and the reward constants from the config tree's defaults (escort_sim.config.SimConfig), so the
layout cannot drift from the code (tests/test_foxglove_layout.py regenerates and compares it, and
runs the user scripts under Node.js against the engine's own numbers).

Panels: a 3D view of the map frame (markers, every escort's three scans, TF axes), a plot of the
cordon breach and the per-step reward, a plot of each episode's return and breach time, and the
events log (the simulator's JSON events as a Log panel, plus the raw last event). Three Foxglove
user scripts turn the recorded topics into what the panels plot (Foxglove runs them in the app).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from escort_msgs_py import topics  # noqa: E402
from escort_sim.config import SimConfig  # noqa: E402

OUT = Path(__file__).resolve().parent / "escort_layout.json"
TITLE = "foxglovePanelTitle"
STEP_OUT = "/studio_script/escort_step"
EPISODE_OUT = "/studio_script/escort_episodes"
EVENTS_LOG_OUT = "/studio_script/escort_events"
CHANNEL_COLORS = {topics.SCAN_ESCORTS: "#58a6ffff", topics.SCAN_PAYLOAD: "#3fb950ff", topics.SCAN_OBSTACLES: "#f85149ff"}
WARN_KINDS = ("escort_left", "escort_refused", "command_rejected", "step_timeout")


def step_metrics_script(cfg: SimConfig) -> str:
    return f"""// Per-step cordon metrics, computed as escort_sim computes them (physics.cordon_penalty):
// obstacles closer than the cordon radius to the payload (nearest periodic image) breach it;
// reward = r_step - c * sum(1 - d / S) on a running step (goal and collision bonuses come with
// the episode_end event). Constants: the config tree's defaults (foxglove/make_layout.py).
import {{ Input, Message }} from "./types";

type Odometry = Message<"nav_msgs/msg/Odometry">;
type PoseArray = Message<"geometry_msgs/msg/PoseArray">;
type Time = {{ sec: number; nsec: number }};
type StepMetrics = {{
  stamp: Time;
  breach: number;
  obstacles_in_cordon: number;
  cordon_penalty: number;
  reward: number;
}};

export const inputs = ["{topics.PAYLOAD_ODOM}", "{topics.OBSTACLES}"];
export const output = "{STEP_OUT}";

const WORLD_SIZE = {cfg.world.size!r};
const CORDON_RADIUS = {cfg.reward.cordon_radius!r};
const CORDON_COEF = {cfg.reward.cordon_coef!r};
const STEP_REWARD = {cfg.reward.step!r};

let payload: Odometry | undefined;
let obstacles: PoseArray | undefined;

function wrap(d: number): number {{
  return d - WORLD_SIZE * Math.round(d / WORLD_SIZE);
}}

export default function script(event: Input<"{topics.PAYLOAD_ODOM}"> | Input<"{topics.OBSTACLES}">): StepMetrics | undefined {{
  if (event.topic === "{topics.PAYLOAD_ODOM}") {{
    payload = event.message;
  }} else {{
    obstacles = event.message;
  }}
  if (payload === undefined || obstacles === undefined) {{
    return undefined;
  }}
  const a = payload.header.stamp;
  const b = obstacles.header.stamp;
  if (a.sec !== b.sec || a.nsec !== b.nsec) {{
    return undefined; // wait for both messages of the same step
  }}
  const px = payload.pose.pose.position.x;
  const py = payload.pose.pose.position.y;
  let inside = 0;
  let penalty = 0;
  for (const pose of obstacles.poses) {{
    const d = Math.hypot(wrap(pose.position.x - px), wrap(pose.position.y - py));
    if (d < CORDON_RADIUS) {{
      inside += 1;
      penalty += 1 - d / CORDON_RADIUS;
    }}
  }}
  return {{
    stamp: a,
    breach: inside > 0 ? 1 : 0,
    obstacles_in_cordon: inside,
    cordon_penalty: penalty,
    reward: STEP_REWARD - CORDON_COEF * penalty,
  }};
}}
"""


def episode_metrics_script() -> str:
    return f"""// One message per finished episode, from the simulator's episode_end events.
import {{ Input }} from "./types";

type EpisodeMetrics = {{
  episode: number;
  return: number;
  breach_time: number;
  success: number;
  length: number;
}};

export const inputs = ["{topics.EVENTS}"];
export const output = "{EPISODE_OUT}";

export default function script(event: Input<"{topics.EVENTS}">): EpisodeMetrics | undefined {{
  let e;
  try {{
    e = JSON.parse(event.message.data);
  }} catch {{
    return undefined;
  }}
  if (e.kind !== "episode_end") {{
    return undefined;
  }}
  return {{
    episode: e.episode,
    return: e["return"],
    breach_time: e.breach_time,
    success: e.success ? 1 : 0,
    length: e.length,
  }};
}}
"""


def events_log_script() -> str:
    warn = ", ".join(f'"{k}"' for k in WARN_KINDS)
    return f"""// The simulator's JSON events (one std_msgs/String each) as rcl_interfaces/msg/Log lines for the
// Log panel: team changes, rejected commands and step timeouts as WARN, the rest as INFO,
// unparsable text as ERROR.
import {{ Input, Message }} from "./types";

type Log = Message<"rcl_interfaces/msg/Log">;

export const inputs = ["{topics.EVENTS}"];
export const output = "{EVENTS_LOG_OUT}";

const WARN_KINDS = [{warn}];
const INFO = 20;
const WARN = 30;
const ERROR = 40;

export default function script(event: Input<"{topics.EVENTS}">): Log {{
  const text = event.message.data;
  let level = ERROR;
  let msg = "unparsable event: " + text;
  try {{
    const e = JSON.parse(text);
    level = WARN_KINDS.includes(e.kind) ? WARN : INFO;
    const rest = Object.keys(e)
      .filter((k) => k !== "kind" && k !== "t" && k !== "step")
      .map((k) => k + "=" + JSON.stringify(e[k]))
      .join(" ");
    msg = e.kind + " (step " + e.step + ", t " + e.t + " s) " + rest;
  }} catch {{
    // keep the ERROR line
  }}
  return {{ stamp: event.receiveTime, level: level, name: "{topics.SIM_NODE_NAME}", msg: msg, file: "", function: "", line: 0 }};
}}
"""


def plot(title: str, paths: list[tuple[str, str, str]], ylabel: str) -> dict:
    return {TITLE: title, "paths": [
        {"value": v, "label": label, "color": color, "enabled": True, "timestampMethod": "receiveTime"}
        for v, label, color in paths],
        "showLegend": True, "legendDisplay": "top", "showPlotValuesInLegend": True, "showXAxisLabels": True,
        "showYAxisLabels": True, "isSynced": True, "xAxisVal": "timestamp", "yAxisLabel": ylabel}


def scene_panel(cfg: SimConfig) -> dict:
    half = cfg.world.size / 2
    scan_topics = {}
    for k in range(cfg.escorts.max_count):
        for rel in topics.SCAN_TOPICS:
            scan_topics[topics.escort_topic(k, rel)] = {
                "visible": True, "colorMode": "flat", "flatColor": CHANNEL_COLORS[rel], "pointSize": 3}
    return {
        TITLE: "World (map): markers, scans (escorts blue, payload green, obstacles red), TF",
        "followTf": topics.MAP_FRAME, "followMode": "follow-none",
        "cameraState": {"perspective": False, "distance": cfg.world.size * 1.5, "phi": 0, "thetaOffset": 0,
                        "targetOffset": [half, half, 0], "target": [0, 0, 0], "targetOrientation": [0, 0, 0, 1],
                        "fovy": 45, "near": 0.5, "far": 5000},
        "scene": {"transforms": {"showLabel": True, "axisScale": 1.0, "lineWidth": 1}},
        "transforms": {},
        "topics": {
            topics.MARKERS: {"visible": True},
            **scan_topics,
            topics.OBSTACLES: {"visible": False},
            topics.PAYLOAD_ODOM: {"visible": False},
        },
        "layers": {"grid": {"visible": True, "frameLocked": True, "label": "World (torus) grid", "instanceId": "grid",
                            "layerId": "foxglove.Grid", "frameId": topics.MAP_FRAME, "size": cfg.world.size,
                            "divisions": 10, "lineWidth": 1, "color": "#248eff40", "position": [half, half, 0],
                            "rotation": [0, 0, 0], "order": 1}},
    }


def build(cfg: SimConfig | None = None) -> dict:
    cfg = cfg or SimConfig()
    config = {
        "3D!world": scene_panel(cfg),
        "Plot!step": plot("Cordon breach and reward per step", [
            (f"{STEP_OUT}.breach", "breach (an obstacle inside the cordon)", "#f85149"),
            (f"{STEP_OUT}.obstacles_in_cordon", "obstacles inside the cordon", "#d29922"),
            (f"{STEP_OUT}.reward", "reward of a running step", "#3fb950")], "per step"),
        "Plot!episodes": plot("Episodes: return and breach time", [
            (f"{EPISODE_OUT}.return", "team return", "#58a6ff"),
            (f"{EPISODE_OUT}.breach_time", "breach time (% of steps)", "#f85149"),
            (f"{EPISODE_OUT}.success", "success (1 = goal)", "#3fb950")], "per episode"),
        "RosOut!events": {TITLE: f"Events ({topics.EVENTS})", "searchTerms": [], "minLogLevel": 1,
                          "topicToRender": EVENTS_LOG_OUT},
        "RawMessages!lastevent": {TITLE: "Last event (raw JSON)", "topicPath": f"{topics.EVENTS}.data",
                                  "diffEnabled": False, "diffMethod": "custom", "diffTopicPath": "",
                                  "showFullMessageForDiff": False},
    }
    tree = {"direction": "row", "splitPercentage": 60, "first": "3D!world",
            "second": {"direction": "column", "splitPercentage": 55,
                       "first": {"direction": "column", "splitPercentage": 50, "first": "Plot!step",
                                 "second": "Plot!episodes"},
                       "second": {"direction": "column", "splitPercentage": 75, "first": "RosOut!events",
                                  "second": "RawMessages!lastevent"}}}
    scripts = {
        "escort-step-metrics": {"name": "escort_step_metrics", "sourceCode": step_metrics_script(cfg)},
        "escort-episode-metrics": {"name": "escort_episode_metrics", "sourceCode": episode_metrics_script()},
        "escort-events-log": {"name": "escort_events_log", "sourceCode": events_log_script()},
    }
    return {"configById": config, "globalVariables": {}, "userNodes": scripts,
            "playbackConfig": {"speed": 1.0}, "layout": tree}


def render(layout: dict) -> str:
    return json.dumps(layout, indent=2) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--check", action="store_true", help="compare with the committed file instead of writing")
    a = p.parse_args(argv)
    text = render(build())
    if a.check:
        if not OUT.is_file() or OUT.read_text() != text:
            print(f"{OUT.relative_to(REPO)} is stale: run foxglove/make_layout.py", file=sys.stderr)
            return 1
        return 0
    OUT.write_text(text)
    print(f"wrote {OUT.relative_to(REPO)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
