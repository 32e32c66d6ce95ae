"""Closed-loop evaluation: the expert and a checkpoint served on loopback drive the same
routes; results files are reused only for the same setup and weights; the table compares them."""

import contextlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from m2da.checkpoint import digest
from sim_client.evaluate import code_version, main


def test_expert_and_checkpoint_drive_the_same_routes_into_one_table(tiny_checkpoint, tmp_path, capsys):
    out_dir, table = tmp_path / "eval", tmp_path / "table.md"
    args = [str(tiny_checkpoint), "--suite", "smoke", "--only", "0", "--repetitions", "1", "--time-limit", "1.5",
            "--answer-timeout", "60", "--out-dir", str(out_dir), "--table", str(table), "--record"]
    assert main(args) == 0
    expert = json.loads((out_dir / "expert_smoke.json").read_text())
    served = json.loads((out_dir / "tiny_smoke.json").read_text())
    assert served["evaluation"] == {**expert["evaluation"], "checkpoint_digest": digest(tiny_checkpoint)}
    assert served["evaluation"]["time_limit_s"] == 1.5
    assert served["service"][0]["checkpoint"]["trained"] is False
    [record] = served["_checkpoint"]["records"]
    assert record["agent"]["frames"] == 30 and record["agent"]["no_answer"] == 0
    assert record["recording"]["path"] == str(out_dir / "tiny_smoke.mcap") and record["recording"]["bytes"] > 0
    lines = table.read_text().splitlines()
    assert lines[2].startswith("| expert |") and lines[3].startswith("| tiny: L+F+R+DA+LiDAR, LVAFusion |")
    assert "cut after 1.5 s of driving" in lines[-1]
    stamp = (out_dir / "tiny_smoke.json").stat().st_mtime_ns
    assert main(args) == 0  # same setup: nothing is driven again
    assert (out_dir / "tiny_smoke.json").stat().st_mtime_ns == stamp
    served["evaluation"]["checkpoint_digest"] = "0" * 64  # as if other weights had been at that path
    (out_dir / "tiny_smoke.json").write_text(json.dumps(served))
    assert main(args) == 0
    assert json.loads((out_dir / "tiny_smoke.json").read_text())["evaluation"]["checkpoint_digest"] == \
        digest(tiny_checkpoint)  # driven again
    expert["evaluation"]["code"] = "an older commit"  # the same weights, other controller or simulator code
    (out_dir / "expert_smoke.json").write_text(json.dumps(expert))
    assert main(args) == 0
    assert json.loads((out_dir / "expert_smoke.json").read_text())["evaluation"]["code"] == code_version()
    assert "UNTRAINED" in capsys.readouterr().out


def test_the_code_version_sees_a_new_source_file():
    from pathlib import Path

    before = code_version()
    if before == "unknown":
        pytest.skip("not a git checkout")
    new = Path(__file__).resolve().parents[1] / "sim_client" / "_code_version_probe.py"
    try:
        new.write_text("SPEED = 1\n")
        first = code_version()
        new.write_text("SPEED = 2\n")
        assert before != first != code_version()
    finally:
        new.unlink()
    assert code_version() == before


def test_a_local_service_ends_with_the_process_that_started_it(tiny_checkpoint, tmp_path):
    """SIGTERM to a process inside `local_service` stops the service too (it outlived a killed evaluation)."""
    script = ("import sys, time\n"
              "from sim_client.local_service import local_service\n"
              "with local_service(sys.argv[1]) as (client, info):\n"
              "    print('service', info['service_id'], flush=True)\n"
              "    time.sleep(120)\n")
    proc = subprocess.Popen([sys.executable, "-c", script, str(tiny_checkpoint)], stdout=subprocess.PIPE, text=True,
                            cwd=Path(__file__).resolve().parents[1])
    service_pid = None
    try:
        line = next(line for line in proc.stdout if line.startswith("service "))
        service_pid = int(line.strip().rsplit("-", 1)[1])
        os.kill(service_pid, 0)  # it runs
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(60) == 128 + signal.SIGTERM
        with pytest.raises(ProcessLookupError):
            for _ in range(100):
                os.kill(service_pid, 0)
                time.sleep(0.1)
    finally:
        proc.kill()
        if service_pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(service_pid, signal.SIGKILL)  # an orphan of a failed run would hold its port


