"""End to end on loopback: m2da-service in a subprocess with a tiny checkpoint, a client
sending frames, good and bad."""

import time

import numpy as np
import pytest
import zenoh
from zenoh_helpers import endpoint, free_port, running, sensor_frame

from client import foxglove
from client.client import M2DAClient
from client.messages import Plan
from client.session import zenoh_config

MS = 1_000_000


@pytest.fixture(scope="module")
def service(tiny_checkpoint):
    # the deadline is far above a loaded machine's delay between one frame's parts (150 ms was
    # missed once in CI on the first frame, 2 s once on a 2-core AMD EPYC in session 30), yet
    # short enough for the missing-LiDAR test to wait out
    port = free_port()
    with running(["service", "--listen", endpoint(port), "--checkpoint", str(tiny_checkpoint), "--precision", "fp32",
                  "--threads", "1", "--deadline-ms", "5000", "--service-id", "test-svc"]) as proc:
        yield port, proc


def connected(service, vehicle: str, block: bool) -> M2DAClient:
    port, _ = service
    c = M2DAClient(vehicle, zenoh_config(listen=[endpoint(free_port())], connect=[endpoint(port)]), block=block)
    if not c.wait_for_service(60):
        c.close()
        raise AssertionError("the service did not come up")
    return c


@pytest.fixture
def client(service):
    """A vehicle that waits for each answer, so its sensor messages block on a full queue as
    a lockstep `m2da-sim --agent service` does rather than drop (a frame dropped whole is
    never answered)."""
    with connected(service, "car-1", block=True) as c:
        yield c


def test_every_frame_gets_a_plan_and_control_and_bad_input_does_not_stop_the_service(client):
    rng = np.random.default_rng(0)
    session, base = client.session, 10_000 * MS
    bad = [  # (key, payload, encoding)
        ("m2da/car-1/sensor/camera/front", b"\x0a\xff\xff\xff\x0f", foxglove.RAW_IMAGE),
        ("m2da/car-1/sensor/lidar", foxglove.encode_pointcloud(1, np.ones((50, 4), np.float32))[:-7],
         foxglove.POINT_CLOUD),
        ("m2da/car-1/state", b'{"stamp": 1, "pose": [0, 0]}', "application/json;m2da.State"),
        ("m2da/car-1/state", b"{" + b" " * 70_000 + b"}", "application/json;m2da.State"),
        ("m2da/car-1/sensor/camera/left", b"{}", "application/json;m2da.State"),
        ("m2da/car-1/sensor/radar", b"x", "text/plain"),
    ]
    for i in range(5):
        stamp = base + i * 50 * MS
        key, payload, encoding = bad[i]
        session.put(key, payload, encoding=encoding)
        frame = sensor_frame(stamp, rng)
        client.send(frame)
        response = client.wait(stamp, 30)
        assert response is not None, f"no answer for frame {i}"
        assert response.stamp == stamp and response.control.stamp == stamp
        assert response.control.reason not in ("stale_input", "bad_input")
        assert isinstance(response.plan, Plan) and len(response.plan.waypoints) == 10
        assert response.traffic is not None and response.objects is not None and response.objects.stamp == stamp
        assert response.attention is not None and response.attention.ndim == 2
        assert set(response.control.parts) == {"plan", "traffic", "attention", "objects"}
        assert {"forward_ms", "preprocess_ms", "decode_ms"} <= set(response.control.timings_ms)
    session.put(*bad[5][:2], encoding=bad[5][2])
    time.sleep(0.2)
    [info] = client.info()
    assert info["service_id"] == "test-svc" and info["checkpoint"]["trained"] is False
    assert len(info["checkpoint"]["digest"]) == 64
    assert info["counters"]["frames"] >= 5 and info["counters"]["rejected"] >= 6
    assert "DecodeError" in info["rejected_by"] and "KeyExprError" in info["rejected_by"]
    assert info["latency_ms"]["forward_ms"]["n"] >= 5
    assert client.errors.count == 0


def test_a_frame_missing_its_lidar_is_answered_with_a_stale_input_brake(client):
    rng = np.random.default_rng(1)
    stamp = 500_000 * MS
    payloads = client.encode(sensor_frame(stamp, rng))
    del payloads["sensor/lidar"]
    client.publish(payloads)
    response = client.wait(stamp, 15)
    assert response is not None and response.control.reason == "stale_input"
    assert response.control.brake == 1.0 and response.control.throttle == 0.0
    assert response.plan is None
    [info] = client.info()
    assert info["counters"]["stale_input"] >= 1 and info["assembly"]["stale"] >= 1


