import json
import math

import numpy as np
import pytest

from m2da.geometry import point_box_gap, to_frame, wrap_angle
from sim_client import vehicle
from sim_client.camera import CAMERAS, FAR, NEAR, camera_pose, project, to_camera
from sim_client.collect import LIGHT_LABEL_M, traffic_label
from sim_client.expert import Expert
from sim_client.route import RouteError, build_route, load_routes
from sim_client.run import ExpertAgent, load_suite, make_episode, run_route
from sim_client.scene import LAMP, LAMP_OFF, POLE_CLEARANCE, SIGN_BACK, STOP_RED, VISOR_DEG, Ground, bodies
from sim_client.scoring import RouteScorer
from sim_client.sensors import Sensors, truth
from sim_client.town import LANE_WIDTH, STOP_LINE_SETBACK, Town, TownParams
from sim_client.world import (
    EGO,
    EGO_PATIENCE,
    OBSTACLE_CLEAR,
    WALKER_MARGIN,
    Actor,
    World,
    WorldConfig,
    red_light_crossed,
)

SMALL = TownParams(columns=4, rows=4)


def _straight_lane(town, min_length=45.0):
    for lane in town.lanes:
        if not lane.is_connector and lane.length > min_length and np.ptp(np.unwrap(lane.heading)) < 0.02:
            return lane
    raise AssertionError("no straight lane")


def _bare_world(town, lane_ids, **cfg):
    world = World(town, build_route(town, lane_ids), WorldConfig(density="empty", **cfg))
    world.actors.clear()
    return world


def test_town_is_deterministic_and_connected():
    a, b = Town.generate(7, SMALL), Town.generate(7, SMALL)
    assert len(a.lanes) == len(b.lanes)
    assert all(np.array_equal(x.points, y.points) for x, y in zip(a.lanes, b.lanes))
    assert all(lane.successors for lane in a.lanes)
    controls = {j.control for j in a.junctions}
    assert "lights" in controls or "stop" in controls
    road = [lane.id for lane in a.lanes if not lane.is_connector]
    for start, goal in zip(road[::5], road[3::7]):
        assert a.shortest_path(start, goal)[-1] == goal


def test_poles_stand_clear_of_every_lane():
    """A light's pole once stood in the lane a right turn leaves by, where the road beyond
    the junction is wider than the arriving one; the LiDAR brake stood the car before it."""
    town = Town.generate(901, TownParams(two_lanes=0.5))
    ground = Ground(town)
    a = np.concatenate([lane.points[:-1] for lane in town.lanes])
    b = np.concatenate([lane.points[1:] for lane in town.lanes])
    for pole in ground.lights + ground.signs:
        ab, ap = b - a, pole.position - a
        t = np.clip((ap * ab).sum(1) / (ab * ab).sum(1), 0, 1)
        assert np.linalg.norm(ap - t[:, None] * ab, axis=1).min() >= POLE_CLEARANCE - 1e-9, pole
    assert ground.lights and ground.signs


def test_driving_into_a_pole_is_a_layout_collision():
    town = Town.generate(3, SMALL)
    lane = _straight_lane(town)
    world = _bare_world(town, [lane.id])
    pole = world.ground.signs[0] if world.ground.signs else world.ground.lights[0]
    h = float(lane.heading[0])
    world.ego = vehicle.VehicleState(*(pole.position - 4.0 * np.array([math.cos(h), math.sin(h)])), h, 4.0)
    scorer = RouteScorer(world.route.points, "pole")
    for _ in range(int(2 / vehicle.DT)):
        scorer.step(world.step(0.0, 0.5, 0.0))
    assert len(scorer.infractions["collisions_layout"]) == 1
    assert "type=static and id=-" in scorer.infractions["collisions_layout"][0]


def test_a_lamp_shows_its_colour_only_within_its_hood_s_angle():
    """Without the hood the cross road's red lamps, facing the ego's stop line at 50-60
    degrees, read as the ego's own light."""
    town = Town.generate(3, SMALL)
    world = _bare_world(town, [_straight_lane(town).id])
    light = world.ground.lights[0]
    state = town.junctions[light.junction].light_state(light.road, world.time)

    def lamps_seen_from(degrees: float) -> list:
        yaw = light.facing + math.radians(degrees)
        place = light.position + 20.0 * np.array([math.cos(yaw), math.sin(yaw)])
        world.ego = vehicle.VehicleState(*place, yaw + math.pi, 0.0)
        near = [p for p in bodies(world)[1] if np.hypot(*(p.points[:, :2].mean(0) - light.position)) < 0.5]
        return [p.color for p in near]

    assert sorted(lamps_seen_from(VISOR_DEG - 5)) == sorted([LAMP[state], LAMP_OFF, LAMP_OFF])
    assert lamps_seen_from(-(VISOR_DEG - 5)).count(LAMP[state]) == 1
    assert lamps_seen_from(VISOR_DEG + 5) == [LAMP_OFF] * 3 == lamps_seen_from(-(VISOR_DEG + 5))


def test_a_stop_sign_is_red_on_its_face_only():
    town = Town.generate(3, SMALL)
    world = _bare_world(town, [_straight_lane(town).id])
    sign = world.ground.signs[0]

    def seen_from(degrees: float) -> tuple:
        yaw = sign.facing + math.radians(degrees)
        world.ego = vehicle.VehicleState(*(sign.position + 15.0 * np.array([math.cos(yaw), math.sin(yaw)])), 0.0, 0.0)
        near = [p for p in bodies(world)[1] if np.hypot(*(p.points[:, :2].mean(0) - sign.position)) < 0.5]
        return tuple(p.color for p in near)

    assert seen_from(0) == seen_from(60) == (STOP_RED,)
    assert seen_from(180) == seen_from(120) == (SIGN_BACK,)


