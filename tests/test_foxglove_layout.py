"""foxglove/escort_layout.json: generated from the code (no drift), names only real topics, and its
user scripts compute what the engine computes (run under Node.js with the TypeScript types
stripped; skipped where node is missing)."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("tf2_msgs.msg", reason="tf2_msgs is built by ./setup.sh (scripts/build_interfaces.sh)")

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "foxglove"))

import make_layout  # noqa: E402

from escort_msgs_py import convert, events, tf, topics  # noqa: E402

LAYOUT = json.loads((REPO / "foxglove" / "escort_layout.json").read_text())
SCRIPT_OUT = re.compile(r'export const output = "([^"]+)";')
SCRIPT_IN = re.compile(r"export const inputs = \[([^\]]*)\];")


def test_committed_layout_is_the_generated_one():
    assert make_layout.render(make_layout.build()) == (REPO / "foxglove" / "escort_layout.json").read_text(), \
        "foxglove/escort_layout.json is stale: run .venv/bin/python foxglove/make_layout.py"


def _script_outputs() -> set[str]:
    return {SCRIPT_OUT.search(s["sourceCode"]).group(1) for s in LAYOUT["userNodes"].values()}


def _is_known(topic: str) -> bool:
    return topics.topic_type(topic) is not None or topic in topics.GLOBAL_TOPIC_TYPES or topic in _script_outputs()


def _topic_of_path(path: str) -> str:
    return path.split(".", 1)[0]


def test_layout_names_only_real_topics():
    cfg = LAYOUT["configById"]
    used = set(cfg["3D!world"]["topics"])
    for pid, panel in cfg.items():
        for p in panel.get("paths", []):
            used.add(_topic_of_path(p["value"]))
        if "topicPath" in panel:
            used.add(_topic_of_path(panel["topicPath"]))
        if "topicToRender" in panel:
            used.add(panel["topicToRender"])
    for s in LAYOUT["userNodes"].values():
        used |= set(json.loads("[" + SCRIPT_IN.search(s["sourceCode"]).group(1) + "]"))
    unknown = sorted(t for t in used if not _is_known(t))
    assert not unknown, f"the layout names topics that escort_msgs_py does not define: {unknown}"
    # every escort's three scans, and the markers
    assert topics.MARKERS in used and topics.escort_topic(7, topics.SCAN_OBSTACLES) in used
    # the panels the issue asks for
    kinds = {pid.split("!")[0] for pid in cfg}
    assert {"3D", "Plot", "RosOut"} <= kinds
    assert cfg["3D!world"]["followTf"] == topics.MAP_FRAME


def test_every_panel_in_the_tree_is_configured():
    ids = set()

    def walk(node):
        if isinstance(node, str):
            ids.add(node)
        else:
            walk(node["first"])
            walk(node["second"])

    walk(LAYOUT["layout"])
    assert ids == set(LAYOUT["configById"])


# --------------------------------------------------------------------------- the user scripts, run

def strip_types(ts: str) -> str:
    """The TypeScript subset the layout's scripts use -> JavaScript (test-only)."""
    js = re.sub(r'^import \{[^}]*\} from "\./types";\n', "", ts, flags=re.M)
    js = re.sub(r"^type \w+ = \{.*?^\};\n", "", js, flags=re.M | re.S)
    js = re.sub(r"^type \w+ = [^\n]*;\n", "", js, flags=re.M)
    js = re.sub(r"^export default function", "function", js, flags=re.M)
    js = re.sub(r"^export const", "const", js, flags=re.M)
    js = re.sub(r"function (\w+)\((\w+): [^)]*\): [^{]*\{", r"function \1(\2) {", js)
    js = re.sub(r"^(\s*let \w+): [^;=]+;", r"\1;", js, flags=re.M)
    return js


HARNESS = """
const fs = require("fs");
const events = JSON.parse(fs.readFileSync(0, "utf8"));
const out = events.map((e) => { const r = script(e); return r === undefined ? null : r; });
process.stdout.write(JSON.stringify({ inputs, output, out }));
"""


