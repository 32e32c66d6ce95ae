"""MCAP recording: every topic decodes with the schema stored beside it; the writer flushes
often enough that a killed drive loses about a second; recover, render and replay work."""

import hashlib
import json
import math
import signal
import subprocess
import sys
import time

import cv2
import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader
from zenoh_helpers import endpoint, free_port, running

from client.client import M2DAClient
from client.messages import State
from client.schema import validate
from client.session import zenoh_config
from m2da.config import preset
from m2da.controller import STANDING
from sim_client import (
    mcap_clearance,
    mcap_controller,
    mcap_lights,
    mcap_paths,
    mcap_redlights,
    mcap_timeline,
    mcap_tool,
    vehicle,
)
from sim_client.cli import service_metadata
from sim_client.recording import Infraction, Recorder, RouteResult
from sim_client.run import ExpertAgent, Recording, load_suite, make_episode, run_route
from sim_client.scoring import INFRACTIONS, STATUS_AGENT_CRASHED, results
from sim_client.service_agent import ServiceAgent
from sim_client.town import STOP_LINE_SETBACK

SENSORS = ["sensor/camera/left", "sensor/camera/front", "sensor/camera/right", "sensor/lidar", "state"]
TRUTH = ["truth/actors", "truth/ego_pose", "truth/route", "truth/lights", "results/route"]
OUTPUTS = ["plan", "traffic", "attention", "objects", "control"]


def decode_all(path):
    """Every message decoded with its stored schema: protobuf through a message class built
    from the stored FileDescriptorSet, JSON validated against the stored JSON schema."""
    counts = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if schema.encoding == "protobuf":
                fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
                pool = descriptor_pool.DescriptorPool()
                for proto in fds.file:
                    pool.Add(proto)
                cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
                decoded = cls.FromString(message.data)
                assert decoded.ByteSize() == len(message.data), channel.topic
            else:
                assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
                value = json.loads(message.data)
                validate(value, json.loads(schema.data), channel.topic)
                assert value["stamp"] == message.log_time or channel.topic in ("truth/route", "results/route")
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    return counts


def test_expert_drive_round_trips_with_the_stored_schemas(tmp_path):
    path = tmp_path / "expert.mcap"
    record = run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=1.0,
                       recording=Recording(path, jpeg=True, metadata={"suite": "smoke"}))
    counts = decode_all(path)
    steps = counts["m2da/ego/state"]
    assert steps in (20, 21)  # 1 s of driving at 20 Hz
    for topic in SENSORS:
        assert counts[f"m2da/ego/{topic}"] == steps, topic
    for topic in TRUTH:
        assert counts.get(topic), topic
    summary = mcap_tool.info(mcap_tool.Drive(path))
    assert summary["metadata"]["drive"]["suite"] == "smoke" and summary["metadata"]["drive"]["route_id"] == "smoke_0"
    assert summary["result"]["status"] == record["status"] and summary["complete"]
    light = mcap_tool.Drive(path, mcap_tool.INFO_TOPICS)  # the other topics counted, not held
    assert mcap_tool.info(light) == summary and set(light.messages) == set(mcap_tool.INFO_TOPICS)
    assert {topic: t["count"] for topic, t in summary["topics"].items()} == counts
    assert record["recording"]["bytes"] == path.stat().st_size


def test_the_recorder_flushes_at_least_every_interval(tmp_path):
    path = tmp_path / "live.mcap"
    recorder = Recorder(path, flush_every_s=0.2)
    start = time.monotonic()
    i = 0
    while time.monotonic() - start < 0.7:
        recorder.record("m2da/ego/state", State.encoding(), State(i, [0, 0, 0], 1.0, [1, 0]).encode(), i)
        i += 1
        time.sleep(0.01)
    on_disk = [r for r in mcap_tool.scan(path) if type(r).__name__ == "Message"]  # the writer is still open
    assert len(on_disk) >= i * 0.5, f"{len(on_disk)} of {i} messages reached the file"
    recorder.close()