def test_same_seed_same_drive():
    spec = load_suite("smoke")[0]
    first, second = run_route(spec, ExpertAgent()), run_route(spec, ExpertAgent())
    for rec in (first, second):
        rec["meta"].pop("duration_system")
    assert first == second
    assert first["status"] == "Completed" and first["scores"]["score_composed"] == 100.0


def test_a_car_10_m_ahead_is_seen_where_projection_says():
    town = Town.generate(3, SMALL)
    lane = _straight_lane(town)
    world = _bare_world(town, [lane.id])
    h = float(lane.heading[0])
    fwd = np.array([math.cos(h), math.sin(h)])
    centre = world.ego.position + fwd * (10.0 + 4.5 / 2)  # rear bumper 10 m ahead of the ego centre
    car = Actor(1, "static", 4.5, 1.9, 1.5, vehicle.VehicleState(*centre, h), (200, 30, 30), "parked")
    world.actors.append(car)
    sensors = Sensors(world)
    frame = sensors.read()
    pts = frame.lidar
    on_car = pts[(np.abs(pts[:, 1]) < 0.7) & (pts[:, 2] > 0.5) & (pts[:, 2] < 1.2) & (pts[:, 0] > 0)]
    assert len(on_car) > 5
    assert on_car[:, 0].min() == pytest.approx(10.0, abs=0.1)
    spec = CAMERAS[1]
    pos, yaw = camera_pose(spec, (world.ego.x, world.ego.y, world.ego.yaw))
    rear = np.array([[*(world.ego.position + fwd * 10.0), 0.6]])
    u, v = project(spec, to_camera(rear, pos, yaw))[0]
    assert abs(u - 400) < 2  # straight ahead
    pixel = frame.images["front"][int(round(v)), int(round(u))]
    assert pixel[0] > 2 * pixel[1] and pixel[0] > 80, pixel  # the car's red, shaded
    assert np.all(frame.images["front"][int(round(v)), 20] != pixel)


def test_the_ground_a_camera_skips_lies_wholly_behind_its_near_plane_or_beyond_its_far_one():
    renderer = Sensors(make_episode(load_suite("long10")[0]).world).renderer
    rng = np.random.default_rng(0)
    for _ in range(10):
        pos, yaw = np.array([*rng.uniform(0, 600, 2), 1.7]), rng.uniform(-math.pi, math.pi)
        for layer in renderer.layers:
            kept = layer.in_depth(pos, yaw)
            z = to_camera(layer.verts, pos, yaw)[:, 2]
            starts = np.concatenate([[0], np.cumsum(layer.sizes)[:-1]])
            may_show = (np.maximum.reduceat(z, starts) > NEAR) & (np.minimum.reduceat(z, starts) < FAR)
            assert not (may_show & ~kept).any()
            assert kept.mean() < 0.5  # most of a town is behind a camera or far from it


def test_a_camera_draws_each_image_on_a_clean_background():
    world = make_episode(load_suite("smoke")[0]).world
    sensors, fresh = Sensors(world), Sensors(world)
    sensors.read()
    world.step(0.0, 1.0, 0.0)
    assert all(np.array_equal(a, b) for a, b in zip(sensors.read().images.values(), fresh.read().images.values()))


def test_truth_holds_the_object_map_target():
    town = Town.generate(3, SMALL)
    lane = _straight_lane(town)
    world = _bare_world(town, [lane.id])
    h = float(lane.heading[0])
    xy = world.ego.position + 8.0 * np.array([math.cos(h), math.sin(h)])
    world.actors.append(Actor(1, "vehicle", 4.5, 1.9, 1.5, vehicle.VehicleState(*xy, h, 3.0), (0, 0, 255)))
    t = truth(world)
    assert t["boxes"][0, :2] == pytest.approx([8.0, 0.0], abs=1e-6)
    grid = t["object_map"]
    assert grid[..., 0].sum() == 1 and grid[..., 6].max() == pytest.approx(3.0)


def _junction_route(town, control):
    """A road lane into a junction of the given control, then across it."""
    for lane in town.lanes:
        if lane.is_connector or lane.length < 40:
            continue
        jn = town.junctions[lane.end_junction]
        if jn.control == control:
            conn = next(c for c in lane.successors if town.lanes[c].turn == "straight") if any(
                town.lanes[c].turn == "straight" for c in lane.successors) else lane.successors[0]
            return lane, jn, [lane.id, conn, town.lanes[conn].successors[0]]
    raise AssertionError(f"no {control} junction")


def test_expert_stops_at_a_red_light():
    town = Town.generate(3, SMALL)
    lane, jn, lanes = _junction_route(town, "lights")
    jn.groups = ((), ())  # every approach red, for good
    world = _bare_world(town, lanes)
    expert, scorer = Expert(world), RouteScorer(world.route.points, "red")
    labels = []  # (light ahead, stopping for it, bumper to junction in m)
    for _ in range(int(30 / vehicle.DT)):
        c = expert.act()
        gap = np.hypot(*(world.ego.position - lane.points[-1])) - world.ego_params.length / 2
        labels.append((expert.junction_reason == "red_light", expert.stopping_for() == "red_light", gap))
        scorer.step(world.step(c.steer, c.throttle, c.brake))
    assert world.ego.speed < 0.05
    assert town.in_junction(world.ego.position) is None
    gap = np.hypot(*(world.ego.position - lane.points[-1])) - world.ego_params.length / 2
    assert 3.0 < gap < 5.5  # front bumper at the stop line (4 m before the junction), not far back
    assert scorer.infractions["red_light"] == []
    ahead, stopping, gaps = map(np.array, zip(*labels))
    assert (ahead & ~stopping).any() and stopping[-1]  # seen first, a reason to stop only near the line
    assert gaps[stopping].max() < 4.0 + 9.0  # within 8.6 m of the stop line when braking from 4 m/s