def test_by_route_drives_each_route_as_a_part_and_merges_them(tmp_path):
    from sim_client.evaluate import evaluate
    from sim_client.merge_results import merge
    from sim_client.results_table import ResultsError
    from sim_client.run import load_suite

    ids = [r["route_id"] for r in load_suite("smoke")]
    [expert] = evaluate([], "smoke", 1, tmp_path, 1.0, by_route=True)
    assert expert == tmp_path / "expert_smoke.json"
    merged = json.loads(expert.read_text())
    assert [r["route_id"] for r in merged["_checkpoint"]["records"]] == ids
    assert [p["file"] for p in merged["evaluation"]["parts"]] == [str(tmp_path / i / "expert_smoke.json") for i in ids]
    stamps = {i: (tmp_path / i / "expert_smoke.json").stat().st_mtime_ns for i in ids}
    (tmp_path / ids[1] / "expert_smoke.json").unlink()  # as if stopped in the second route
    evaluate([], "smoke", 1, tmp_path, 1.0, by_route=True)
    assert (tmp_path / ids[0] / "expert_smoke.json").stat().st_mtime_ns == stamps[ids[0]]  # reused
    assert (tmp_path / ids[1] / "expert_smoke.json").is_file()  # driven again
    with pytest.raises(ResultsError, match=r"route indices \[7\] are not in suite smoke"):
        evaluate([], "smoke", 1, tmp_path, 1.0, only=[0, 7], by_route=True)
    [second] = evaluate([], "smoke", 3, tmp_path, 1.0, only=[0], by_route=True, repetition=2)
    assert second == tmp_path / "expert_smoke_r2.json"  # beside repetition 1's merged file, not over it
    part = json.loads((tmp_path / ids[0] / "expert_smoke_r2.json").read_text())
    assert part["evaluation"]["repetitions"] == 1 and part["evaluation"]["repetition"] == 2
    assert [r["repetition"] for r in part["_checkpoint"]["records"]] == [1]
    both = merge([tmp_path / ids[0] / "expert_smoke.json", tmp_path / ids[0] / "expert_smoke_r2.json"])
    assert both["evaluation"]["repetition_numbers"] == [1, 2]
    again = [expert, tmp_path / ids[1] / "expert_smoke.json"]  # smoke_1 driven again after the merge
    with pytest.raises(ResultsError, match=f"route smoke_1 of repetition 1 is in both {expert} and .*--replace"):
        merge(again)
    replaced = merge(again, replace=True)
    assert [r["route_id"] for r in replaced["_checkpoint"]["records"]] == ids
    assert [p["routes"] for p in replaced["evaluation"]["parts"]] == [[ids[0]], [ids[1]]]
    assert (tmp_path / ids[0] / "expert_smoke.json").stat().st_mtime_ns == stamps[ids[0]]  # repetition 1 untouched
    with pytest.raises(ResultsError, match="repetition 0: expected a repetition number >= 1"):
        evaluate([], "smoke", 1, tmp_path, 1.0, only=[0], repetition=0)


def test_a_route_file_is_a_suite_named_by_its_stem(tmp_path):
    from sim_client.evaluate import evaluate
    from sim_client.results_table import ResultsError
    from sim_client.run import load_suite

    smoke = load_suite("smoke")
    routes = tmp_path / "my_junctions.json"
    routes.write_text(json.dumps({"suite": "mine", "routes": [smoke[1], smoke[0]]}))
    [expert] = evaluate([], str(routes), 1, tmp_path / "eval", 1.0, by_route=True)
    assert expert == tmp_path / "eval" / "expert_my_junctions.json"
    merged = json.loads(expert.read_text())
    assert [r["route_id"] for r in merged["_checkpoint"]["records"]] == [smoke[1]["route_id"], smoke[0]["route_id"]]
    with pytest.raises(ResultsError, match=r"suite 'long11': expected one of \['smoke', 'long10', 'longest36'\]"):
        evaluate([], "long11", 1, tmp_path, 1.0)
    routes.write_text(json.dumps({"routes": [{"route_id": "x"}]}))
    with pytest.raises(ResultsError, match=r"my_junctions.json', route 0: missing \['daylight'"):
        evaluate([], str(routes), 1, tmp_path, 1.0)


