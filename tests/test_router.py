"""A deployment in miniature: m2da-router, one m2da-service and two simulated vehicles, all
Zenoh clients of the router on loopback; both vehicles are served in the same run."""

import threading

from zenoh_helpers import endpoint, free_port, running, wait_for_port

from client.client import M2DAClient
from client.session import zenoh_config
from sim_client.run import load_suite, make_episode
from sim_client.sensors import Sensors
from sim_client.service_agent import ServiceAgent

STEPS = 6


def drive(vehicle: str, spec: dict, router: int, out: dict) -> None:
    # lockstep, so its sensor messages block on a full queue as `m2da-sim --agent service` does:
    # dropped, all five parts of a frame were lost beside the other vehicle's (once in CI, and
    # in 1 of 160 frames of two vehicles sent through a router to a slow subscriber), and such a
    # frame is never answered
    with M2DAClient(vehicle, zenoh_config("client", connect=[endpoint(router)]), block=True) as client:
        if not client.wait_for_service(60):
            out[vehicle] = "no service"
            return
        world = make_episode(spec).world
        sensors = Sensors(world)
        agent = ServiceAgent(client, timeout_s=30.0)
        agent.reset(world)
        for _ in range(STEPS):
            world.step(*agent.act(world, sensors.read()))
        out[vehicle] = agent.report()


def test_router_joins_two_vehicles_and_one_service(tiny_checkpoint):
    router = free_port()
    with running(["service.router", "--listen", endpoint(router)]):
        wait_for_port(router)
        with running(["service", "--mode", "client", "--connect", endpoint(router), "--checkpoint",
                      str(tiny_checkpoint), "--precision", "fp32", "--threads", "1", "--service-id", "svc",
                      "--deadline-ms", "10000"]):  # 3 s: one vehicle got only stale_input brakes beside a drive
            serve_two(router)


def serve_two(router: int) -> None:
    """Drive two vehicles at once through the router; check both were served."""
    routes = load_suite("smoke")
    out: dict = {}
    threads = [threading.Thread(target=drive, args=(f"car-{i}", routes[i], router, out)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(180)
    for vehicle in ("car-0", "car-1"):
        report = out.get(vehicle)
        assert isinstance(report, dict), f"{vehicle}: {report}"
        assert report["frames"] == STEPS and report["no_answer"] == 0, report
        assert sum(report["reasons"].values()) == STEPS
        assert set(report["reasons"]) - {"stale_input", "bad_input"}, f"{vehicle} only got brakes: {report}"
    with M2DAClient("observer", zenoh_config("client", connect=[endpoint(router)])) as client:
        assert client.wait_for_service(10)
        [info] = client.info()
    assert info["vehicles"] == ["car-0", "car-1"]
    counters = info["counters"]
    # on a loaded machine a frame's parts can miss the deadline: it is answered with a brake
    assert counters["frames"] + counters["stale_input"] == 2 * STEPS and counters["bad_input"] == 0, counters