def test_a_drive_killed_mid_route_is_recovered(tmp_path):
    path, fixed = tmp_path / "killed.mcap", tmp_path / "fixed.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "sim_client.cli", "run", "--suite", "smoke", "--only", "0",
                             "--agent", "expert", "--jpeg", "--record", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120  # 12 MB on disk: about 1.8 s of the drive (6.7 MB a second with --jpeg);
        while (not path.exists() or path.stat().st_size < 12_000_000) and time.monotonic() < deadline:
            time.sleep(0.2)  # 3 MB and 1.5 s more left 0.9 s on a slow 2-core EPYC
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    with pytest.raises(mcap_tool.RecordingError, match="recover"):
        mcap_tool.check_indexed(path)  # the seeking reader cannot read it
    result = mcap_tool.recover(path, fixed)
    assert mcap_tool.check_indexed(fixed) == result["messages"] > 0
    drive = mcap_tool.Drive(fixed)
    stamps = drive.stamps()
    assert stamps[-1] >= 1_000_000_000, "less than a second survived"
    per_stamp = {t: {topic for topic, msgs in drive.messages.items() for s, _ in msgs if s == t} for t in stamps}
    for t in stamps[:-1]:  # every step but the one being written when killed is whole
        assert {f"m2da/ego/{s}" for s in SENSORS} | {"truth/actors", "truth/ego_pose"} <= per_stamp[t], t


def test_recovering_garbage_says_so(tmp_path):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"not an mcap file at all")
    with pytest.raises(mcap_tool.RecordingError, match="no channels"):
        mcap_tool.Drive(bad)
    assert mcap_tool.main(["info", str(tmp_path / "missing.mcap")]) == 2


@pytest.fixture(scope="module")
def service_drive(tiny_checkpoint, tmp_path_factory):
    """A short drive through the service, recorded; the service stays up for the replay."""
    port = free_port()
    path = tmp_path_factory.mktemp("rec") / "service.mcap"
    # a deadline far above any load's delay, and a client that does not drop sensor messages: every
    # frame must get its whole answer (on busy 2-core CI runs a frame was once braked without a plan,
    # and once never answered at all)
    with running(["service", "--listen", endpoint(port), "--checkpoint", str(tiny_checkpoint), "--precision", "fp32",
                  "--threads", "1", "--deadline-ms", "10000"]):
        config = zenoh_config(listen=[endpoint(free_port())], connect=[endpoint(port)])
        with M2DAClient("ego", config, block=True) as client:
            assert client.wait_for_service(60)
            run_route(load_suite("smoke")[0], ServiceAgent(client, timeout_s=30), time_limit_s=0.5,
                      recording=Recording(path, metadata=service_metadata(client.info()[0])))
        yield path, port


def test_service_outputs_are_recorded_as_received(service_drive):
    path, _ = service_drive
    counts = decode_all(path)
    steps = counts["m2da/ego/state"]
    assert steps in (10, 11)  # 0.5 s of driving at 20 Hz
    for topic in OUTPUTS:
        assert counts[f"m2da/ego/{topic}"] == steps, topic
    result = mcap_tool.info(mcap_tool.Drive(path))["result"]
    assert result["tracking"]["frames"] == steps  # tracked agents were compared with the truth each frame
    assert result["agent"]["frames"] == steps and result["agent"]["no_answer"] == 0


def test_a_lockstep_drive_with_no_service_fails_its_route_by_name_and_keeps_its_recording(tmp_path):
    path = tmp_path / "lost.mcap"
    with M2DAClient("ego", zenoh_config(listen=[endpoint(free_port())]), block=True) as client:  # nobody serves
        record = run_route(load_suite("smoke")[0], ServiceAgent(client, timeout_s=0.3), recording=Recording(path))
    assert record["status"] == STATUS_AGENT_CRASHED and record["scores"]["score_route"] == 0.0
    assert record["failure"] == "vehicle 'ego': no M2DA service is up at the start of the route (waited 0.3 s)"
    with open(path, "rb") as f:  # finished: the seeking reader reads it
        assert make_reader(f).get_summary() is not None
        topics = {channel.topic for _, channel, _ in make_reader(f).iter_messages()}
    assert {"truth/route", "results/route"} <= topics


def test_replay_through_the_service_matches(service_drive, capsys):
    path, port = service_drive
    code = mcap_tool.main(["replay", str(path), "--connect", endpoint(port), "--listen", endpoint(free_port()),
                           "--tolerance", "0"])
    out = capsys.readouterr()
    assert code == 0, out.out + out.err
    stats = json.loads(out.out[:out.out.rindex("}") + 1])
    assert stats["compared"] == stats["frames"] >= 10 and stats["max_waypoint_diff_m"] == 0.0