@pytest.mark.slow
def test_workers_drive_routes_at_once_through_one_service_and_merge(tiny_checkpoint, tmp_path):
    from sim_client.run import load_suite

    ids = [r["route_id"] for r in load_suite("smoke")]
    args = [str(tiny_checkpoint), "--suite", "smoke", "--repetitions", "1", "--time-limit", "1.0",
            "--answer-timeout", "60", "--out-dir", str(tmp_path), "--by-route", "--workers", "2"]
    assert main(args) == 0
    served = [json.loads((tmp_path / i / "tiny_smoke.json").read_text()) for i in ids]
    assert len({s["service"][0]["service_id"] for s in served}) == 1  # one service drove both
    for route_id, part in zip(ids, served):
        [record] = part["_checkpoint"]["records"]
        assert record["route_id"] == route_id and record["agent"]["frames"] == 20
        assert record["agent"]["no_answer"] == 0
        assert route_id in (tmp_path / route_id / "tiny.log").read_text()  # the child's table
    merged = json.loads((tmp_path / "tiny_smoke.json").read_text())
    assert [r["route_id"] for r in merged["_checkpoint"]["records"]] == ids
    stamps = [(tmp_path / i / "tiny_smoke.json").stat().st_mtime_ns for i in ids]
    assert main(args) == 0  # every part done: reused
    assert [(tmp_path / i / "tiny_smoke.json").stat().st_mtime_ns for i in ids] == stamps


def test_a_service_with_other_weights_fails_each_part_by_name(tiny_checkpoint, tmp_path):
    from sim_client.evaluate import PartsFailed, Serving, evaluate
    from sim_client.local_service import free_port, local_service

    other = tmp_path / "other.safetensors"
    other.write_bytes(tiny_checkpoint.read_bytes() + b" ")  # other weights, other digest
    port = free_port()
    with local_service(str(tiny_checkpoint), port=port):
        with pytest.raises(PartsFailed, match=r"2 of 2 parts failed: ") as failed:
            evaluate([str(other)], "smoke", 1, tmp_path, 0.5, by_route=True,
                     serving=Serving(connect=f"tcp/127.0.0.1:{port}", workers=2))
    for route_id in ("smoke_0", "smoke_1"):
        assert f"{route_id} (exit code 1, see {tmp_path / route_id / 'other.log'})" in str(failed.value)
    log = (tmp_path / "smoke_0" / "other.log").read_text()
    assert f"serves weights of digest {digest(tiny_checkpoint)[:12]}, not {other}" in log


def test_a_precision_asked_for_is_served_kept_in_the_setup_and_required_of_a_connected_service(tiny_checkpoint,
                                                                                                 tmp_path):
    from sim_client.local_service import ServiceExited, free_port, local_service, running_service

    args = [str(tiny_checkpoint), "--suite", "smoke", "--only", "0", "--repetitions", "1", "--time-limit", "0.5",
            "--answer-timeout", "60", "--out-dir", str(tmp_path), "--precision", "fp32"]
    assert main(args) == 0
    served = json.loads((tmp_path / "tiny_smoke.json").read_text())
    assert served["evaluation"]["precision"] == "fp32" and served["service"][0]["precision"] == "fp32"
    port = free_port()
    with local_service(str(tiny_checkpoint), extra_args=("--precision", "fp32"), port=port):
        with pytest.raises(ServiceExited, match=r"runs precision 'fp32', not 'bf16'"):
            with running_service(f"tcp/127.0.0.1:{port}", str(tiny_checkpoint), vehicle="car-p", precision="bf16"):
                pass


def test_workers_need_by_route_and_connect_an_endpoint(tiny_checkpoint, capsys):
    with pytest.raises(SystemExit):
        main([str(tiny_checkpoint), "--workers", "2"])
    assert "--workers 2: expected >= 1, and more than 1 only with --by-route" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main([str(tiny_checkpoint), "--connect", "gpu-host:7447"])
    assert "--connect: zenoh endpoint 'gpu-host:7447': expected '<protocol>/<address>'" in capsys.readouterr().err
    for flag in ("--answer-timeout", "--time-limit"):
        with pytest.raises(SystemExit):
            main([str(tiny_checkpoint), flag, "0"])
        assert f"{flag} 0.0: expected > 0 seconds" in capsys.readouterr().err


