"""Generate the benchmark suites' route files once, from fixed seeds (the files are committed,
so a suite means the same routes in every version). Run: python -m sim_client.make_suites

Town seeds: training towns TRAINING_TOWNS; `long10` drives town LONG10_TOWN and
`longest36` towns LONGEST36_TOWNS, none of them a training town; `smoke` its own small town.
"""

from __future__ import annotations

import dataclasses
import itertools
import json

import numpy as np

from .route import random_route
from .run import SUITES_DIR
from .town import Town, TownParams
from .weather import DAYLIGHTS, WEATHERS
from .world import SCENARIOS

TRAINING_TOWNS = tuple(range(101, 109))
SMOKE_TOWN = 901
LONG10_TOWN = 505
LONGEST36_TOWNS = tuple(range(601, 607))
SMALL = TownParams(columns=4, rows=4)
LARGE = TownParams(columns=7, rows=7, block_min=60.0, block_max=100.0)


def _spec(route, town_seed, params, seed, weather, daylight, density, scenarios):
    return {"route_id": route.route_id, "town": {"seed": town_seed, "params": dataclasses.asdict(params)},
            "lanes": route.lane_ids, "weather": weather, "daylight": daylight, "density": density,
            "scenarios": list(scenarios), "seed": seed}


def build_suites() -> dict[str, list[dict]]:
    suites = {}
    town = Town.generate(SMOKE_TOWN, SMALL)
    rng = np.random.default_rng(SMOKE_TOWN)
    suites["smoke"] = [_spec(random_route(town, rng, 150, 300, f"smoke_{i}"), SMOKE_TOWN, SMALL, i, "clear", "noon",
                             "light", scen) for i, scen in enumerate([(), ("pedestrian_step_out",)])]
    town = Town.generate(LONG10_TOWN, LARGE)
    rng = np.random.default_rng(LONG10_TOWN)
    suites["long10"] = [_spec(random_route(town, rng, 1000, 2000, f"long10_{i}"), LONG10_TOWN, LARGE, 100 + i,
                              "clear", "noon", "normal", rng.choice(SCENARIOS, 2, replace=False))
                        for i in range(10)]
    looks = list(itertools.product(WEATHERS, DAYLIGHTS))
    order = np.random.default_rng(36).permutation(len(looks))[:36]
    routes = []
    for t, town_seed in enumerate(LONGEST36_TOWNS):
        town = Town.generate(town_seed, TownParams(columns=6, rows=6))
        rng = np.random.default_rng(town_seed)
        for k in range(6):
            weather, daylight = looks[order[6 * t + k]]
            routes.append(_spec(random_route(town, rng, 500, 1500, f"longest36_{6 * t + k}"), town_seed,
                                TownParams(columns=6, rows=6), 200 + 6 * t + k, weather, daylight, "dense",
                                rng.choice(SCENARIOS, 3, replace=False)))
    suites["longest36"] = routes
    return suites


def main() -> None:
    SUITES_DIR.mkdir(exist_ok=True)
    for name, routes in build_suites().items():
        path = SUITES_DIR / f"{name}.json"
        path.write_text(json.dumps({"suite": name, "routes": routes}, indent=1) + "\n")
        print(f"{path}: {len(routes)} routes")


if __name__ == "__main__":
    main()