def test_replaying_an_expert_drive_says_it_has_nothing_to_compare(tmp_path):
    expert = tmp_path / "expert.mcap"
    run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=0.3, recording=Recording(expert))
    stream = mcap_tool.DriveStream(expert, mcap_tool.Drive(expert, mcap_tool.INFO_TOPICS))
    with pytest.raises(mcap_tool.RecordingError, match="no service answers to compare with"):
        mcap_tool.replay(stream, None, 1.0)


def test_the_controller_stepped_again_on_a_drive_does_as_recorded(service_drive, capsys):
    path, _ = service_drive
    assert mcap_tool.main(["controller", str(path), "--every", "0.1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    steps = mcap_tool.Drive(path).counts["m2da/ego/control"]
    assert lines[0] == mcap_controller.HEADER and len(lines) - 2 in (5, 6)  # a line every 0.1 s of 0.5 s
    assert lines[-1] == f"{steps} frames stepped: every control as recorded"
    for line in lines[1:-1]:
        recorded, replayed = line.split()[2:6], line.split()[6:10]
        assert recorded == replayed and not line.endswith("*")


def test_a_changed_controller_stepped_on_a_drive_says_where_it_first_does_otherwise(service_drive, capsys):
    path, _ = service_drive
    red = [json.loads(m)["red_light"] for _, m in mcap_tool.Drive(path, ["/traffic"]).messages["m2da/ego/traffic"]]
    # a threshold under every reading stops the car for a red light from the first frame; one over
    # all of them never does, where the drive stopped for one (untrained weights read anything)
    threshold = 1.0 if max(red) >= 0.5 else 0.01
    assert mcap_tool.main(["controller", str(path), "--set", f"controller.red_light_threshold={threshold}"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "differ; the first at" in out[-1] and "after it the replay is open loop" in out[-1]
    assert any(line.endswith("*") and "red_light" in line for line in out[1:-1])
    assert mcap_tool.main(["controller", str(path), "--set", "controller.no_such_field=1"]) == 2
    assert "--set: setting 'controller.no_such_field=1'" in capsys.readouterr().err


def test_the_controller_replay_reads_the_config_of_the_checkpoint_that_drove(tiny_checkpoint, tmp_path):
    digest = hashlib.sha256(tiny_checkpoint.read_bytes()).hexdigest()
    cfg = mcap_controller.drive_config({"drive": {"checkpoint_digest": digest}}, tiny_checkpoint,
                                       ["controller.nudge_after=10"])
    assert cfg.controller.nudge_after == 10 and cfg.fusion == preset("tiny").fusion
    with pytest.raises(mcap_tool.RecordingError, match="keeps no model config .* --checkpoint ckpt.safetensors"):
        mcap_controller.drive_config({"drive": {"checkpoint": "ckpt.safetensors"}}, None, [])
    with pytest.raises(mcap_tool.RecordingError, match=f"has digest {digest[:12]}, the drive ran 000000000000"):
        mcap_controller.drive_config({"drive": {"checkpoint_digest": "0" * 64}}, tiny_checkpoint, [])
    # a value the drive ran that this code would not for the checkpoint (as commit_after, 2 m in session 25) is named
    drove = mcap_controller.checkpoint_config(tiny_checkpoint, None).replace(controller={"commit_after": 2.0})
    metadata = {"drive": {"checkpoint": str(tiny_checkpoint), "checkpoint_digest": digest,
                          "model_config": json.dumps(drove.to_dict())}}
    note = mcap_controller.config_note(metadata, None)
    assert "controller.commit_after: recorded 2.0 != now 1.0" in note and f"--checkpoint {tiny_checkpoint}" in note
    assert "this code's is replayed" in mcap_controller.config_note(metadata, tiny_checkpoint)
    assert mcap_controller.drive_config(metadata, None, []).controller.commit_after == 2.0
    assert mcap_controller.drive_config(metadata, tiny_checkpoint, []).controller.commit_after == 1.0
    metadata["drive"]["model_config"] = json.dumps(mcap_controller.checkpoint_config(tiny_checkpoint, None).to_dict())
    assert mcap_controller.config_note(metadata, None) is None  # as it drove
    garbage = tmp_path / "garbage.safetensors"
    garbage.write_bytes(b"\x05" * 64)
    assert mcap_controller.config_note({"drive": {**metadata["drive"], "checkpoint": str(garbage)}}, None) is None
    with pytest.raises(mcap_tool.RecordingError, match="no model config in a safetensors header"):
        mcap_controller.drive_config({"drive": {}}, garbage, [])
    expert = tmp_path / "expert.mcap"
    run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=0.3, recording=Recording(expert))
    stream = mcap_tool.DriveStream(expert, mcap_tool.Drive(expert, mcap_controller.CONTROLLER_TOPICS))
    with pytest.raises(mcap_tool.RecordingError, match="no service answers to step the controller on"):
        list(mcap_controller.replay_controller(stream, cfg))
    # run as `python -m`, the helpers' errors are still said in a line, not a traceback
    run = subprocess.run([sys.executable, "-m", "sim_client.mcap_tool", "controller", str(expert)],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.startswith("m2da-mcap: ") and "Traceback" not in run.stderr


def test_render_draws_every_panel(service_drive, tmp_path):
    path, _ = service_drive
    png = tmp_path / "frame.png"
    assert mcap_tool.main(["render", str(path), "--at", "0.3", "--out", str(png)]) == 0
    image = cv2.imread(str(png))
    assert image.shape == (700, 1200, 3)
    panels = {"left": image[:300, :400], "front": image[:300, 400:800], "right": image[:300, 800:],
              "attention": image[300:600, :400], "bev": image[300:, 400:800], "text": image[300:, 800:]}
    for name, panel in panels.items():
        assert panel.std() > 5, f"panel {name} is empty"
    # the LiDAR's obstacle cells the controller swept its plan against, from the recorded model config
    drive = mcap_tool.Drive(path, until=int(0.3e9))
    cfg = mcap_controller.recorded_config(drive.metadata)
    cells = mcap_controller.obstacle_cells(drive.at("sensor/lidar", max(drive.stamps())), cfg)
    in_view = cells[(np.abs(cells[:, 1]) < 19) & (cells[:, 0] > -7) & (cells[:, 0] < 30)]
    red = np.all(panels["bev"][90:] == (60, 60, 220), axis=2)  # BGR, below the legend
    assert len(in_view) > 0 and red.sum() >= 4


def test_paths_draws_the_drives_of_one_route_and_refuses_two_routes(tmp_path):
    first, second, other = tmp_path / "a.mcap", tmp_path / "b.mcap", tmp_path / "c.mcap"
    for path, spec, seconds in ((first, load_suite("smoke")[0], 2.0), (second, load_suite("smoke")[0], 1.0),
                                (other, load_suite("smoke")[1], 1.0)):
        run_route(spec, ExpertAgent(), time_limit_s=seconds, recording=Recording(path))
    stamps, path = mcap_paths.driven_path(mcap_tool.Drive(first))
    route_id, route = mcap_paths.route_of(mcap_tool.Drive(first))
    assert route_id == "smoke_0" and len(stamps) == len(path) >= 40 and np.all(np.diff(stamps) > 0)
    assert np.linalg.norm(path[0] - route[0]) < 1.0 and np.linalg.norm(path[-1] - path[0]) > 3.0  # it drove
    png = tmp_path / "paths.png"
    labels = ["--label", "2 s", "--label", "1 s"]
    assert mcap_tool.main(["paths", str(first), str(second), *labels, "--out", str(png)]) == 0
    image = cv2.imread(str(png))
    red = (image[..., 2] > 150) & (image[..., 1] < 90) & (image[..., 0] < 90)  # the first drive, tab:red
    assert image.shape[0] > 500 and red.sum() > 50
    assert mcap_tool.main(["paths", str(first), str(other), "--out", str(png)]) == 2  # smoke_0 and smoke_1
    with pytest.raises(SystemExit):
        mcap_tool.main(["paths", str(first), str(second), "--label", "one", "--out", str(png)])


def test_lights_sets_the_red_light_output_beside_the_light_ahead(service_drive, tmp_path, capsys):
    path, _ = service_drive
    frames = mcap_lights.light_frames(mcap_tool.Drive(path, mcap_lights.LIGHT_TOPICS))
    distance, state, prob, speed = frames.T
    assert len(frames) >= 10 and np.all((prob >= 0) & (prob <= 1)) and set(state) <= {0, 1, 2}
    assert np.all(speed >= 0) and speed.max() > 1.0  # the car's own speed, frame by frame
    assert 100 < distance.min() and distance.max() < 117  # smoke_0's first light (a stop sign comes first)
    assert np.all(np.diff(distance) <= 1e-9)  # frames in time order, the car nearing it
    png = tmp_path / "lights.png"
    assert mcap_tool.main(["lights", str(path), "--threshold", "0.4", "--out", str(png)]) == 0
    out = capsys.readouterr().out
    assert "| light | bumper to line (m) | frames | p10 | median | p90 | >= 0.4 |" in out and "50 to inf" in out
    assert mcap_tool.main(["lights", str(path), "--standing"]) == 0
    rows = [line.split("|") for line in capsys.readouterr().out.splitlines() if " to " in line and "frames" not in line]
    assert sum(int(row[3]) for row in rows) == int(np.sum(speed < STANDING))  # the frames it stood
    assert cv2.imread(str(png)).shape[0] > 300
    expert = tmp_path / "expert.mcap"
    run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=0.5, recording=Recording(expert))
    assert mcap_tool.main(["lights", str(expert)]) == 2
    assert "no model answered" in capsys.readouterr().err


def test_the_bumper_to_line_distance_is_measured_along_the_arriving_lane():
    """Where the front bumper is, to the stop line of the lane arriving at the route's first
    junction, to the centimetre, not to the route's 1 m points; past the line, negative."""
    spec = load_suite("smoke")[0]
    episode = make_episode({**spec, "scenarios": [], "density": "empty"})
    route, half = episode.route, episode.world.ego_params.length / 2
    entry = int(route.junction_entries[0])
    lane, _ = mcap_lights.junction_at(episode.town, route, entry)
    line_at = lane.length - STOP_LINE_SETBACK
    for to_go in (7.3, 0.4, -2.65):
        at = line_at - to_go - half  # the centre on the lane, the front `to_go` m before the line
        j = int(np.searchsorted(lane.s, at))
        centre = np.array([np.interp(at, lane.s, lane.points[:, c]) for c in (0, 1)])
        k = int(np.argmin(np.linalg.norm(route.points - centre, axis=1)))
        pose = (*centre, float(lane.heading[min(j, len(lane.s) - 1)]))
        assert mcap_lights.bumper_to_line(route, k, entry, lane, pose, half) == pytest.approx(to_go, abs=0.02)


def test_the_timeline_says_where_the_car_was_and_what_it_did(service_drive, tmp_path, capsys):
    path, _ = service_drive
    assert mcap_tool.main(["timeline", str(path), "--every", "0.1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == mcap_timeline.HEADER and len(lines) - 1 in (5, 6)  # 0.5 s of driving, a line every 0.1 s
    for line in lines[1:]:
        t, route_m, offset, heading, speed, reason, target, red, stop, junction, line_m, there = line.split()[:12]
        assert 0 <= float(t) <= 0.5 and 0 <= float(route_m) < 5 and abs(float(offset)) < 1 and abs(float(heading)) < 10
        assert reason in ("cruise", "obstacle", "plan_stop", "emergency")
        assert all(0 <= float(p) <= 1 for p in (red, stop, junction))
        assert there == "stop" and 0 < float(line_m) < 117  # smoke_0 meets a stop sign first
    lines = list(mcap_timeline.timeline(mcap_tool.Drive(path, mcap_timeline.TIMELINE_TOPICS), 0.2, 0.3, 0.1))
    assert [float(line.split()[0]) for line in lines[1:]] == [0.2, 0.3]
    expert = tmp_path / "expert.mcap"
    run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=0.3, recording=Recording(expert))
    rows = list(mcap_timeline.timeline(mcap_tool.Drive(expert, mcap_timeline.TIMELINE_TOPICS), every=0.1))
    assert len(rows) == 4 and rows[1].split()[5:10] == ["-", "nan", "-", "-", "-"]  # no model answered
    assert mcap_tool.main(["timeline", str(path), "--every", "0"]) == 2
    assert "--every 0.0: expected a positive number of seconds" in capsys.readouterr().err


def test_the_lights_table_bins_by_state_and_distance():
    frames = np.array([[3.0, 0, 0.9], [3.5, 0, 0.1], [12.0, 2, 0.0]])
    rows = mcap_lights.light_table(frames, 0.5)
    assert "| red | 2 to 5 | 2 | 0.18 | 0.50 | 0.82 | 50% |" in rows
    assert "| green | 10 to 15 | 1 | 0.00 | 0.00 | 0.00 | 0% |" in rows
    assert len(rows) == 4


def test_a_video_streams_every_frame_as_the_whole_drive_draws_it(service_drive, tmp_path):
    from sim_client.mcap_render import frame_image

    path, _ = service_drive
    whole = mcap_tool.Drive(path)
    stream = mcap_tool.DriveStream(path, mcap_tool.Drive(path, mcap_tool.INFO_TOPICS), lag=100_000_000)
    held, stamps = [], []
    for stamp in stream.frames():
        stamps.append(stamp)
        held.append(max(len(t) for t in stream.times.values()))
        assert np.array_equal(frame_image(stream, stamp), frame_image(whole, stamp)), stamp
    assert stamps == whole.stamps() and max(held) <= 4  # a frame's messages and the next two's, not the drive
    video = tmp_path / "drive.mp4"
    assert mcap_tool.main(["render", str(path), "--at", "0.3", "--out", str(tmp_path / "f.png"),
                           "--video", str(video)]) == 0
    capture = cv2.VideoCapture(str(video))
    assert int(capture.get(cv2.CAP_PROP_FRAME_COUNT)) == len(stamps)


def test_drive_until_keeps_one_message_per_topic_nearest_the_time(service_drive):
    path, _ = service_drive
    whole = mcap_tool.Drive(path)
    stamps = whole.stamps()
    middle = stamps[len(stamps) // 2]
    one = mcap_tool.Drive(path, until=middle)
    assert all(len(m) == 1 for m in one.messages.values()) and set(one.messages) == set(whole.messages)
    assert one.stamps() == [middle] and one.at("state", middle) == whole.at("state", middle)
    assert mcap_tool.Drive(path, until=-1).stamps() == [stamps[0]]  # before the first frame: the first


def test_redlights_counts_the_recorded_poses_again_under_the_scorers_rule(tmp_path, capsys):
    # a recording whose scorer counted two red lights (the old rule) and a collision, and whose
    # poses cross the first light's stop line on red once, tail first: one under the rule now
    spec = load_suite("smoke")[0]
    episode = make_episode(spec)
    town, route, world = episode.town, episode.route, episode.world
    lane, junction = next((lane, j) for lane, j in (mcap_lights.junction_at(town, route, int(e))
                                                     for e in route.junction_entries) if j and j.control == "lights")
    red = next(t for t in np.arange(0.0, 200.0, 0.5)
               if all(junction.light_state(lane.road, t + dt) == "red" for dt in np.arange(0.0, 4.0, 0.05)))
    line = lane.length - STOP_LINE_SETBACK
    path = tmp_path / "red.mcap"
    with Recorder(path) as recorder:
        recorder.add_metadata("route_spec", {"json": json.dumps(spec)})
        for k, s in enumerate(np.arange(line - 6, line + 6, 0.25)):
            h = float(np.interp(s, lane.s, np.unwrap(lane.heading)))
            xy = [np.interp(s, lane.s, lane.points[:, i]) for i in (0, 1)]
            world.ego = vehicle.VehicleState(*xy, h)
            recorder.record_truth(world, int(round((red + 0.05 * k) * 1e9)))
        for text in ("Agent ran a red light 1 at ...", "Agent ran a red light 2 at ..."):
            recorder.record_json("events/infraction", Infraction(int(red * 1e9), "red_light", text))
        recorder.record_json("events/infraction", Infraction(int(red * 1e9), "collisions_vehicle", "a car"))
        scores = {"score_composed": 80 * 0.7 ** 2 * 0.6, "score_route": 80.0, "score_penalty": 0.7 ** 2 * 0.6}
        recorder.record_json("results/route", RouteResult(int((red + 4) * 1e9), {"scores": scores}))
    result = mcap_redlights.red_lights(mcap_tool.Drive(path, mcap_redlights.REDLIGHT_TOPICS))
    assert [light for _, light, _, _ in result.now] == [junction.id * 100 + lane.road] and len(result.recorded) == 2
    assert result.rescored == pytest.approx(80 * 0.7 * 0.6) and result.scores == pytest.approx((23.52, 80.0))
    assert mcap_tool.main(["redlights", str(path)]) == 0
    assert "DS 23.5 recorded (RC 80.0), 33.6 with the rule now" in capsys.readouterr().out
    # its record in a results file rewritten so, beside another route's left as it was
    infractions = {k: [] for k in INFRACTIONS}
    record = {"route_id": spec["route_id"], "status": "Completed", "scores": scores, "meta": {
        "route_length": 500.0, "duration_game": 100.0, "duration_system": 50.0},
        "infractions": {**infractions, "red_light": ["a", "b"], "collisions_vehicle": ["c"]}}
    other = {**record, "route_id": "other", "infractions": infractions,
             "scores": {"score_composed": 100.0, "score_route": 100.0, "score_penalty": 1.0}}
    (tmp_path / "results.json").write_text(json.dumps({**results([[record, other]]), "service": [{"x": 1}]}))
    out = tmp_path / "rescored.json"
    assert mcap_tool.main(["redlights", str(path), "--results", str(tmp_path / "results.json"), "--out", str(out)]) == 0
    rescored = json.loads(out.read_text())
    mine, theirs = rescored["_checkpoint"]["records"]
    assert mine["scores"]["score_composed"] == pytest.approx(33.6) and len(mine["infractions"]["red_light"]) == 1
    assert theirs == other and rescored["service"] == [{"x": 1}]
    assert rescored["_checkpoint"]["global_record"]["scores"]["score_composed"] == pytest.approx((33.6 + 100) / 2)
    assert mcap_tool.main(["redlights", str(path), "--out", str(out)]) == 2  # --out without --results


def test_the_distance_between_two_boxes_is_from_a_corner_of_one_and_zero_where_they_touch():
    car = np.array([0.0, 0.0, 0.0, 4.0, 2.0])
    others = np.array([[5.0, 0.0, 0.0, 4.0, 2.0],  # 1 m ahead, square on
                       [5.0, 4.0, 0.0, 4.0, 2.0],  # off its front left corner by (1, 2)
                       [3.0, 0.5, 0.3, 4.0, 2.0],  # over its front
                       [0.0, 2.0 + math.sqrt(2), math.pi / 4, 2.0, 2.0]])  # a diamond's corner 1 m off its side
    assert mcap_clearance.box_distance(car, others) == pytest.approx([1.0, math.sqrt(5), 0.0, 1.0])


def test_close_passes_are_stretches_under_the_threshold_per_actor():
    frames = [(0.0, "7", "vehicle", 2.0), (0.0, "9", "static", 0.4), (0.1, "7", "vehicle", 0.3),
              (0.1, "9", "static", 0.2), (0.2, "7", "vehicle", 0.8), (0.2, "9", "static", 0.0),
              (0.3, "7", "vehicle", 0.45), (0.3, "9", "static", 0.6)]
    passes, least = mcap_clearance.close_passes(iter(frames), 0.5)
    got = [(p.actor, p.start, p.end, p.least, p.at) for p in passes]
    assert got == [("9", 0.0, 0.2, 0.0, 0.2), ("7", 0.1, 0.1, 0.3, 0.1), ("7", 0.3, 0.3, 0.45, 0.3)]
    assert least == (0.0, 0.2, "9", "static")
    with pytest.raises(mcap_tool.RecordingError, match="--below 0"):
        mcap_clearance.close_passes(iter(frames), 0)


def test_clearance_lists_each_actor_near_a_recorded_drive(tmp_path, capsys):
    path = tmp_path / "expert.mcap"
    run_route(load_suite("smoke")[0], ExpertAgent(), time_limit_s=0.3, recording=Recording(path))
    drive = mcap_tool.Drive(path, mcap_clearance.CLEARANCE_TOPICS)
    first = min(drive.messages["truth/actors"])[1]
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

    ids = {e.id.removeprefix("actor/") for e in SceneUpdate.FromString(first).entities}
    assert ids, "smoke_0 has actors near its start"
    assert mcap_tool.main(["clearance", str(path), "--below", "1000"]) == 0
    lines = capsys.readouterr().out.splitlines()
    listed = {line.split()[0] for line in lines[1:-1]}
    assert ids <= listed and all(float(line.split()[2]) == 0.0 for line in lines[1:-1] if line.split()[0] in ids)
    assert lines[-1].startswith(f"{len(lines) - 2} pass(es) under 1000 m; the least distance ")
    far = float(lines[-1].split("least distance ")[1].split()[0])
    assert far > 1.0  # nothing near the expert's car in its first 0.3 s
    assert mcap_tool.main(["clearance", str(path), "--below", "-1"]) == 2
    assert "--below -1.0: expected a positive distance in m" in capsys.readouterr().err
