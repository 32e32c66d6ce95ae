"""Simulated world, vehicle, expert, benchmark routes and CARLA-leaderboard scoring.

Numpy only (no torch): `sim_client` talks to the model through `client/` over Zenoh.
"""