def _pose_on(lane, s, lateral=0.0):
    """(x, y, yaw) `s` m along a lane, `lateral` m to its left."""
    h = float(np.interp(s, lane.s, np.unwrap(lane.heading)))
    xy = np.array([np.interp(s, lane.s, lane.points[:, 0]), np.interp(s, lane.s, lane.points[:, 1])])
    return (*(xy + lateral * np.array([-math.sin(h), math.cos(h)])), h)


def test_a_red_light_counts_where_the_tail_crosses_the_stop_line_on_red_once_a_light():
    town = Town.generate(3, SMALL)
    lane, jn, lanes = _junction_route(town, "lights")
    line = lane.length - STOP_LINE_SETBACK
    groups = jn.groups
    jn.groups = ((), ())  # red for good
    length = vehicle.VehicleParams().length  # the tail segment: 1.84 to 3.3 m behind the centre
    light = jn.id * 100 + lane.road
    assert red_light_crossed(town, _pose_on(lane, line + 2.5), length, 0.0) == light
    # the front past the line and the tail short of it (a late stop), or all of it past: none
    assert red_light_crossed(town, _pose_on(lane, line + 1.0), length, 0.0) is None
    assert red_light_crossed(town, _pose_on(lane, line + 3.5), length, 0.0) is None
    # a corner cut: the tail crosses 1.6 m right of the lane's centre, outside 0.4 lane widths
    assert red_light_crossed(town, _pose_on(lane, line + 2.5, -1.6), length, 0.0) is None
    jn.groups = groups
    green = next(t for t in np.arange(0.0, 120.0, 0.5) if jn.light_state(lane.road, t) == "green")
    assert red_light_crossed(town, _pose_on(lane, line + 2.5), length, green) is None
    # in the world, driven through the line twice at red: counted once, at the tail's crossing
    jn.groups = ((), ())
    world = _bare_world(town, lanes)
    scorer = RouteScorer(world.route.points, "red")
    counted = []
    for s in [*np.arange(line - 8, line + 6, 0.25), *np.arange(line - 4, line + 6, 0.25)]:
        world.ego = vehicle.VehicleState(*_pose_on(lane, s))
        report = world.step(0.0, 0.0, 1.0)
        counted += [(s, r) for r in report.red_lights]
        scorer.step(report)
    assert [r for _, r in counted] == [light] and line + 1.84 <= counted[0][0] <= line + 2.5
    assert len(scorer.infractions["red_light"]) == 1


def test_the_expert_stops_at_the_red_light_where_its_route_ends():
    town = Town.generate(3, SMALL)
    lane, jn, _ = _junction_route(town, "lights")
    jn.groups = ((), ())
    world = _bare_world(town, [lane.id])  # the route ends where its lane meets the junction
    expert, scorer = Expert(world), RouteScorer(world.route.points, "end")
    for _ in range(int(30 / vehicle.DT)):
        c = expert.act()
        scorer.step(world.step(c.steer, c.throttle, c.brake))
    assert world.ego.speed < 0.05 and expert.stopping_for() == "red_light"
    assert scorer.infractions["red_light"] == []
    route, end = world.route, len(world.route.s) - 1
    assert list(route.approaches) == [end] and route.next_approach(0) == route.next_approach(end) == end
    through = _bare_world(town, _junction_route(town, "lights")[2]).route  # into the junction and out
    assert list(through.approaches) == list(through.junction_entries) + [len(through.s) - 1]
    assert through.next_approach(int(through.junction_entries[0])) is None  # in the junction


def test_a_late_stop_stands_the_expert_in_the_crosswalk_at_red_labelled_red_light():
    town = Town.generate(3, SMALL)
    lane, jn, lanes = _junction_route(town, "lights")
    jn.groups = ((), ())
    world = _bare_world(town, lanes)
    asked = []
    expert = Expert(world, late_stop=lambda junction, road: asked.append((junction, road)) or 2.5)
    scorer = RouteScorer(world.route.points, "late")
    for _ in range(int(30 / vehicle.DT)):
        c = expert.act()
        scorer.step(world.step(c.steer, c.throttle, c.brake))
    assert world.ego.speed < 0.05 and (jn.id, lane.road) in asked
    assert -3.5 < expert.junction_distance < -1.0  # its bumper past the line, short of the junction
    assert town.in_junction(world.ego.position) is None and scorer.infractions["red_light"] == []
    assert traffic_label(world, expert)[0] == 1


def test_collect_draws_late_stops_and_green_waits_per_light_and_checks_its_settings(tmp_path):
    from sim_client.collect import CollectConfig, per_light
    every = per_light(1.0, (1.0, 3.5), [4, 1])
    assert 1.0 <= every(1, 2) <= 3.5 and every(1, 2) == every(1, 2)  # drawn once per light
    assert per_light(0.0, (1.0, 3.5), [4, 1])(1, 2) == 0.0
    with pytest.raises(ValueError, match="late_stop_m=.1.0, 4.5."):
        CollectConfig(tmp_path, late_stop_share=0.5, late_stop_m=(1.0, 4.5))
    with pytest.raises(ValueError, match=r"green_wait_s=\(1.0, 12.0\): .* < 10.0 s \(a green phase\)"):
        CollectConfig(tmp_path, green_wait_share=0.5, green_wait_s=(1.0, 12.0))
    with pytest.raises(ValueError, match="green_wait_share=1.5"):
        CollectConfig(tmp_path, green_wait_share=1.5)