def run_script(script_id: str, inputs: list[dict]) -> dict:
    node = shutil.which("node")
    if node is None:
        pytest.skip("node not installed")
    js = strip_types(LAYOUT["userNodes"][script_id]["sourceCode"]) + HARNESS
    res = subprocess.run([node, "-e", js], input=json.dumps(inputs), capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, f"{script_id} failed under node:\n{res.stderr}\n--- js ---\n{js}"
    return json.loads(res.stdout)


def _time(stamp) -> dict:  # Foxglove's ROS 2 Time: {sec, nsec}
    return {"sec": int(stamp.sec), "nsec": int(stamp.nanosec)}


def _odom_dict(msg) -> dict:
    p = msg.pose.pose.position
    return {"header": {"stamp": _time(msg.header.stamp), "frame_id": msg.header.frame_id},
            "pose": {"pose": {"position": {"x": p.x, "y": p.y, "z": p.z}}}}


def _poses_dict(msg) -> dict:
    return {"header": {"stamp": _time(msg.header.stamp), "frame_id": msg.header.frame_id},
            "poses": [{"position": {"x": q.position.x, "y": q.position.y, "z": q.position.z}} for q in msg.poses]}


def test_step_metrics_script_matches_the_engine():
    """The script's breach flag and running-step reward equal the engine's, step by step, from
    the messages the simulator publishes (odometry and obstacle poses)."""
    from escort_sim.baselines import StaticFormation
    from escort_sim.config import SimConfig
    from escort_sim.env import EscortEnv

    cfg = SimConfig().replace(**{"escorts.count": 3, "obstacles.count": 60})
    env = EscortEnv(cfg, 1, seed=4, auto_reset=False)
    obs = env.reset()
    ctrl = StaticFormation()
    feed, expect = [], []
    for s in range(1, 400):
        breach_before = int(env.state.breach_steps[0])
        obs, r, term, trunc, info = env.step(ctrl(obs, env))
        if info["done"][0]:
            break
        stamp = convert.stamp_for_step(s, cfg.world.dt)
        odom = convert.make_odometry(env.state.payload_pos[0], (0.0, 0.0), stamp)
        poses = convert.make_pose_array(env.state.obstacle_pos[0], stamp)
        feed += [{"topic": topics.OBSTACLES, "message": _poses_dict(poses), "receiveTime": _time(stamp)},
                 {"topic": topics.PAYLOAD_ODOM, "message": _odom_dict(odom), "receiveTime": _time(stamp)}]
        expect.append((float(r[0]), int(env.state.breach_steps[0]) - breach_before))
    assert len(expect) > 50
    got = run_script("escort-step-metrics", feed)
    assert got["output"] == make_layout.STEP_OUT
    results = got["out"]
    assert results[0::2] == [None] * len(expect)  # the obstacles alone: wait for the odometry
    outs = results[1::2]
    assert sum(e[1] for e in expect) > 0, "pick a scene where the cordon is breached"
    for i, ((reward, breach), m) in enumerate(zip(expect, outs)):
        assert m["breach"] == breach, f"step {i + 1}"
        assert m["reward"] == pytest.approx(reward, abs=2e-6), f"step {i + 1}"
        assert m["obstacles_in_cordon"] >= breach


def test_events_scripts():
    ev = [events.make_event("episode_start", t=0.0, step=0, episode=3),
          events.make_event("escort_left", t=1.2, step=6, escort=2, reason="timeout"),
          events.make_event("episode_end", t=9.8, step=49, episode=3, outcome="goal", success=True, length=49,
                            breach_time=12.5, return_=0.75, n_escorts=3),
          "not json"]
    feed = [{"topic": topics.EVENTS, "message": {"data": text}, "receiveTime": {"sec": i, "nsec": 5}}
            for i, text in enumerate(ev)]
    log = run_script("escort-events-log", feed)["out"]
    assert [m["level"] for m in log] == [20, 30, 20, 40]
    assert log[1]["msg"].startswith("escort_left (step 6") and "escort=2" in log[1]["msg"]
    assert log[1]["stamp"] == {"sec": 1, "nsec": 5} and log[0]["name"] == topics.SIM_NODE_NAME
    eps = run_script("escort-episode-metrics", feed)["out"]
    assert eps[0] is None and eps[1] is None and eps[3] is None
    assert eps[2] == {"episode": 3, "return": 0.75, "breach_time": 12.5, "success": 1, "length": 49}


def test_type_stripper_leaves_no_annotation():
    for s in LAYOUT["userNodes"].values():
        js = strip_types(s["sourceCode"])
        assert "import " not in js and "\ntype " not in js and ": Input<" not in js and "export " not in js
