"""Regenerate the sample files of docs/examples (see docs/robot.md, "Trackers").

    python docs/examples/make_examples.py

A simulated session of 10 steps, 2 s each, as a robot with a head-pose tracker runs it: the
person faces the pointed cube, with a yaw spread of 3 degrees for the cube they expect
(action 3) and 15 for the others, plus 0.05 degree per unit of the parameter's distance from
20; the robot estimates the engagement of each trial from the tracker's reliable frames
(confidence >= 0.8) with EngagementEstimator, rewards the agent with the head-pose channel's
reward and logs every step. The same frames are written as three tracker recordings: OpenFace
2.x CSV (timestamps from the start of the video, which starts at the first decision), plain
CSV and JSON lines (Unix time; a live tracker that loses the face sends nothing).
`engagerl estimate` of any of them with the session log gives back the logged estimates.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from engagerl.agent import OnlineAgent
from engagerl.headpose.estimator import EngagementEstimator
from engagerl.headpose.trackers import DEFAULT_MIN_CONFIDENCE, read_scene
from engagerl.sessionlog import SessionLog, agent_record
from engagerl.task import TaskConfig, reward

HERE = Path(__file__).parent
T0 = 1765800000.0  # Unix time of the first decision; the OpenFace video starts here too
STEPS, TRIAL_S, FPS = 10, 2.0, 10.0


def main() -> None:
    rng = np.random.default_rng(2018)
    scene = read_scene(HERE / "cubes.toml")
    agent = OnlineAgent("meta", preset="tcds-best", seed=4)
    agent.act()
    log_path = HERE / "session.csv"
    log_path.unlink(missing_ok=True)
    frames = []  # (time since T0, yaw degrees, confidence, success)
    task = TaskConfig()
    estimator = EngagementEstimator.from_task(task)
    with SessionLog(log_path) as log:
        log.append(agent_record(agent, None, None, time=T0))
        for step in range(1, STEPS + 1):
            executed = agent.decision
            target = scene.target(executed.action)
            spread = (3.0 if executed.action == 3 else 15.0) + 0.05 * abs(executed.param - 20)
            t_start = (step - 1) * TRIAL_S
            used = []
            for i in range(int(TRIAL_S * FPS)):
                t = round(t_start + i / FPS, 3)
                lost = rng.random() < 0.05
                conf = 0.2 if lost else round(float(rng.uniform(0.7, 0.99)), 2)
                yaw = round(target + spread * float(rng.standard_normal()), 3)
                frames.append((t, yaw, conf, 0 if lost else 1))
                if not lost and conf >= DEFAULT_MIN_CONFIDENCE:
                    used.append(yaw)
            previous = estimator.e_hat
            e_hat = estimator.update(used, target)
            r = reward(e_hat, previous, task.lam, task.e_min, task.e_max)
            agent.learn(r)
            log.append(agent_record(agent, executed, r, time=T0 + step * TRIAL_S, e_hat=e_hat,
                                    interval=estimator.interval, target_yaw=target,
                                    yaws=used))
    # OpenFace 2.x FeatureExtraction: a subset of its columns, names and values after ", ".
    head = ("frame, face_id, timestamp, confidence, success, gaze_angle_x, gaze_angle_y, "
            "pose_Tx, pose_Ty, pose_Tz, pose_Rx, pose_Ry, pose_Rz, AU01_r, AU45_c")
    lines = [head]
    for k, (t, yaw, conf, ok) in enumerate(frames, start=1):
        ry = math.radians(yaw) if ok else 0.0
        lines.append(", ".join([str(k), "0", f"{t:.3f}", f"{conf:.2f}", str(ok), "0.012",
                                "0.105", "3.1", "-101.4", "902.7", "0.081", f"{ry:.6f}",
                                "-0.024", "0.31", "0"]))
    (HERE / "openface.csv").write_text("\n".join(lines) + "\n")
    csv_lines = ["timestamp,yaw_deg,confidence"]
    json_lines = []
    for t, yaw, conf, ok in frames:
        if not ok:  # a live tracker that lost the face sends nothing
            continue
        csv_lines.append(f"{T0 + t:.3f},{yaw},{conf}")
        json_lines.append(json.dumps({"timestamp": round(T0 + t, 3), "yaw_deg": yaw,
                                      "confidence": conf}))
    (HERE / "yaw.csv").write_text("\n".join(csv_lines) + "\n")
    (HERE / "yaw.jsonl").write_text("\n".join(json_lines) + "\n")


if __name__ == "__main__":
    main()