def test_a_frame_with_unusable_values_gets_a_bad_input_brake_and_the_next_is_served(client):
    rng = np.random.default_rng(2)
    stamp = 900_000 * MS
    client.send(sensor_frame(stamp, rng, size=(1, 1)))  # decodes fine, too small to crop
    response = client.wait(stamp, 10)
    assert response is not None and response.control.reason == "bad_input"
    client.send(sensor_frame(stamp + 50 * MS, rng))
    response = client.wait(stamp + 50 * MS, 30)
    assert response is not None and response.control.reason not in ("stale_input", "bad_input")


def test_callbacks_see_every_answer(client):
    rng = np.random.default_rng(3)
    seen = []
    client.on_response(lambda r: seen.append(r.stamp))
    stamps = [2_000_000 * MS + i * 50 * MS for i in range(3)]
    for stamp in stamps:
        client.send(sensor_frame(stamp, rng))
        assert client.wait(stamp, 30) is not None
    assert seen == stamps
    assert client.latest().stamp == stamps[-1]


def test_liveliness_ends_when_the_service_stops(tiny_checkpoint):
    port = free_port()
    config = zenoh_config(listen=[endpoint(free_port())], connect=[endpoint(port)])
    with running(["service", "--listen", endpoint(port), "--checkpoint", str(tiny_checkpoint), "--service-id",
                  "short-lived"]) as proc:
        with M2DAClient("car-9", config) as c:
            assert c.wait_for_service(60)
            assert c.services == {"m2da/@service/short-lived"}
            proc.terminate()  # SIGTERM: the service undeclares its token and closes its session
            deadline = time.monotonic() + 20
            while c.services and time.monotonic() < deadline:
                time.sleep(0.1)
            assert c.services == set()
            assert proc.wait(60) == 0  # a clean exit, not a second signal from the fixture


def test_a_realtime_drive_keeps_wall_clock_pace_and_brakes_on_stale_controls(service):
    from sim_client.run import load_suite, run_route
    from sim_client.service_agent import ServiceAgent
    from sim_client.vehicle import DT

    with connected(service, "car-1", block=False) as client:  # real time drops a late frame, as m2da-sim does
        route = load_suite("smoke")[0]
        agent = ServiceAgent(client, realtime=True)
        t0 = time.monotonic()
        run_route(route, agent, time_limit_s=1.0)
        elapsed, report = time.monotonic() - t0, agent.report()
        assert report["mode"] == "realtime" and report["frames"] in (20, 21)
        assert elapsed >= 0.9 * report["frames"] * DT  # paced by the clock, not by the answers
        applied = sum(report["reasons"].values())
        assert applied >= 1 and applied + report["no_answer"] == report["frames"]
        assert report["latency_ms"]["p50"] > 0

        # no answer can be as fresh as the frame just sent: every step brakes, and is counted
        strict = ServiceAgent(client, realtime=True, max_age_s=1e-9)
        run_route(route, strict, time_limit_s=0.5)
        assert strict.report()["no_answer"] == strict.report()["frames"] and not strict.report()["reasons"]


def test_lockstep_clients_block_on_a_full_queue_instead_of_dropping_sensor_messages():
    for block, wanted in ((False, zenoh.CongestionControl.DROP), (True, zenoh.CongestionControl.BLOCK)):
        with M2DAClient("car-3", zenoh_config(listen=[endpoint(free_port())]), block=block) as c:
            assert all(p.congestion_control == wanted for p in c._pubs.values())


def test_a_client_waits_for_the_services_sensor_subscriptions_not_only_its_token():
    """A service whose token has reached the client but whose subscriptions have not: a frame
    sent then would be lost, so wait_for_service must not return until they have."""
    from client.keys import SENSOR_TOPICS, Keys

    keys, port = Keys(), free_port()
    with zenoh.open(zenoh_config(listen=[endpoint(port)])) as service_side:
        token = service_side.liveliness().declare_token(keys.service("half-up"))
        config = zenoh_config(listen=[endpoint(free_port())], connect=[endpoint(port)])
        with M2DAClient("car-4", config) as c:
            assert not c.wait_for_service(1.0)
            assert c.services == {"m2da/@service/half-up"}
            subs = [service_side.declare_subscriber(keys.all_vehicles(t), lambda s: None) for t in SENSOR_TOPICS[:-1]]
            assert not c.wait_for_service(1.0)  # the state subscription is still missing
            subs.append(service_side.declare_subscriber(keys.all_vehicles(SENSOR_TOPICS[-1]), lambda s: None))
            assert c.wait_for_service(10)
        for sub in subs:
            sub.undeclare()
        token.undeclare()