def test_a_green_wait_stands_the_expert_into_the_green_labelled_no_red_light():
    town = Town.generate(3, SMALL)
    lane, jn, lanes = _junction_route(town, "lights")
    jn.light_state = lambda road, time: "red" if time < 20.0 else "green"
    moved_off, labels = {}, []
    for wait in (0.0, 3.0):
        world = _bare_world(town, lanes)
        expert = Expert(world, green_wait=lambda junction, road, wait=wait: wait)
        while world.time < 30.0:
            c = expert.act()  # a frame's labels are read here, before the step (`collect`)
            if 19.5 < world.time < 20.0:
                assert world.ego.speed < 0.05 and 0 < expert.junction_distance < 3  # stood at the line for red
            if world.time >= 20.0 and world.ego.speed > 0.3:
                moved_off.setdefault(wait, world.time)
            if wait and 20.0 <= world.time < 22.9:
                labels.append(int(traffic_label(world, expert)[0]))
            world.step(c.steer, c.throttle, c.brake)
    assert moved_off[0.0] < 21.0 and 23.0 <= moved_off[3.0] < 24.0
    assert labels and set(labels) == {0}  # standing at green: no red light


def test_red_light_label_starts_at_a_distance_not_a_speed():
    """The label is on from LIGHT_LABEL_M before the line at cruise speed, before braking begins,
    and off before that: the same picture gets the same label at any speed."""
    town = Town.generate(3, SMALL)
    lane, jn, lanes = _junction_route(town, "lights")
    jn.groups = ((), ())
    world = _bare_world(town, lanes)
    expert = Expert(world)
    rows = []  # (bumper to stop line in m, expert stopping, label)
    for _ in range(int(30 / vehicle.DT)):
        c = expert.act()
        rows.append((expert.junction_distance, expert.stopping_for() == "red_light", traffic_label(world, expert)[0]))
        world.step(c.steer, c.throttle, c.brake)
    distance, stopping, label = map(np.array, zip(*rows))
    assert not label[distance > LIGHT_LABEL_M + 0.01].any()
    assert label[distance <= LIGHT_LABEL_M].all()
    assert (label & ~stopping).any()  # on before the expert brakes
    assert label[-1]  # and on while it stands at the line


def test_expert_brakes_for_a_crossing_pedestrian():
    town = Town.generate(3, SMALL)
    lane = _straight_lane(town)
    world = _bare_world(town, [lane.id])
    h = float(lane.heading[0])
    fwd, left = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    start = world.ego.position + fwd * 25.0 - left * 4.0
    walk = np.array([start, start + left * 12.0])
    world.actors.append(Actor(1, "pedestrian", 0.5, 0.5, 1.7, vehicle.VehicleState(*start, h + math.pi / 2, 0.7),
                              (250, 200, 0), "crossing", walk, None, 0, 0.7))
    expert, scorer = Expert(world), RouteScorer(world.route.points, "ped")
    closest = math.inf
    for _ in range(int(25 / vehicle.DT)):
        c = expert.act()
        scorer.step(world.step(c.steer, c.throttle, c.brake))
        closest = min(closest, float(np.hypot(*(world.actors[0].state.position - world.ego.position))))
    assert scorer.infractions["collisions_pedestrian"] == []
    assert closest > 2.5
    assert np.dot(world.ego.position - start, fwd) > 0  # and it went on once the way was clear


def test_malformed_route_files_are_named(tmp_path):
    bad = tmp_path / "bad.json"
    bad.write_text("{not json")
    with pytest.raises(RouteError, match="not JSON"):
        load_routes(bad)
    spec = load_suite("smoke")[0]
    for change, message in [({"lanes": "north"}, "lanes='north'"), ({"weather": None, "extra": 1}, "unknown"),
                            ({"town": {"seed": "x"}}, "town=")]:
        broken = {**spec, **change}
        bad.write_text(json.dumps({"routes": [broken]}))
        with pytest.raises(RouteError, match=message):
            load_routes(bad)
    missing = {k: v for k, v in spec.items() if k != "density"}
    bad.write_text(json.dumps({"routes": [missing]}))
    with pytest.raises(RouteError, match=r"missing \['density'\]"):
        load_routes(bad)
    with pytest.raises(RouteError, match="no such file"):
        load_routes(tmp_path / "absent.json")
    with pytest.raises(RouteError, match="does not follow lane"):
        make_episode({**spec, "lanes": [spec["lanes"][0], spec["lanes"][0]]})  # a lane never follows itself


def test_vehicle_limits_and_bad_controls():
    state = vehicle.VehicleState(0, 0, 0, 0)
    for _ in range(200):
        state = vehicle.step(state, 1.0, 1.0, 0.0, vehicle.VehicleParams())
    assert state.yaw != 0 and 0 < state.speed <= 25
    with pytest.raises(ValueError, match="throttle=1.5"):
        vehicle.step(state, 0.0, 1.5, 0.0, vehicle.VehicleParams())


def test_future_waypoints_are_in_the_ego_frame():
    from sim_client.sensors import future_waypoints
    t = np.arange(60) * 0.05
    poses = np.column_stack([10 + 2.0 * t, 5 + 0 * t, np.full(60, math.pi / 2)])  # drives east, faces north
    wp = future_waypoints(poses, 0)
    assert wp.shape == (10, 2)
    assert wp[0] == pytest.approx([0.0, -1.0])  # 1 m east = 1 m to its right
    assert wp[-1] == pytest.approx(wp[-2])  # past the end: stands
    with pytest.raises(ValueError, match="index 60"):
        future_waypoints(poses, 60)


