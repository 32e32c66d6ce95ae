"""A recorded frame as the paper's figure shows it, drawn with OpenCV (1200 x 700 RGB):

    top:    left | front | right cameras (400 x 300 each)
    bottom: the predicted attention over the front camera | BEV (ego frame, forward up:
            route, ground truth, detections, tracks with their predicted boxes, the LiDAR's
            obstacle cells where the recording keeps the model config, planned waypoints,
            the ego) | the frame's numbers (stamp, control, traffic, scores)

A frame is drawn from a `Drive` (in memory) or, for a video, a `DriveStream` (read as it
goes): both answer `at(topic, stamp)`, `last_json` and `metadata`.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from tqdm import tqdm

from client import foxglove
from client.messages import Control, Plan, State, Traffic
from m2da.geometry import box_corners, to_frame

from .mcap_controller import obstacle_cells, recorded_config
from .mcap_lights import ego_pose
from .mcap_tool import Drive, DriveStream, RecordingError

WIDTH, HEIGHT = 1200, 700
BEV_SCALE = 10.0  # px per m
BEV_EGO = (200, 320)  # ego's pixel in the 400 x 400 BEV panel
EGO_BOX = np.array([0.0, 0.0, 0.0, 4.5, 2.0])
FONT = cv2.FONT_HERSHEY_SIMPLEX


def render_at(drive: Drive, seconds: float, out: Path) -> tuple[int, int]:
    """Write the frame at (or just before) `seconds` of simulation time; returns (width, height)."""
    stamps = drive.stamps()
    if not stamps:
        raise RecordingError(f"recording {str(drive.path)!r} has no sensor frames")
    wanted = int(seconds * 1e9)
    stamp = max((s for s in stamps if s <= wanted), default=stamps[0])
    image = frame_image(drive, stamp)
    out.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(out), cv2.cvtColor(image, cv2.COLOR_RGB2BGR)):
        raise RecordingError(f"could not write {str(out)!r}")
    return image.shape[1], image.shape[0]


def render_video(stream: DriveStream, out: Path, fps: float = 20.0) -> int:
    """Every frame of the drive into an MP4 (OpenCV's mp4v codec), read as it goes; the frame count."""
    writer = cv2.VideoWriter(str(out), cv2.VideoWriter_fourcc(*"mp4v"), fps, (WIDTH, HEIGHT))
    if not writer.isOpened():
        raise RecordingError(f"OpenCV cannot write the video {str(out)!r}")
    frames = 0
    for stamp in tqdm(stream.frames(), desc="video", unit="frame"):
        writer.write(cv2.cvtColor(frame_image(stream, stamp), cv2.COLOR_RGB2BGR))
        frames += 1
    writer.release()
    return frames


def frame_image(drive: Drive, stamp: int) -> np.ndarray:
    canvas = np.zeros((HEIGHT, WIDTH, 3), np.uint8)
    images = {}
    for i, name in enumerate(("left", "front", "right")):
        payload = drive.at(f"sensor/camera/{name}", stamp)
        if payload is None:
            continue
        encoding = foxglove.COMPRESSED_IMAGE if _is_jpeg(payload) else foxglove.RAW_IMAGE
        images[name] = foxglove.decode_image(encoding, payload)[1]
        canvas[:300, 400 * i:400 * (i + 1)] = cv2.resize(images[name], (400, 300), interpolation=cv2.INTER_AREA)
        _label(canvas, name, (400 * i + 8, 20))
    canvas[300:600, :400] = attention_panel(drive, stamp, images.get("front"))
    canvas[300:700, 400:800] = bev_panel(drive, stamp)
    canvas[300:700, 800:1200] = text_panel(drive, stamp)
    return canvas


def attention_panel(drive: Drive, stamp: int, front: np.ndarray | None) -> np.ndarray:
    """The front image with the predicted attention (jet colours) over the model's crop."""
    panel = np.zeros((300, 400, 3), np.uint8)
    if front is None:
        return panel
    panel[:] = cv2.resize(front, (400, 300), interpolation=cv2.INTER_AREA)
    payload = drive.at("attention", stamp)
    if payload is not None:
        att = foxglove.decode_attention(payload)[1]
        fraction = float(drive.metadata.get("drive", {}).get("front_crop_fraction", 0.875))
        side = int(round(300 * fraction))
        top, left = (300 - side) // 2, (400 - side) // 2
        heat = cv2.applyColorMap((np.clip(cv2.resize(att, (side, side)), 0, 1) * 255).astype(np.uint8),
                                 cv2.COLORMAP_JET)[..., ::-1]
        region = panel[top:top + side, left:left + side]
        panel[top:top + side, left:left + side] = (0.55 * region + 0.45 * heat).astype(np.uint8)
        cv2.rectangle(panel, (left, top), (left + side - 1, top + side - 1), (255, 255, 255), 1)
        _label(panel, "predicted driver attention", (8, 20))
    else:
        _label(panel, "front (no attention recorded)", (8, 20))
    return panel


def bev_panel(drive: Drive, stamp: int) -> np.ndarray:
    panel = np.full((400, 400, 3), 30, np.uint8)

    def px(xy: np.ndarray) -> np.ndarray:  # ego (x forward, y left) -> pixels, forward up
        xy = np.asarray(xy, float).reshape(-1, 2)
        return np.column_stack([BEV_EGO[0] - xy[:, 1] * BEV_SCALE, BEV_EGO[1] - xy[:, 0] * BEV_SCALE]) \
            .round().astype(np.int32)

    for r in range(10, 60, 10):
        cv2.circle(panel, BEV_EGO, int(r * BEV_SCALE), (55, 55, 55), 1)
    pose = _pose(drive, stamp)
    route = drive.last_json("truth/route")
    if pose is not None and route is not None:
        cv2.polylines(panel, [px(_to_ego(np.array(route["points"]), pose))], False, (40, 140, 200), 2)
    actors = drive.at("truth/actors", stamp)
    if pose is not None and actors is not None:
        for e in SceneUpdate.FromString(actors).entities:
            world_box = np.array(foxglove.cube_box(e.cubes[0]))
            box = world_box.copy()
            box[:2] = _to_ego(world_box[None, :2], pose)[0]
            box[2] = world_box[2] - pose[2]
            cv2.polylines(panel, [px(box_corners(box)[0])], True, (230, 230, 230), 1)
    objects = drive.at("objects", stamp)
    if objects is not None:
        agents = foxglove.decode_objects(objects)
        for det in agents.detections:
            cv2.polylines(panel, [px(box_corners(det[:5])[0])], True, (255, 150, 0), 1)
        for box, pred in zip(agents.tracks, agents.predicted):
            cv2.fillPoly(panel, [px(box_corners(box)[0])], (40, 110, 255))
            for centre in pred:
                moved = np.array([*centre, *box[2:]])
                cv2.polylines(panel, [px(box_corners(moved)[0])], True, (40, 110, 255), 1)
    legend = [("truth", (230, 230, 230)), ("detections", (255, 150, 0)), ("tracks + predicted", (40, 110, 255)),
              ("plan", (60, 230, 60))]
    cfg, lidar = recorded_config(drive.metadata), drive.at("sensor/lidar", stamp)
    cells = obstacle_cells(lidar, cfg) if cfg is not None and lidar is not None else None
    if cells is not None:  # what the safety program sweeps the plan against
        for x, y in px(cells):
            cv2.rectangle(panel, (int(x) - 1, int(y) - 1), (int(x) + 1, int(y) + 1), (220, 60, 60), -1)
        legend.append(("LiDAR obstacles", (220, 60, 60)))
    plan = drive.at("plan", stamp)
    if plan is not None:
        for p in px(np.array(Plan.decode(plan).waypoints)):
            cv2.circle(panel, (int(p[0]), int(p[1])), 3, (60, 230, 60), -1)
    cv2.fillPoly(panel, [px(box_corners(EGO_BOX)[0])], (60, 230, 60))
    for i, (text, colour) in enumerate(legend):
        _label(panel, text, (8, 20 + 18 * i), colour)
    return panel


def text_panel(drive: Drive, stamp: int) -> np.ndarray:
    panel = np.full((400, 400, 3), 15, np.uint8)
    lines = [f"t = {stamp / 1e9:.2f} s"]
    state = drive.at("state", stamp)
    if state is not None:
        s = State.decode(state)
        lines += [f"speed {s.speed:.1f} m/s, command {s.command}",
                  f"target point ({s.target_point[0]:.1f}, {s.target_point[1]:.1f}) m"]
    control = drive.at("control", stamp)
    if control is not None:
        c = Control.decode(control)
        lines += [f"steer {c.steer:+.2f} throttle {c.throttle:.2f} brake {c.brake:.2f}", f"reason: {c.reason}"]
    traffic = drive.at("traffic", stamp)
    if traffic is not None:
        t = Traffic.decode(traffic)
        lines += [f"red light {t.red_light:.2f} stop sign {t.stop_sign:.2f}", f"junction {t.junction:.2f}"]
    meta = drive.metadata.get("drive", {})
    lines += ["", f"route {meta.get('route_id', '?')} ({meta.get('agent', '?')})",
              f"checkpoint {str(meta.get('checkpoint_digest', '-'))[:12]}"]
    result = drive.last_json("results/route")
    if result is not None:
        s = result["record"]["scores"]
        lines.append(f"DS {s['score_composed']:.1f} RC {s['score_route']:.1f} IS {s['score_penalty']:.2f}")
    for i, line in enumerate(lines):
        _label(panel, line, (12, 30 + 24 * i))
    return panel


def _pose(drive: Drive, stamp: int) -> tuple[float, float, float] | None:
    payload = drive.at("truth/ego_pose", stamp)
    return None if payload is None else ego_pose(payload)


def _to_ego(xy: np.ndarray, pose: tuple[float, float, float]) -> np.ndarray:
    return to_frame(xy, *pose)


def _is_jpeg(payload: bytes) -> bool:
    try:
        return foxglove.CompressedImage.FromString(payload).format == "jpeg"
    except Exception:  # a RawImage does not parse as a CompressedImage with a format
        return False


def _label(img: np.ndarray, text: str, org: tuple[int, int], colour=(235, 235, 235)) -> None:
    cv2.putText(img, text, org, FONT, 0.5, colour, 1, cv2.LINE_AA)