def test_two_local_services_side_by_side_each_answer_only_their_own_vehicle(tiny_checkpoint):
    """Two evaluations at once on one machine, both as vehicle 'ego' on namespace 'm2da': each
    client finds only the service it started, so neither drives on the other's controls."""
    from sim_client.local_service import local_service

    with local_service(str(tiny_checkpoint)) as (a, a_info), local_service(str(tiny_checkpoint)) as (b, b_info):
        time.sleep(2.0)  # time for any gossip between the two pairs of peers
        assert a_info["service_id"] != b_info["service_id"]
        assert [i["service_id"] for i in a.info()] == [a_info["service_id"]]
        assert [i["service_id"] for i in b.info()] == [b_info["service_id"]]


def drive_killing_the_service_at_frame_5(checkpoint, routes, realtime=False, recording=None):
    """The routes driven through a `local_service` that is SIGKILLed before the 5th frame of
    the first route: (results, wall seconds from the kill to the suite's end)."""
    from sim_client.local_service import local_service
    from sim_client.run import run_suite
    from sim_client.service_agent import ServiceAgent

    with local_service(str(checkpoint)) as (client, info):
        service_pid = int(info["service_id"].rsplit("-", 1)[1])

        killed_at = []  # monotonic s

        class KillsItsServiceAtFrame5(ServiceAgent):
            def act(self, world, frame):
                if self.frames == 5:
                    os.kill(service_pid, signal.SIGKILL)
                    killed_at.append(time.monotonic())
                return super().act(world, frame)

        out = run_suite(routes, lambda: KillsItsServiceAtFrame5(client, realtime=realtime), 1, time_limit_s=2.0,
                        recording=recording, progress=False)
        return out, time.monotonic() - killed_at[0]


def test_a_service_lost_mid_suite_fails_its_routes_by_name_and_keeps_what_was_driven(tiny_checkpoint, tmp_path):
    """As the leaderboard's 'Agent crashed': the route whose service dies ends there, scored on
    what was driven, without waiting out the answer timeout; the next one fails at its start;
    the results say which and why, and an evaluation does not reuse them."""
    from sim_client import mcap_tool
    from sim_client.evaluate import done, write
    from sim_client.run import Recording, load_suite
    from sim_client.scoring import STATUS_AGENT_CRASHED

    out, waited = drive_killing_the_service_at_frame_5(tiny_checkpoint, load_suite("smoke"),
                                                       recording=Recording(tmp_path / "lost.mcap"))
    lost, unserved = out["_checkpoint"]["records"]
    assert lost["status"] == unserved["status"] == STATUS_AGENT_CRASHED
    assert lost["failure"] == ("vehicle 'ego': no control for frame 250000000 (0.25 s into the route) before the "
                               "service left; its log says why")
    assert lost["agent"]["frames"] == 6 and lost["meta"]["duration_game"] == pytest.approx(0.25)
    assert unserved["failure"] == "vehicle 'ego': no M2DA service is up at the start of the route (waited 5 s)"
    assert unserved["agent"]["frames"] == 0 and unserved["scores"]["score_composed"] == 0.0
    assert waited < 30  # s from the kill to the end: not the 60 s answer timeout
    exceptions = out["_checkpoint"]["global_record"]["meta"]["exceptions"]
    assert [e[:2] for e in exceptions] == [("smoke_0", 0), ("smoke_1", 1)]
    recorded = mcap_tool.info(mcap_tool.Drive(Path(lost["recording"]["path"])))["result"]
    assert recorded["status"] == STATUS_AGENT_CRASHED and recorded["failure"] == lost["failure"]
    path, setup = tmp_path / "tiny_smoke.json", {"suite": "smoke"}
    write(path, out, setup)
    assert json.loads(path.read_text())["evaluation"] == setup and not done(path, setup)  # driven again


def test_a_real_time_drive_whose_service_is_gone_ends_its_route_rather_than_brake_on(tiny_checkpoint):
    from sim_client.run import load_suite
    from sim_client.scoring import STATUS_AGENT_CRASHED

    out, _ = drive_killing_the_service_at_frame_5(tiny_checkpoint, load_suite("smoke")[:1], realtime=True)
    [lost] = out["_checkpoint"]["records"]
    assert lost["status"] == STATUS_AGENT_CRASHED and lost["meta"]["duration_game"] < 1.5  # not the 2 s cut
    assert re.fullmatch(r"vehicle 'ego': no control for frame \d+ \(\d\.\d\d s into the route\) in real time: the "
                        r"service left; its log says why", lost["failure"])