def test_cli_runs_a_seeded_route_and_writes_leaderboard_json(tmp_path, capsys):
    from sim_client.cli import main
    out = tmp_path / "r.json"
    assert main(["run", "--seed", "3", "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert data["_checkpoint"]["records"][0]["route_id"] == "seed3"
    assert "global over 1 repetition" in capsys.readouterr().out
    assert main(["run", "--routes", str(tmp_path / "none.json")]) == 2
    with pytest.raises(SystemExit):
        main(["run", "--seed", "3", "--agent", "service", "--answer-timeout", "-1"])
    assert "--answer-timeout=-1.0: expected > 0 seconds" in capsys.readouterr().err


def test_cli_collect_names_a_green_wait_span_longer_than_the_green(tmp_path, capsys):
    from sim_client.cli import main
    with pytest.raises(SystemExit) as exit_:
        main(["collect", "--out", str(tmp_path / "d"), "--green-wait-share", "1", "--green-wait-s", "2", "11"])
    assert exit_.value.code == 2
    assert "green_wait_s=(2.0, 11.0)" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@pytest.mark.parametrize("name", ["pedestrian_step_out", "red_light_runner", "slow_lead", "cut_in",
                                  "unprotected_left", "obstacle"])
def test_each_scenario_places_its_actors(name):
    routes = load_suite("longest36")
    spec = next(s for s in routes if name in s["scenarios"])
    world = make_episode({**spec, "scenarios": [name], "density": "empty"}).world
    placed = [a for a in world.actors if a.behaviour == name]
    assert placed, f"{name} placed nothing on {spec['route_id']}"
    if name == "obstacle":
        assert placed[0].kind == "static"
    if name in ("red_light_runner", "unprotected_left", "cut_in", "pedestrian_step_out"):
        assert not placed[0].active and placed[0].trigger > 0  # waits for the ego to come near


def test_cut_in_npc_moves_into_the_ego_lane_and_the_expert_keeps_clear():
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    world = _bare_world(town, [lane.id])
    world.ego.speed = 4.0
    other = town.lanes[lane.neighbors[0]]
    npc = world._spawn_npc(other.id, 0, "cut_in", cruise=8.0)
    expert, scorer = Expert(world), RouteScorer(world.route.points, "cut")
    after = 0
    for _ in range(int(15 / vehicle.DT)):
        c = expert.act()
        scorer.step(world.step(c.steer, c.throttle, c.brake))
        after += npc.crossing
        if after > 40:  # 2 s after it began to cut in
            break
    assert npc.crossing  # it cut in
    hit = town.locate(npc.state.position, npc.state.yaw)
    assert hit[0] == lane.id and world.to_ego(npc.state.position)[0, 0] > 0  # in the ego's lane, ahead
    assert scorer.infractions["collisions_vehicle"] == []


def test_the_cut_in_scenario_starts_once_the_ego_draws_level_and_cuts_in_just_ahead_of_it():
    """Started at 25 m whatever the side, its NPC started ahead of the ego and pulled away: on
    `long10` routes 0, 1, 5 and 9 it cut in 38-177 m off to the side, or never."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=80.0)
    world = _bare_world(town, [lane.id])
    world._spawn_cut_in(20)  # from the route point 20 m on: 12 m behind it in the next lane
    npc = world.actors[-1]
    world.ego.speed = 4.0
    expert, scorer, started_at = Expert(world), RouteScorer(world.route.points, "cut"), None
    for _ in range(int(20 / vehicle.DT)):
        c = expert.act()
        scorer.step(world.step(c.steer, c.throttle, c.brake))
        if npc.active and started_at is None:
            started_at = world.to_ego(npc.state.position)[0]
        if npc.crossing:
            break
    assert started_at is not None and -1.0 < started_at[0] <= 0.0  # level with the ego, not 8 m ahead
    ahead, side = world.to_ego(npc.state.position)[0]
    assert npc.crossing and 4.0 < ahead < 10.0 and abs(side) == pytest.approx(LANE_WIDTH, abs=0.5)
    assert scorer.infractions["collisions_vehicle"] == []


def test_cut_in_npc_cuts_in_only_from_the_lane_beside_driving_the_ego_s_way():
    """A cut_in NPC in the oncoming lane, or one driving the ego's way two lanes off, passes
    4-10 m ahead and never swerves (`long10` route 9's came the other way and turned across)."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    oncoming = next(o for o in town.lanes
                    if o.road == lane.road and abs(wrap_angle(o.heading[0] - lane.heading[0])) > 3)
    forward = np.array([math.cos(lane.heading[0]), math.sin(lane.heading[0])])
    left = np.array([-forward[1], forward[0]])
    for place in ("oncoming", "two lanes off"):
        world = _bare_world(town, [lane.id])
        world.ego.speed = 4.0
        if place == "oncoming":
            npc = world._spawn_npc(oncoming.id, 0, "cut_in", cruise=8.0)
        else:  # the ego's heading, 2 lane widths to its left, level with it
            npc = world._spawn_npc(lane.neighbors[0], 0, "cut_in", cruise=8.0)
            path = world.ego.position + 2 * LANE_WIDTH * left + np.arange(0.0, 80.0)[:, None] * forward
            npc.path, npc.path_lanes, npc.progress = path, np.full(len(path), npc.path_lanes[0]), 0
            npc.state = vehicle.VehicleState(*path[0], lane.heading[0], 6.0)
        passed = False
        for _ in range(int(12 / vehicle.DT)):
            world.step(0.0, 0.0, 0.0)
            passed |= 4.0 < world.to_ego(npc.state.position)[0, 0] < 10.0
        assert passed and not npc.crossing, place


def test_a_waiting_scenario_car_stands_in_sight_and_sets_off_at_its_speed_once_the_ego_draws_level():
    """It used to be drawn by no camera or LiDAR while it waited, yet in the truth, the expert's
    forecasts and NPCs' way, and at the 3.75 m/s it was placed with though it stood."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=80.0)
    world = _bare_world(town, [lane.id])
    world._spawn_cut_in(20)
    npc = world.actors[-1]
    assert not npc.active and npc.state.speed == 0.0 and npc.launch_speed == pytest.approx(3.75)
    assert np.allclose(truth(world)["velocity"][-1], 0.0)
    prisms = bodies(world)[0]
    assert any(p.kind == "vehicle" and np.hypot(*(p.footprint.mean(0) - npc.state.position)) < 0.5 for p in prisms)
    world.ego.speed = 4.0
    while not npc.active:
        world.step(0.0, 0.3, 0.0)
    assert npc.state.speed == pytest.approx(3.75)


def test_a_waiting_cut_in_car_the_standing_ego_never_draws_level_with_starts_after_ego_patience():
    """`longest36` route 22 (session 51): the expert stood behind a `cut_in` NPC waiting by its
    turn, short of drawing level, until the route was declared blocked."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=80.0)
    world = _bare_world(town, [lane.id])
    npc = world._spawn_npc(lane.neighbors[0], 8, "cut_in", cruise=7.5)  # 8 m ahead, beside
    world._wait(npc, 25.0, 0.0)
    for _ in range(int((EGO_PATIENCE - 0.5) / vehicle.DT)):
        world.step(0.0, 0.0, 1.0)
    assert not npc.active
    for _ in range(int(1.0 / vehicle.DT)):
        world.step(0.0, 0.0, 1.0)
    assert npc.active


def test_the_broken_down_car_stands_clear_of_both_ends_of_its_lane():
    """`longest36` route 10 (session 51): placed at a junction's mouth, the expert's lane change
    round it began inside the junction, and the expert hit the corner's pole."""
    for spec in load_suite("longest36"):
        if "obstacle" not in spec["scenarios"]:
            continue
        world = make_episode({**spec, "scenarios": ["obstacle"], "density": "empty"}).world
        car = next(a for a in world.actors if a.behaviour == "obstacle")
        hit = world.town.locate(car.state.position, car.state.yaw)
        lane = world.town.lanes[hit[0]]
        assert OBSTACLE_CLEAR[0] - 1 <= lane.s[hit[1]] <= lane.length - OBSTACLE_CLEAR[1] + 1, spec["route_id"]


def _junction_entry(town, min_length=40.0):
    """A connector and the road lane it leads into, at least `min_length` m long."""
    for conn in town.lanes:
        if conn.is_connector and conn.turn == "straight":
            out = town.lanes[conn.successors[0]]
            if not out.is_connector and out.length > min_length:
                return conn, out
    raise AssertionError("no connector into a long lane")


def _farthest_lane(town, xy):
    """The road lane (over 20 m) whose start lies farthest from `xy`: an ego route out of the way."""
    return max((ln for ln in town.lanes if not ln.is_connector and ln.length > 20),
               key=lambda ln: np.hypot(*(ln.points[0] - xy)))


def test_an_npc_standing_in_a_junction_for_a_waiting_scenario_car_starts_it():
    """`longest36` route 1 (session 51): an NPC came out of a junction behind a `cut_in` NPC
    that waited for the ego just past it, stood in the junction, and the junction stayed shut
    to the cross traffic and the ego behind it until the route was declared blocked."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    conn, out = _junction_entry(town)
    world = _bare_world(town, [_farthest_lane(town, out.points[0]).id])
    waiting = world._spawn_npc(out.id, 4, "cut_in", cruise=7.5)
    world._wait(waiting, 25.0, 0.0)
    npc = world._spawn_npc(conn.id, 0, cruise=6.0)
    for _ in range(int(20 / vehicle.DT)):
        world.step(0.0, 0.0, 1.0)
    assert waiting.active
    assert town.in_junction(npc.state.position) is None and npc.state.speed > 1.0  # out and on its way


def test_an_npc_behind_the_broken_down_car_changes_into_the_lane_beside_it():
    """NPCs queued behind the `obstacle` for good, and on `longest36` route 6 (session 51) the
    queue reached back into the junction the route turned through. It waits while the ego
    comes by in that lane."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=80.0)
    world = _bare_world(town, [_farthest_lane(town, lane.points[0]).id])
    p, h = lane.points[40], float(lane.heading[40])
    obstacle = Actor(world._next_id(), "static", 4.5, 1.9, 1.5, vehicle.VehicleState(*p, h), (230, 120, 0), "obstacle")
    world.actors.append(obstacle)
    npc = world._spawn_npc(lane.id, 5, cruise=6.0)
    beside = town.lanes[lane.neighbors[0]]
    parked_ego = world.ego
    world.ego = vehicle.VehicleState(*beside.points[30], float(beside.heading[30]))  # 8 m back in the lane beside
    for _ in range(int(15 / vehicle.DT)):
        world.step(0.0, 0.0, 1.0)
    behind = to_frame(npc.state.position[None], *obstacle.state.position, h)[0]
    assert behind[0] < -4.0 and abs(behind[1]) < 0.5  # it waits for the ego to come by
    world.ego = parked_ego
    for _ in range(int(25 / vehicle.DT)):
        world.step(0.0, 0.0, 1.0)
        ahead = to_frame(npc.state.position[None], *obstacle.state.position, h)[0]
        if ahead[0] > 10.0:
            break
    assert ahead[0] > 10.0 and abs(ahead[1]) == pytest.approx(LANE_WIDTH, abs=0.5)  # past it, in the lane beside


def test_npc_stops_for_the_corner_of_a_standing_car():
    """An NPC path across the ego's rear, 3 m behind its centre: the NPC's body reaches the
    ego's box (2.3 m back) there, though no path point comes within the two half widths of
    the centre (the old check's disc, `long10` route 9's cut-in)."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    world = _bare_world(town, [lane.id])
    forward = np.array([math.cos(world.ego.yaw), math.sin(world.ego.yaw)])
    left = np.array([-forward[1], forward[0]])
    path = world.ego.position - 3.0 * forward + np.arange(-25.0, 10.0)[:, None] * left
    npc = world._spawn_npc(lane.id, 0, cruise=6.0)
    npc.path, npc.path_lanes, npc.progress = path, np.full(len(path), lane.id), 0
    npc.state = vehicle.VehicleState(*path[0], math.atan2(left[1], left[0]), 6.0)
    scorer = RouteScorer(world.route.points, "corner")
    for _ in range(int(12 / vehicle.DT)):
        scorer.step(world.step(0.0, 0.0, 1.0))
    assert npc.blocker == 0 and npc.state.speed < 0.1  # it stands for the ego
    assert scorer.infractions["collisions_vehicle"] == []


def test_an_npc_passes_close_behind_the_standing_ego_instead_of_waiting_for_it():
    """An NPC path across the ego's rear, its body 0.2 m off the box of the standing ego: it
    drives on (`long10` route 5, repetition 2: an NPC 0.28 m off waited for the ego for good),
    and stands for a moving ego's margin."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    for ego_speed in (0.0, 0.5):
        world = _bare_world(town, [lane.id])
        forward = np.array([math.cos(world.ego.yaw), math.sin(world.ego.yaw)])
        left = np.array([-forward[1], forward[0]])
        npc = world._spawn_npc(lane.id, 0, cruise=6.0)
        behind = world.ego_params.length / 2 + npc.width / 2 + 0.2
        path = world.ego.position - behind * forward + np.arange(-25.0, 10.0)[:, None] * left
        npc.path, npc.path_lanes, npc.progress = path, np.full(len(path), lane.id), 0
        npc.state = vehicle.VehicleState(*path[0], math.atan2(left[1], left[0]), 6.0)
        world.ego.speed = ego_speed
        world.step(0.0, 0.0, 0.0)
        world._gap_ahead(npc, world.actors.index(npc))
        assert npc.blocker == (None if ego_speed == 0.0 else 0), ego_speed
    scorer = RouteScorer(world.route.points, "behind")
    world.ego.speed = 0.0
    for _ in range(int(8 / vehicle.DT)):
        scorer.step(world.step(0.0, 0.0, 1.0))
    assert world.to_ego(npc.state.position)[0, 1] > 3.0  # past the ego's rear, to its left
    assert scorer.infractions["collisions_vehicle"] == []


def _add_walker(world: World, path: np.ndarray) -> Actor:
    """A 0.5 m walker at the start of `path` (N, 2), walking it at 1.4 m/s."""
    walker = Actor(world._next_id(), "pedestrian", 0.5, 0.5, 1.7, vehicle.VehicleState(*path[0], 0.0, 0.0),
                   (200, 50, 50), "pedestrian_step_out", path, None, 0, 1.4)
    world.actors.append(walker)
    return walker


def _walker_across_the_ego(offset: float, ego_speed: float, throttle: float,
                           spacing: float = 8.0) -> tuple[Actor, dict, float, float]:
    """A walker crossing the ego's lane from 4 m right of the ego to 4 m left, along a line
    `offset` m ahead of its centre with way points every `spacing` m, the ego starting at
    `ego_speed` m/s and driven with `throttle` (brake 1 at 0), stepped 15 s: the walker, the
    infractions, the closest its centre came to the ego's box (m), and how far ahead of the
    ego's rear it was (m) when it crossed the ego's centre line (the most of that while within
    0.1 m of it)."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    world = _bare_world(town, [lane.id])
    forward = np.array([math.cos(world.ego.yaw), math.sin(world.ego.yaw)])
    left = np.array([-forward[1], forward[0]])
    path = world.ego.position + offset * forward + np.arange(-4.0, 4.01, spacing)[:, None] * left  # kerb to kerb
    walker = _add_walker(world, path)
    world.ego.speed = ego_speed
    scorer = RouteScorer(world.route.points, "walker")
    closest, crossed_at = np.inf, -np.inf
    for _ in range(int(15 / vehicle.DT)):
        scorer.step(world.step(0.0, throttle, 0.0 if throttle else 1.0))
        ego = world.ego
        box = np.array([[ego.x, ego.y, ego.yaw, world.ego_params.length, world.ego_params.width]])
        closest = min(closest, float(point_box_gap(walker.state.position, box)[0, 0]))
        along, across = world.to_ego(walker.state.position[None])[0]
        if abs(across) <= 0.1:
            crossed_at = max(crossed_at, along + world.ego_params.length / 2)
    return walker, scorer.infractions, closest, crossed_at


def test_a_walker_steps_round_the_standing_egos_rear_or_before_its_front_never_into_it():
    """A walker whose way runs into the side of the standing ego, through its middle or 0.4 m
    behind its front, walks round its rear; one whose way grazes its front steps away from it
    and crosses before it. Each keeps WALKER_MARGIN off its box (`long10` route 0, repetition
    3, session 44: the ego stood on the crosswalk, and walkers waited 0.02-0.06 m from its
    front corners and it for them until the route was blocked; with a walker stepping round
    its front without the margin, they passed its corner at 0.00 m). Way points every 0.5 m
    along a line 0.4 m before its front, which the margin keeps the walker from reaching, are
    passed as it comes level with them (`make demo`, session 30: the ego had stopped on the
    crosswalk, and that walker waited 30 s for the ego and the ego for it)."""
    length = EGO.length
    for offset, behind, spacing in ((0.0, True, 8.0), (length / 2 - 0.4, True, 8.0), (length / 2 + 0.1, False, 8.0),
                                    (length / 2 + 0.25, False, 8.0), (length / 2 + 0.4, False, 0.5),
                                    (length / 2 + 0.6, False, 8.0)):
        walker, infractions, closest, crossed_at = _walker_across_the_ego(offset, 0.0, 0.0, spacing)
        assert walker.progress == len(walker.path) - 1, offset  # it crossed
        assert crossed_at < 0.0 if behind else crossed_at > length, (offset, crossed_at)  # behind, or before it
        assert closest > walker.width / 2 + WALKER_MARGIN - 1e-6, (offset, closest)
        assert infractions["collisions_pedestrian"] == [], offset


def test_a_walker_waits_beside_a_moving_car_instead_of_walking_into_its_side():
    """A walker whose way runs into the side of the moving ego waits off its side and crosses
    behind it (routes 1 and 5: walkers walked into the car as it drove off)."""
    walker, infractions, closest, crossed_at = _walker_across_the_ego(0.0, 1.0, 0.5)
    assert walker.progress == len(walker.path) - 1 and crossed_at < 0.0  # crossed behind the car
    assert closest > 0.25 - 1e-6 and infractions["collisions_pedestrian"] == []


def _walkers_by_a_standing_npc(paths) -> tuple[list[Actor], float, float]:
    """An NPC standing 25 m ahead of the ego on a straight lane and walkers along `paths(npc,
    forward, left)` (a list of (N, 2) paths; forward and left the NPC's unit vectors), stepped
    15 s: the walkers, how far the NPC drove (m) and the closest a walker's centre came to
    its box (m)."""
    town = Town.generate(5, TownParams(columns=3, rows=3, two_lanes=1.0, curve_road=0.0, block_min=90, block_max=100))
    lane = _straight_lane(town, min_length=70.0)
    world = _bare_world(town, [lane.id])
    ahead = int(np.argmax(np.linalg.norm(lane.points - world.ego.position, axis=1) > 25.0))
    npc = world._spawn_npc(lane.id, ahead, cruise=6.0)
    npc.state = vehicle.VehicleState(npc.state.x, npc.state.y, npc.state.yaw, 0.0)
    forward = np.array([math.cos(npc.state.yaw), math.sin(npc.state.yaw)])
    left = np.array([-forward[1], forward[0]])
    walkers = [_add_walker(world, path) for path in paths(npc, forward, left)]
    start = npc.state.position.copy()
    scorer = RouteScorer(world.route.points, "walker_npc")
    closest = np.inf
    for _ in range(int(15 / vehicle.DT)):
        scorer.step(world.step(0.0, 0.0, 1.0))
        box = np.array([[*npc.state.position, npc.state.yaw, npc.length, npc.width]])
        closest = min(closest, *(float(point_box_gap(w.state.position, box)[0, 0]) for w in walkers))
    return walkers, float(np.linalg.norm(npc.state.position - start)), closest


def test_a_walker_in_front_of_an_npc_that_stands_for_it_walks_on_and_the_npc_follows():
    """A walker crossing 0.1 m before a standing NPC's front corner: the NPC stands for the
    walker, and the walker must not wait for the NPC (`long10` route 0, session 21: both
    stood for good, the ego behind them)."""
    def paths(npc, forward, left):
        front = npc.state.position + (npc.length / 2 + 0.1 + 0.25) * forward  # the walker's centre line, 0.1 m off
        return [front + np.arange(-(npc.width / 2 + 0.35), 4.0, 0.5)[:, None] * left]  # from beside the corner
    (walker,), driven, closest = _walkers_by_a_standing_npc(paths)
    assert walker.progress == len(walker.path) - 1  # it crossed in front of the NPC
    assert driven > 5.0  # and the NPC drove on
    assert closest > 0.25 - 1e-6  # neither walked nor drove into the other


def test_a_walker_whose_way_runs_through_a_standing_npcs_nose_steps_round_it():
    """Two walkers crossing from either side along a line 0.4 m behind the front of an NPC that
    stands for them: each steps round its nose, and the NPC drives on (`long10` route 5,
    repetition 2, session 33: the NPC, which had driven off at green, stood with its nose on
    the crosswalk for the walkers, they stood for it, and the route was blocked)."""
    def paths(npc, forward, left):
        line = npc.state.position + (npc.length / 2 - 0.4) * forward
        beside = npc.width / 2 + 0.35  # the walkers start beside its sides, where it stands for them
        return [line + np.array([[-beside], [4.0]]) * left, line + np.array([[beside], [-4.0]]) * left]
    walkers, driven, closest = _walkers_by_a_standing_npc(paths)
    assert [w.progress for w in walkers] == [1, 1]  # both crossed
    assert driven > 5.0  # and the NPC drove on
    assert closest > 0.25 - 1e-6  # no walker walked into the NPC's box
